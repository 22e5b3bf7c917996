//! Gzip inflation with a stated cap, so that a decompression bomb is an error and not an
//! out-of-memory kill: every reader of `.gz` input (BVH here, humanoid CSV in the robot crate)
//! inflates through [`gunzip_capped`].
//!
//! The cap is [`INFLATE_HEADROOM`] plus the compressed size, so that reading a file holds at most
//! 48 MiB plus twice its size (the compressed bytes and what they inflated to). Motion text deflates
//! 3-6x, so a file of up to about 12 MiB compressed always fits; a larger one that inflates past the
//! cap is refused with the cap named (decompress it first: plain files are sized from the file).

use std::io::Read;

/// Bytes an inflated file may hold beyond its compressed size.
pub const INFLATE_HEADROOM: u64 = 48 << 20;

/// The gzip stream (one or more members) in `compressed`, inflated; an `InvalidData` error when it
/// is corrupt or inflates past `INFLATE_HEADROOM + compressed.len()` bytes.
pub fn gunzip_capped(compressed: &[u8]) -> std::io::Result<Vec<u8>> {
    let cap = INFLATE_HEADROOM + compressed.len() as u64;
    // Text deflates about 4x: a good first guess saves most of the regrowth (capacity beyond what
    // is written costs address space, not memory).
    let mut out = Vec::with_capacity((compressed.len() as u64 * 4).min(cap) as usize);
    flate2::read::MultiGzDecoder::new(compressed).take(cap + 1).read_to_end(&mut out)?;
    if out.len() as u64 > cap {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "inflates past {cap} bytes from {} compressed (the cap is 48 MiB plus the compressed size, against decompression bombs); decompress it first to read it",
                compressed.len()
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn gzip(data: &[u8]) -> Vec<u8> {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(data).unwrap();
        enc.finish().unwrap()
    }

    #[test]
    fn round_trip_multi_member_and_corruption() {
        let text = b"HIERARCHY\nROOT Hips\n".repeat(1000);
        assert_eq!(gunzip_capped(&gzip(&text)).unwrap(), text);
        // Two members, as `cat a.gz b.gz` makes: both come out.
        let mut two = gzip(b"first ");
        two.extend(gzip(b"second"));
        assert_eq!(gunzip_capped(&two).unwrap(), b"first second");
        let mut bad = gzip(&text);
        bad.truncate(bad.len() / 2);
        assert!(gunzip_capped(&bad).is_err(), "a truncated stream is an error");
    }

    #[test]
    fn a_bomb_is_refused_at_the_cap() {
        // 64 MiB of zeros deflate to about 64 KiB: past 48 MiB + 64 KiB.
        let zeros = vec![0u8; 64 << 20];
        let bomb = gzip(&zeros);
        assert!(bomb.len() < 1 << 20);
        let err = gunzip_capped(&bomb).unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::InvalidData);
        assert!(err.to_string().contains("decompression bombs"), "{err}");
        // Below the cap is read whole.
        let below = gzip(&zeros[..40 << 20]);
        assert_eq!(gunzip_capped(&below).unwrap().len(), 40 << 20);
    }
}
