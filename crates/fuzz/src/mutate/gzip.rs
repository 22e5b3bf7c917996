//! gzip: compression of a mutated text (so that the CRC-32 and size in the trailer are right and the
//! mutation reaches the reader), and mutations of the compressed stream itself: header flags, the
//! trailer's size and CRC, a second member, a decompression bomb.

use std::io::Write;

use rand::Rng as _;

use super::bytes;
use crate::Rng;

/// `data` gzipped (fast level: the campaigns compress every iteration).
pub fn compress(data: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    // Writing to a Vec cannot fail.
    let _ = enc.write_all(data);
    enc.finish().unwrap_or_default()
}

/// `data` gunzipped, or `None` when it is not gzip (for splitting seeds).
pub fn decompress(data: &[u8]) -> Option<Vec<u8>> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::MultiGzDecoder::new(data).read_to_end(&mut out).ok()?;
    Some(out)
}

/// One mutation of a gzip stream.
pub fn mutate_raw(rng: &mut Rng, gz: &mut Vec<u8>) {
    let len = gz.len();
    match rng.gen_range(0..6) {
        // Header flags (FTEXT, FHCRC, FEXTRA, FNAME, FCOMMENT, reserved bits) and method.
        0 if len > 3 => gz[3] = rng.gen(),
        1 if len > 2 => gz[2] = *super::pick(rng, &[0u8, 7, 8, 9, 255]),
        // The trailer: ISIZE and CRC-32 lie.
        2 if len >= 8 => {
            let at = len - if rng.gen_bool(0.5) { 4 } else { 8 };
            let v = bytes::lie_u32(rng, 0);
            bytes::put(gz, at, &v.to_le_bytes());
        }
        // A second member (what `cat a.gz b.gz` gives), or garbage after the first.
        3 => {
            let tail = if rng.gen_bool(0.5) { compress(b"\n0 0 0\n") } else { (0..rng.gen_range(1..32)).map(|_| rng.gen()).collect() };
            gz.extend(tail);
        }
        // A small bomb appended as a second member: 64 MiB of newlines in about 64 KiB.
        4 if rng.gen_bool(0.05) => gz.extend(bomb()),
        _ => bytes::mutate(rng, gz),
    }
}

/// A gzip member of 64 MiB of newlines (about 64 KiB compressed), made once per process.
fn bomb() -> &'static [u8] {
    static BOMB: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BOMB.get_or_init(|| {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        let chunk = vec![b'\n'; 1 << 20];
        for _ in 0..64 {
            let _ = enc.write_all(&chunk);
        }
        enc.finish().unwrap_or_default()
    })
}
