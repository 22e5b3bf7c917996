//! MP4 (ISO BMFF): the box tree parsed, then a box's size lied about, its type changed, the box
//! deleted or duplicated (with its ancestors' sizes fixed so the rest of the tree still parses), or a
//! field of a table box changed: entry counts of `stts`/`stsc`/`stsz`/`stco`/`stss`/`ctts`/`elst`,
//! time scales and durations of `mvhd`/`mdhd`, `tkhd` sizes, the `avcC` NAL length size and
//! parameter-set counts and lengths. Sample data (`mdat`) is changed rarely: it goes to the decoder.

use rand::Rng as _;

use super::{bytes, pick};
use crate::Rng;

/// A box found in the file.
#[derive(Clone, Debug)]
struct Mp4Box {
    start: usize,
    /// Header bytes (8, or 16 with a 64-bit size).
    header: usize,
    size: usize,
    kind: [u8; 4],
    parents: Vec<usize>,
}

/// Boxes whose payload is boxes, with the bytes of fields before the first child.
fn children_at(kind: &[u8; 4]) -> Option<usize> {
    match kind {
        b"moov" | b"trak" | b"mdia" | b"minf" | b"stbl" | b"dinf" | b"edts" | b"udta" | b"mvex" | b"moof" | b"traf" => Some(0),
        b"meta" => Some(4),
        b"stsd" => Some(8),
        // A visual sample entry: 78 bytes of fields, then avcC, pasp, btrt ...
        b"avc1" | b"avc3" | b"hvc1" | b"encv" => Some(78),
        _ => None,
    }
}

fn parse(data: &[u8], start: usize, end: usize, parents: &mut Vec<usize>, out: &mut Vec<Mp4Box>) {
    let mut pos = start;
    while pos + 8 <= end && out.len() < 10_000 {
        let size32 = u32::from_be_bytes([data[pos], data[pos + 1], data[pos + 2], data[pos + 3]]) as usize;
        let kind = [data[pos + 4], data[pos + 5], data[pos + 6], data[pos + 7]];
        let (size, header) = match size32 {
            0 => (end - pos, 8),
            1 if pos + 16 <= end => {
                let s = u64::from_be_bytes(data[pos + 8..pos + 16].try_into().unwrap_or([0; 8]));
                (usize::try_from(s).unwrap_or(usize::MAX), 16)
            }
            s => (s, 8),
        };
        if size < header || size > end - pos {
            return;
        }
        let index = out.len();
        out.push(Mp4Box { start: pos, header, size, kind, parents: parents.clone() });
        if let Some(skip) = children_at(&kind) {
            parents.push(index);
            parse(data, pos + header + skip, pos + size, parents, out);
            parents.pop();
        }
        pos += size;
    }
}

/// Adds `delta` to the 32-bit size of each of `boxes` (ancestors of a changed box).
fn fix_sizes(data: &mut [u8], boxes: &[Mp4Box], ancestors: &[usize], delta: i64) {
    for &a in ancestors {
        let b = &boxes[a];
        if b.header == 8 {
            let new = (b.size as i64 + delta).clamp(0, u32::MAX as i64) as u32;
            bytes::put(data, b.start, &new.to_be_bytes());
        }
    }
}

