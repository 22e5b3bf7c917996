//! Format-blind byte mutations, for binary formats and for encoded bytes (after compression).

use rand::Rng as _;

use super::{pick, MAX_INPUT};
use crate::Rng;

/// Bytes that often mean something: zero, all ones, sign bits, ASCII digits and separators.
pub const INTERESTING_U8: &[u8] = &[0, 1, 0x7f, 0x80, 0xff, b'0', b'9', b'-', b'.', b',', b'"', b'{', b'}', b'\n'];

/// 32-bit values that break length and count fields.
pub const INTERESTING_U32: &[u32] = &[0, 1, 2, 7, 8, 0x7f, 0x80, 0xff, 0x100, 0xffff, 0x1_0000, 0x7fff_ffff, 0x8000_0000, 0xffff_fffe, 0xffff_ffff];

/// 64-bit values that break length and offset fields.
pub const INTERESTING_U64: &[u64] = &[0, 1, 8, 0xffff_ffff, 0x1_0000_0000, 0x7fff_ffff_ffff_ffff, 0x8000_0000_0000_0000, u64::MAX, u64::MAX - 7];

/// Overwrites `at..at + value.len()` of `data` (as far as it reaches).
pub fn put(data: &mut [u8], at: usize, value: &[u8]) {
    let n = value.len().min(data.len().saturating_sub(at));
    data[at..at + n].copy_from_slice(&value[..n]);
}

/// A 32-bit value for a length or count field: an interesting one, or `old` changed a little.
pub fn lie_u32(rng: &mut Rng, old: u32) -> u32 {
    match rng.gen_range(0..5) {
        0 => old.wrapping_add(1),
        1 => old.wrapping_sub(1),
        2 => old.wrapping_mul(2).max(1),
        3 => old / 2,
        _ => *pick(rng, INTERESTING_U32),
    }
}

/// A 64-bit value for a length or offset field.
pub fn lie_u64(rng: &mut Rng, old: u64) -> u64 {
    match rng.gen_range(0..5) {
        0 => old.wrapping_add(1),
        1 => old.wrapping_sub(1),
        2 => old.wrapping_mul(2).max(1),
        3 => old / 2,
        _ => *pick(rng, INTERESTING_U64),
    }
}

/// One byte-level mutation of `data` (never grows it past [`MAX_INPUT`]).
pub fn mutate(rng: &mut Rng, data: &mut Vec<u8>) {
    if data.is_empty() {
        data.push(*pick(rng, INTERESTING_U8));
        return;
    }
    let len = data.len();
    match rng.gen_range(0..12) {
        0..=1 => {
            let i = rng.gen_range(0..len);
            data[i] ^= 1 << rng.gen_range(0..8);
        }
        2 => {
            let i = rng.gen_range(0..len);
            data[i] = *pick(rng, INTERESTING_U8);
        }
        3 => {
            let i = rng.gen_range(0..len);
            data[i] = rng.gen();
        }
        4 => {
            let i = rng.gen_range(0..len);
            let v = *pick(rng, INTERESTING_U32);
            let b = if rng.gen_bool(0.5) { v.to_le_bytes() } else { v.to_be_bytes() };
            put(data, i, &b);
        }
        5 => {
            let i = rng.gen_range(0..len);
            let v = *pick(rng, INTERESTING_U64);
            let b = if rng.gen_bool(0.5) { v.to_le_bytes() } else { v.to_be_bytes() };
            put(data, i, &b);
        }
        6 => {
            // Delete a chunk.
            let i = rng.gen_range(0..len);
            let most = *pick(rng, &[1usize, 4, 16, 256, 4096]);
            let n = rng.gen_range(1..=(len - i).min(most));
            data.drain(i..i + n);
        }
        7 => {
            // Duplicate a chunk in place.
            let i = rng.gen_range(0..len);
            let most = *pick(rng, &[1usize, 4, 16, 256, 4096]);
            let n = rng.gen_range(1..=(len - i).min(most));
            if len + n <= MAX_INPUT {
                let chunk = data[i..i + n].to_vec();
                data.splice(i..i, chunk);
            }
        }
        8 => {
            // Insert random bytes.
            let i = rng.gen_range(0..=len);
            let n = rng.gen_range(1..=16);
            let junk: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
            data.splice(i..i, junk);
        }
        9 => {
            // Truncate.
            let at = if rng.gen_bool(0.5) { rng.gen_range(0..len) } else { len - rng.gen_range(1..=len.min(32)) };
            data.truncate(at);
        }
        10 => {
            // Copy a chunk over another place.
            let (a, b) = (rng.gen_range(0..len), rng.gen_range(0..len));
            let n = rng.gen_range(1..=(len - a.max(b)).clamp(1, 64));
            let chunk = data[a..(a + n).min(len)].to_vec();
            put(data, b, &chunk);
        }
        _ => {
            // Append garbage (trailing bytes after the structure).
            let n = rng.gen_range(1..=64);
            data.extend((0..n).map(|_| rng.gen::<u8>()));
        }
    }
}

/// Overwrites one float of `data` (an array of `width`-byte floats, 4 or 8, little-endian unless
/// `big`) with NaN, an infinity, an extreme or a subnormal: the values a reader must check.
pub fn poison_float(rng: &mut Rng, data: &mut [u8], width: usize, big: bool) {
    let n = data.len() / width;
    if n == 0 {
        return;
    }
    let i = rng.gen_range(0..n) * width;
    let f: f64 = *pick(rng, &[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e308, -1e308, 3.4e38, 1e39, 5e-324, -0.0, 1e30, 1e6]);
    let bytes: Vec<u8> = match (width, big) {
        (4, false) => (f as f32).to_le_bytes().to_vec(),
        (4, true) => (f as f32).to_be_bytes().to_vec(),
        (8, false) => f.to_le_bytes().to_vec(),
        (8, true) => f.to_be_bytes().to_vec(),
        (2, false) => [0x00, 0x7c].to_vec(),
        (2, true) => [0x7c, 0x00].to_vec(),
        _ => vec![0xff; width],
    };
    put(data, i, &bytes);
}
