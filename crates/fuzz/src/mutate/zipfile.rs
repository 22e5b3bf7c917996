//! npz archives: members split out of a zip (so that they are mutated before the archive is built
//! and its CRC-32s are right), archives built from members (stored as `np.savez` writes them, or
//! deflated as `np.savez_compressed`), and mutations of the zip's own header fields, which no
//! checksum covers: sizes, methods, name lengths, entry counts and offsets.

use std::io::{Cursor, Read, Write};

use rand::Rng as _;

use super::{bytes, pick};
use crate::Rng;

/// The members of a zip archive, `(name, bytes)` in archive order.
pub fn split(archive: &[u8]) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    let mut zip = zip::ZipArchive::new(Cursor::new(archive))?;
    let mut out = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let mut f = zip.by_index(i)?;
        let mut data = Vec::new();
        f.read_to_end(&mut data)?;
        out.push((f.name().to_owned(), data));
    }
    Ok(out)
}

/// A zip archive of `members`, deflated when `deflate`, else stored.
pub fn build(members: &[(String, Vec<u8>)], deflate: bool) -> Vec<u8> {
    let method = if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
    let options = zip::write::SimpleFileOptions::default().compression_method(method);
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for (name, data) in members {
        // A name the writer refuses (none so far) drops the member rather than the iteration.
        if w.start_file(name.as_str(), options).is_ok() {
            let _ = w.write_all(data);
        }
    }
    w.finish().map(Cursor::into_inner).unwrap_or_default()
}

/// Signature, then the offsets and widths of the integer fields of each zip record.
const RECORDS: &[(&[u8; 4], &[(usize, usize)])] = &[
    // Local file header: version, flags, method, time, date, crc, csize, usize, name len, extra len.
    (b"PK\x03\x04", &[(4, 2), (6, 2), (8, 2), (14, 4), (18, 4), (22, 4), (26, 2), (28, 2)]),
    // Central directory header: method, crc, csize, usize, name, extra, comment len, disk, offset.
    (b"PK\x01\x02", &[(10, 2), (16, 4), (20, 4), (24, 4), (28, 2), (30, 2), (32, 2), (34, 2), (42, 4)]),
    // End of central directory: disks, entries on disk, entries, cd size, cd offset, comment len.
    (b"PK\x05\x06", &[(4, 2), (6, 2), (8, 2), (10, 2), (12, 4), (16, 4), (20, 2)]),
];

/// One mutation of a zip's header fields (or of its bytes).
pub fn mutate_raw(rng: &mut Rng, archive: &mut Vec<u8>) {
    let mut fields = Vec::new();
    for (sig, offsets) in RECORDS {
        for (at, _) in archive.windows(4).enumerate().filter(|(_, w)| w == *sig) {
            for &(off, width) in offsets.iter() {
                if at + off + width <= archive.len() {
                    fields.push((at + off, width));
                }
            }
        }
    }
    if fields.is_empty() || rng.gen_bool(0.15) {
        bytes::mutate(rng, archive);
        return;
    }
    let (at, width) = *pick(rng, &fields);
    if width == 2 {
        let old = u16::from_le_bytes([archive[at], archive[at + 1]]);
        let new = *pick(rng, &[0u16, 1, 8, 9, 12, 14, 99, 0x7fff, 0xffff, old.wrapping_add(1), old.wrapping_sub(1)]);
        bytes::put(archive, at, &new.to_le_bytes());
    } else {
        let old = u32::from_le_bytes([archive[at], archive[at + 1], archive[at + 2], archive[at + 3]]);
        bytes::put(archive, at, &bytes::lie_u32(rng, old).to_le_bytes());
    }
}