/// One mutation of an MP4 file.
pub fn mutate(rng: &mut Rng, file: &mut Vec<u8>) {
    let mut boxes = Vec::new();
    parse(file, 0, file.len(), &mut Vec::new(), &mut boxes);
    if boxes.is_empty() || rng.gen_bool(0.08) {
        bytes::mutate(rng, file);
        return;
    }
    let b = pick(rng, &boxes).clone();
    let payload = b.start + b.header;
    match rng.gen_range(0..10) {
        0 => {
            // The size lies.
            if b.header == 8 {
                let new = match rng.gen_range(0..3) {
                    0 => *pick(rng, &[0u32, 1, 7, 8, 9, u32::MAX]),
                    1 => (file.len() - b.start) as u32 + 1,
                    _ => bytes::lie_u32(rng, b.size as u32),
                };
                bytes::put(file, b.start, &new.to_be_bytes());
            } else {
                bytes::put(file, b.start + 8, &bytes::lie_u64(rng, b.size as u64).to_be_bytes());
            }
        }
        1 => {
            // Another type.
            let kinds: &[&[u8; 4]] = &[b"moov", b"trak", b"mdat", b"free", b"stsd", b"avc1", b"avcC", b"stts", b"stsz", b"stco", b"co64", b"ctts", b"mdhd", b"hdlr", b"uuid", b"\0\0\0\0"];
            bytes::put(file, b.start + 4, *pick(rng, kinds));
        }
        2 => {
            // Deleted, ancestors resized.
            file.drain(b.start..b.start + b.size);
            fix_sizes(file, &boxes, &b.parents, -(b.size as i64));
        }
        3 => {
            // Duplicated in place (two tracks, two sample tables, two avcC), ancestors resized.
            if file.len() + b.size <= super::MAX_INPUT {
                let copy = file[b.start..b.start + b.size].to_vec();
                file.splice(b.start..b.start, copy);
                fix_sizes(file, &boxes, &b.parents, b.size as i64);
            }
        }
        4..=6 => table_field(rng, file, &b, payload),
        7 => {
            // Cut at the end of a box or inside it.
            let at = if rng.gen_bool(0.5) { b.start + b.size } else { rng.gen_range(b.start..b.start + b.size) };
            file.truncate(at);
        }
        8 => {
            // A sample's bytes (the decoder sees them) or the NAL length prefixes inside mdat.
            if let Some(m) = boxes.iter().find(|x| &x.kind == b"mdat") {
                let (s, e) = (m.start + m.header, m.start + m.size);
                if e > s {
                    let i = rng.gen_range(s..e);
                    if rng.gen_bool(0.5) {
                        file[i] = rng.gen();
                    } else {
                        bytes::put(file, i, &bytes::lie_u32(rng, 0).to_be_bytes());
                    }
                }
            }
        }
        _ => {
            // Any 32-bit word of the box's payload.
            if b.size > b.header + 4 {
                let i = payload + rng.gen_range(0..(b.size - b.header - 3));
                let old = u32::from_be_bytes([file[i], file[i + 1], file[i + 2], file[i + 3]]);
                bytes::put(file, i, &bytes::lie_u32(rng, old).to_be_bytes());
            }
        }
    }
}

/// A field of a table or header box changed.
fn table_field(rng: &mut Rng, file: &mut [u8], b: &Mp4Box, payload: usize) {
    let end = b.start + b.size;
    let set32 = |file: &mut [u8], at: usize, rng: &mut Rng| {
        if at + 4 <= end {
            let old = u32::from_be_bytes([file[at], file[at + 1], file[at + 2], file[at + 3]]);
            bytes::put(file, at, &bytes::lie_u32(rng, old).to_be_bytes());
        }
    };
    match &b.kind {
        // version+flags, then the entry count (stsz: sample size, then count).
        b"stts" | b"stsc" | b"stco" | b"co64" | b"stss" | b"ctts" | b"elst" | b"stsd" => set32(file, payload + 4, rng),
        b"stsz" => {
            let at = payload + if rng.gen_bool(0.5) { 4 } else { 8 };
            set32(file, at, rng);
        }
        b"mdhd" | b"mvhd" => {
            let v1 = file.get(payload) == Some(&1);
            let at = payload + if v1 { 20 } else { 12 } + if rng.gen_bool(0.6) { 0 } else { 4 };
            set32(file, at, rng);
        }
        b"tkhd" => {
            // Width and height, 16.16 fixed point, the last 8 bytes.
            if b.size >= b.header + 8 {
                let at = end - if rng.gen_bool(0.5) { 8 } else { 4 };
                let v = *pick(rng, &[0u32, 0x0001_0000, 0xffff_0000, 0x7fff_ffff, 0x0f00_0000]);
                bytes::put(file, at, &v.to_be_bytes());
            }
        }
        b"avcC" => {
            // lengthSizeMinusOne, SPS count, SPS length, or any byte of the record.
            let (at, value) = match rng.gen_range(0..4) {
                0 => (payload + 4, 0xfc | rng.gen_range(0..4u8)),
                1 => (payload + 5, 0xe0 | rng.gen_range(0..32u8)),
                2 => (payload + 6, 0xff),
                _ => (payload + rng.gen_range(0..(b.size - b.header).max(1)), rng.gen()),
            };
            if at < end {
                file[at] = value;
            }
        }
        _ => {
            if b.size > b.header + 4 {
                let at = payload + rng.gen_range(0..(b.size - b.header - 3));
                set32(file, at, rng);
            }
        }
    }
}
