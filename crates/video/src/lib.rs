//! MP4 (H.264) video for rendered RGB frames.
//!
//! The simulator renders egocentric RGB frames (e.g. 224x224 at 30 fps, `u8` HWC); [`Mp4Writer`]
//! encodes them with OpenH264 into an MP4 that PyAV / ffmpeg read without our code (the LeRobot v2.1
//! `videos/` layout and rollout videos). [`read_mp4_rgb`] decodes such a file back to RGB for checks.
//!
//! Video latents for Stage II ([`codec`]): the [`VideoCodec`] trait in Wan2.2-TI2V's latent geometry
//! (first frame alone, then groups of 4; 16 x 16 spatial compression; 48 channels), the built-in
//! linear [`PcaCodec`] fitted on demonstration frames ([`fit_from_demos`]), its per-frame slot
//! projections for samples starting at any frame, and [`resize_rgb_area`], the one resize to the
//! codec's size.
//!
//! Stream layout written (and relied on by the reader):
//! * one `avc1` video track, H.264 constrained baseline, 4:2:0 8-bit (`yuv420p`), BT.601 limited range
//!   (the matrix OpenH264's RGB->YUV conversion uses, signalled in the SPS VUI);
//! * no B-frames: decode order == presentation order, no `ctts` box;
//! * track timescale `fps * 512` ticks per second, so every sample lasts exactly 512 ticks and frame `i`
//!   is presented at exactly `i / fps` seconds (ffmpeg uses the same 15360 for 30 fps);
//! * SPS / PPS only in the `avcC` sample entry, never in-band.

#![warn(missing_docs)]

pub mod codec;
mod fit;
mod pca;
mod reader;
mod resize;
mod writer;

use std::path::PathBuf;

pub use codec::{
    pixel_to_unit, projection_floats_per_frame, unit_to_pixel, BasisFit, CodecError, EpisodeProjections, PcaCodec, PcaCodecConfig,
    PcaFitStats, PcaFitter, SampleLatents, VideoCodec, ACTION_VIDEO_RATIO, FUTURE_LATENTS, GROUP_FRAMES, LATENT_CHANNELS,
    SPATIAL_COMPRESSION,
};
pub use fit::{dataset_videos, fit_from_demos, heldout_count, read_frames_resized, DatasetVideos, FitReport, PooledError, Reconstruction};
pub use reader::{read_mp4_rgb, DecodedVideo};
pub use resize::resize_rgb_area;
pub use writer::{Mp4Writer, VideoSummary};

/// Codec name as ffmpeg / PyAV report it (`stream.codec_context.name`).
pub const CODEC: &str = "h264";
/// Pixel format as ffmpeg / PyAV report it (`stream.codec_context.pix_fmt`).
pub const PIX_FMT: &str = "yuv420p";

/// MP4 track ticks per frame: the track timescale is `fps * TICKS_PER_FRAME`.
const TICKS_PER_FRAME: u32 = 512;
/// Largest frame side OpenH264 accepts (level 5.2, 3840x2160 either orientation), in pixels.
const MAX_SIDE: u32 = 3840;
/// Largest frame area OpenH264 accepts, in pixels.
const MAX_AREA: u32 = 3840 * 2160;

/// Size and rate of a video: `width x height` pixels, `fps` frames per second.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoConfig {
    /// Frame width in pixels; even (4:2:0 chroma is subsampled 2x horizontally).
    pub width: u32,
    /// Frame height in pixels; even (4:2:0 chroma is subsampled 2x vertically).
    pub height: u32,
    /// Frames per second; an integer so that `1 / fps` is a whole number of MP4 ticks.
    pub fps: u32,
}

impl VideoConfig {
    /// Bytes in one RGB frame (`width * height * 3`, HWC `u8`).
    pub fn frame_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Checks that OpenH264 and the MP4 container can represent this size and rate.
    pub fn validate(&self) -> Result<(), VideoError> {
        let reason = if self.width == 0 || self.height == 0 {
            Some("width and height must be positive")
        } else if !self.width.is_multiple_of(2) || !self.height.is_multiple_of(2) {
            Some("width and height must be even (yuv420p subsamples chroma 2x2)")
        } else if self.width.max(self.height) > MAX_SIDE || self.width * self.height > MAX_AREA {
            Some("larger than OpenH264's 3840x2160 limit")
        } else if self.fps == 0 {
            Some("fps must be positive")
        } else if self.fps.checked_mul(TICKS_PER_FRAME).is_none() {
            Some("fps too large for a 32-bit MP4 timescale")
        } else {
            None
        };
        match reason {
            Some(reason) => Err(VideoError::BadConfig {
                width: self.width,
                height: self.height,
                fps: self.fps,
                reason,
            }),
            None => Ok(()),
        }
    }
}

