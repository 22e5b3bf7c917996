//! Parquet: `PAR1`, column chunks of pages (each with a Thrift page header), the Thrift footer
//! (`FileMetaData`: schema, `num_rows`, row groups, column chunk offsets and sizes), its 4-byte
//! length and the closing `PAR1`. Mutations weigh the footer and the page headers, where the counts
//! and offsets a reader trusts are: the footer length lies, footer bytes are changed, Thrift varints
//! are made huge (inserted, with the footer length fixed so the footer still parses as far as it
//! can), and data bytes (the values, float32 poisoned at aligned positions) are changed.

use rand::Rng as _;

use super::{bytes, pick};
use crate::Rng;

/// The footer's byte range `(start, end)` (end excludes the length and magic), when the file has
/// a plausible one.
fn footer(file: &[u8]) -> Option<(usize, usize)> {
    let n = file.len();
    if n < 12 || &file[n - 4..] != b"PAR1" {
        return None;
    }
    let len = u32::from_le_bytes(file[n - 8..n - 4].try_into().ok()?) as usize;
    let end = n - 8;
    (len <= end.saturating_sub(4)).then(|| (end - len, end))
}

/// Thrift compact-protocol varints that decode to values no count may have.
const HUGE_VARINTS: &[&[u8]] = &[
    &[0xff, 0xff, 0xff, 0xff, 0x0f],
    &[0xff, 0xff, 0xff, 0xff, 0x07],
    &[0xfe, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
    &[0x01],
    &[0x00],
    &[0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x01],
];

/// One mutation of a parquet file.
pub fn mutate(rng: &mut Rng, file: &mut Vec<u8>) {
    let n = file.len();
    let Some((fs, fe)) = footer(file).filter(|(s, e)| s < e) else {
        bytes::mutate(rng, file);
        return;
    };
    match rng.gen_range(0..10) {
        0 => {
            // The footer length lies.
            let old = (fe - fs) as u32;
            let v = match rng.gen_range(0..3) {
                0 => bytes::lie_u32(rng, old),
                1 => n as u32,
                _ => (n - 8) as u32,
            };
            bytes::put(file, n - 8, &v.to_le_bytes());
        }
        1..=3 => {
            // A footer byte: field ids, types, list sizes, counts, offsets.
            let i = rng.gen_range(fs..fe);
            file[i] = match rng.gen_range(0..3) {
                0 => rng.gen(),
                1 => *pick(rng, bytes::INTERESTING_U8),
                _ => file[i] ^ (1 << rng.gen_range(0..8)),
            };
        }
        4..=5 => {
            // A huge varint in the footer, its length fixed.
            let i = rng.gen_range(fs..fe);
            let v = *pick(rng, HUGE_VARINTS);
            // Replace the varint that starts at i (bytes with the high bit, then one without).
            let mut j = i;
            while j < fe && file[j] & 0x80 != 0 {
                j += 1;
            }
            let j = (j + 1).min(fe);
            file.splice(i..j, v.iter().copied());
            let new_len = (fe - fs) as i64 + v.len() as i64 - (j - i) as i64;
            let n = file.len();
            bytes::put(file, n - 8, &(new_len.max(0) as u32).to_le_bytes());
        }
        6 => {
            // A page header or value byte near the start of the data (pages follow `PAR1`).
            if fs > 4 {
                let i = rng.gen_range(4..fs.min(4 + 64));
                file[i] = rng.gen();
            }
        }
        7 => {
            // Float32 values poisoned. The project writes Snappy pages, and Snappy stores bytes that
            // do not repeat (float values) as literals, with no checksum: four 0xff bytes anywhere
            // in a literal make one or two floats NaN, whatever their alignment.
            if fs > 8 {
                let at = rng.gen_range(4..fs - 4);
                let v: &[u8] = *pick(rng, &[&[0xff, 0xff, 0xff, 0xff][..], &[0x00, 0x00, 0x80, 0x7f], &[0x00, 0x00, 0x80, 0xff], &[0xff, 0xff, 0x7f, 0x7f]]);
                bytes::put(file, at, v);
            }
        }
        8 => {
            // Cut: inside the footer, the data, or the trailer.
            file.truncate(rng.gen_range(0..n));
        }
        _ => bytes::mutate(rng, file),
    }
}
