//! `.npy` arrays (the members of an npz): the header dict (`descr`, `fortran_order`, `shape`), the
//! header length field, the version, and the data (floats poisoned by the dtype's width).

use rand::Rng as _;

use super::{bytes, pick, text, Dict};
use crate::Rng;

/// The magic of an npy file.
const MAGIC: &[u8] = b"\x93NUMPY";

/// An npy split into its parts.
#[derive(Clone, Debug, PartialEq)]
pub struct Npy {
    /// Major version (1: 16-bit header length; 2 and 3: 32-bit).
    pub major: u8,
    /// Minor version.
    pub minor: u8,
    /// The header dict as text (padded with spaces and a newline, as numpy writes it).
    pub header: Vec<u8>,
    /// The data after the header.
    pub data: Vec<u8>,
}

impl Npy {
    /// Splits `bytes`; `None` when they are not an npy.
    pub fn parse(bytes: &[u8]) -> Option<Npy> {
        if bytes.len() < 10 || &bytes[..6] != MAGIC {
            return None;
        }
        let (major, minor) = (bytes[6], bytes[7]);
        let (len, start): (usize, usize) = if major == 1 {
            (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
        } else {
            if bytes.len() < 12 {
                return None;
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        };
        let end = start.checked_add(len)?;
        if end > bytes.len() {
            return None;
        }
        Some(Npy { major, minor, header: bytes[start..end].to_vec(), data: bytes[end..].to_vec() })
    }

    /// The bytes, with the true header length (or `len_lie` in its place).
    pub fn build(&self, len_lie: Option<u32>) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend([self.major, self.minor]);
        let len = len_lie.unwrap_or(self.header.len() as u32);
        if self.major == 1 {
            out.extend((len as u16).to_le_bytes());
        } else {
            out.extend(len.to_le_bytes());
        }
        out.extend_from_slice(&self.header);
        out.extend_from_slice(&self.data);
        out
    }

    /// The item width of the header's `descr` (`<f8` -> 8) and whether it is big-endian and a float.
    fn dtype(&self) -> Option<(usize, bool, bool)> {
        let h = std::str::from_utf8(&self.header).ok()?;
        let i = h.find("'descr'")?;
        let rest = &h[i + 7..];
        let q = rest.find('\'')?;
        let rest = &rest[q + 1..];
        let end = rest.find('\'')?;
        let d = &rest[..end];
        let big = d.starts_with('>');
        let float = d.contains('f');
        let width: usize = d.trim_start_matches(['<', '>', '|', '=']).get(1..)?.parse().ok()?;
        Some((width, big, float))
    }
}

/// dtypes to put in a header: other widths and orders, objects, strings, complex, nonsense.
const DESCRS: &[&str] = &["<f8", "<f4", ">f8", ">f4", "<f2", "<i8", "<i4", "<u8", "|u1", "|b1", "|O", "<U8", "<U0", "<U99999999", "|S4", "<c16", "V8", "<M8[s]", "f8", "<f16", "", "x"];

/// Shapes to put in a header: empty, scalar, huge, overflowing products, negative, too deep.
const SHAPES: &[&str] = &[
    "()", "(0,)", "(1,)", "(0, 63)", "(1, 1)", "(3,)", "(2, 3)", "(4294967296, 63)", "(9223372036854775807,)", "(18446744073709551615, 3)",
    "(4294967296, 4294967296)", "(-1, 3)", "(1, 1, 1, 1, 1, 1, 1, 1)", "(100000000,)", "(3, 21, 3)", "(2,", "[2, 3]", "(2.5,)",
];

/// One mutation of an npy member; `bytes` that are not an npy get byte mutations.
pub fn mutate(rng: &mut Rng, member: &mut Vec<u8>, dict: &Dict) {
    let Some(mut npy) = Npy::parse(member) else {
        bytes::mutate(rng, member);
        return;
    };
    let mut len_lie = None;
    match rng.gen_range(0..12) {
        0..=2 => {
            // shape
            set_field(rng, &mut npy.header, "'shape'", SHAPES);
        }
        3..=4 => set_field(rng, &mut npy.header, "'descr'", DESCRS),
        5 => set_field(rng, &mut npy.header, "'fortran_order'", &["True", "False", "1", "None"]),
        6 => text::generic(rng, &mut npy.header, dict, &[]),
        7 => len_lie = Some(bytes::lie_u32(rng, npy.header.len() as u32)),
        8 => {
            npy.major = *pick(rng, &[0u8, 1, 2, 3, 4, 255]);
        }
        9..=10 => match npy.dtype() {
            Some((w, big, true)) => bytes::poison_float(rng, &mut npy.data, w, big),
            _ => bytes::mutate(rng, &mut npy.data),
        },
        _ => {
            // Data shorter or longer than the shape says.
            if rng.gen_bool(0.5) && !npy.data.is_empty() {
                let keep = rng.gen_range(0..npy.data.len());
                npy.data.truncate(keep);
            } else {
                let n = *pick(rng, &[1usize, 4, 8, 64]);
                npy.data.extend(std::iter::repeat_n(0u8, n));
            }
        }
    }
    *member = npy.build(len_lie);
}

/// Replaces the value of `key` in a header dict (up to the next `,` at depth 0 or the closing `}`)
/// with one of `values` (quoted for `descr`).
fn set_field(rng: &mut Rng, header: &mut Vec<u8>, key: &str, values: &[&str]) {
    let Ok(h) = std::str::from_utf8(header) else { return };
    let Some(k) = h.find(key) else { return };
    let Some(colon) = h[k..].find(':') else { return };
    let start = k + colon + 1;
    let mut depth = 0i32;
    let mut end = h.len();
    for (i, c) in h[start..].char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth <= 0 => {
                end = start + i;
                break;
            }
            _ => {}
        }
    }
    let v = *pick(rng, values);
    let v = if key == "'descr'" { format!(" '{v}'") } else { format!(" {v}") };
    text::splice(header, start..end, v.as_bytes());
}