/// Everything that can go wrong writing or reading a video; each variant names the file concerned.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The video file could not be created or renamed into place.
    #[error(transparent)]
    Write(#[from] wbwam_atomic::AtomicError),
    /// A file system operation on `path` failed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// File or directory the operation was on.
        path: PathBuf,
        /// What was being done, e.g. "create", "rename to ...".
        op: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The requested frame size or rate cannot be encoded.
    #[error("bad video config {width}x{height} @ {fps} fps: {reason}")]
    BadConfig {
        /// Requested width in pixels.
        width: u32,
        /// Requested height in pixels.
        height: u32,
        /// Requested frames per second.
        fps: u32,
        /// Which constraint was violated.
        reason: &'static str,
    },
    /// A pushed frame does not hold `width * height * 3` bytes.
    #[error("{path}: frame {index} has {got} bytes, expected {expected} ({width}x{height}x3 RGB u8)")]
    FrameLength {
        /// Target video file.
        path: PathBuf,
        /// Index of the offending frame (frames pushed before it).
        index: usize,
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        got: usize,
        /// Video width in pixels.
        width: u32,
        /// Video height in pixels.
        height: u32,
    },
    /// `finish` was called before any frame was pushed: an MP4 without frames has no decoder config.
    #[error("{path}: no frames were pushed, refusing to write an empty video")]
    NoFrames {
        /// Target video file.
        path: PathBuf,
    },
    /// OpenH264's encoder failed or produced an unusable bitstream.
    #[error("{path}: H.264 encoder, frame {index}: {message}")]
    Encoder {
        /// Target video file.
        path: PathBuf,
        /// Index of the frame being encoded.
        index: usize,
        /// What went wrong.
        message: String,
    },
    /// OpenH264's decoder failed on a sample, or returned the wrong number or size of pictures.
    #[error("{path}: H.264 decoder: {message}")]
    Decoder {
        /// Video file being read.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The file is not an MP4 with one well-formed H.264 track.
    #[error("{path}: malformed MP4: {message}")]
    Mp4 {
        /// Video file concerned.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
}

/// Peak signal-to-noise ratio of `b` against `a` in dB, over all bytes of two `u8` images (peak 255).
///
/// Identical inputs give `f64::INFINITY`. Panics if the lengths differ or are zero: comparing images
/// of different sizes is a bug in the caller, not a data condition.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len(), "psnr: images differ in length");
    assert!(!a.is_empty(), "psnr: empty images");
    let sse: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = u64::from(x.abs_diff(y));
            d * d
        })
        .sum();
    if sse == 0 {
        return f64::INFINITY;
    }
    let mse = sse as f64 / a.len() as f64;
    10.0 * (255.0 * 255.0 / mse).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_known_values() {
        let a = [10u8; 100];
        assert_eq!(psnr(&a, &a), f64::INFINITY);
        // Every byte off by 1: MSE 1, PSNR = 20 log10(255) = 48.13 dB.
        let b = [11u8; 100];
        assert!((psnr(&a, &b) - 48.1308).abs() < 1e-3);
    }

    #[test]
    fn writer_can_move_to_another_thread() {
        fn assert_send<T: Send>() {}
        assert_send::<Mp4Writer>();
    }

    #[test]
    fn config_validation() {
        let ok = VideoConfig { width: 224, height: 224, fps: 30 };
        assert!(ok.validate().is_ok());
        assert_eq!(ok.frame_len(), 224 * 224 * 3);
        for bad in [
            VideoConfig { width: 223, ..ok },
            VideoConfig { height: 0, ..ok },
            VideoConfig { fps: 0, ..ok },
            VideoConfig { width: 4000, ..ok },
        ] {
            assert!(matches!(bad.validate(), Err(VideoError::BadConfig { .. })), "{bad:?}");
        }
    }
}