/// An npy (version 1.0, header padded to 64 bytes as numpy pads it) of `data` with dtype `descr`
/// and `shape`: the writer of the seeds of formats the project only reads (AMASS, SMPL-X).
pub fn encode(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}").into_bytes();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(b' ');
    }
    header.push(b'\n');
    Npy { major: 1, minor: 0, header, data: data.to_vec() }.build(None)
}

/// Little-endian f64 bytes.
pub fn f64s(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Little-endian f32 bytes.
pub fn f32s(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// numpy `<U{width}` bytes of `s` (UTF-32LE, padded with zeros).
pub fn unicode(s: &str, width: usize) -> Vec<u8> {
    let mut out: Vec<u8> = s.chars().take(width).flat_map(|c| (c as u32).to_le_bytes()).collect();
    out.resize(width * 4, 0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_parse_build_round_trip() {
        let bytes = encode("<f8", &[2, 3], &f64s(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        // numpy pads the header so that the data starts at a multiple of 64.
        assert_eq!((bytes.len() - 48) % 64, 0);
        let npy = Npy::parse(&bytes).unwrap();
        assert_eq!(npy.dtype(), Some((8, false, true)));
        assert_eq!(npy.data.len(), 48);
        assert_eq!(npy.build(None), bytes);
        assert!(Npy::parse(&bytes[..9]).is_none());
        assert_eq!(unicode("ab", 3), [97, 0, 0, 0, 98, 0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn set_field_replaces_the_shape_tuple() {
        let mut npy = Npy::parse(&encode("<f4", &[4, 63], &[0; 4 * 63 * 4])).unwrap();
        let mut rng = <crate::Rng as rand::SeedableRng>::seed_from_u64(0);
        set_field(&mut rng, &mut npy.header, "'shape'", &["(9, 9, 9)"]);
        let h = String::from_utf8(npy.header).unwrap();
        assert!(h.contains("'shape': (9, 9, 9),") && h.contains("'descr': '<f4'"), "{h}");
    }
}
