//! Atomic MP4 writer: RGB frames -> OpenH264 -> `avc1` samples in a temporary sibling file, renamed on
//! `finish`.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use wbwam_atomic::PendingFile;
use mp4::{AvcConfig, MediaConfig, Mp4Config, Mp4Sample, TrackConfig, TrackType};
use openh264::encoder::{
    Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange, RateControlMode, VuiConfig,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};
use openh264::OpenH264API;

use crate::{VideoConfig, VideoError, CODEC, PIX_FMT, TICKS_PER_FRAME};

/// NAL unit type of a sequence parameter set (H.264 Table 7-1).
const NAL_SPS: u8 = 7;
/// NAL unit type of a picture parameter set (H.264 Table 7-1).
const NAL_PPS: u8 = 8;

/// Intra (IDR) period in frames (1/3 s at 30 fps): a random-access seek (LeRobot decodes frames at
/// arbitrary timestamps) decodes at most 9 frames past a keyframe, and quality dips less late in a GOP.
/// Measured on the 224x224 test scene at QP 20: +6% bytes over a 30-frame period (668 vs 632 kbit/s),
/// min luma PSNR 44.8 vs 41.0 dB. OpenH264's scene-change detection may add IDRs in between.
const INTRA_PERIOD_FRAMES: u32 = 10;
/// Quantiser (H.264 scale 0..=51, lower is better), pinned by setting the QP range to `QP..=QP`.
/// QP 20 on the 224x224 test scene: luma PSNR 47.0 dB mean / 44.8 dB min at 668 kbit/s; QP 18 costs
/// 20% more bytes for +1.3 dB, QP 22 saves 10% for -1.2 dB. (RGB PSNR is capped near 29-34 dB on that
/// saturated scene by 4:2:0 chroma subsampling alone, not by the codec.)
const QP: u8 = 20;

/// Summary of a finished video file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoSummary {
    /// Frames written (== frames pushed; OpenH264 frame skipping is off).
    pub frames: usize,
    /// Size of the final file in bytes.
    pub bytes: u64,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames per second.
    pub fps: u32,
    /// Codec name as ffmpeg reports it: "h264".
    pub codec: &'static str,
    /// Pixel format as ffmpeg reports it: "yuv420p".
    pub pix_fmt: &'static str,
}

/// Encodes RGB frames into an H.264 MP4 at `path`.
///
/// Frames go to a hidden temporary sibling ([`PendingFile`]: same directory, so the rename is
/// atomic); [`Mp4Writer::finish`] writes the `moov` index and renames it onto `path`. A writer dropped
/// without `finish` (early return, panic) removes its temporary file, so `path` never holds a
/// half-written video.
pub struct Mp4Writer {
    path: PathBuf,
    config: VideoConfig,
    encoder: Encoder,
    /// I420 staging buffer for the RGB -> YUV conversion, reused across frames.
    yuv: YUVBuffer,
    mp4: mp4::Mp4Writer<BufWriter<File>>,
    /// SPS and PPS of the stream (without start codes), set by the first frame; the track is added then.
    param_sets: Option<(Vec<u8>, Vec<u8>)>,
    frames: usize,
    /// The temporary file, removed if the writer is dropped unfinished; declared last so that the
    /// file handle above is closed before that.
    temp: PendingFile,
}

impl Mp4Writer {
    /// Starts a video at `path` (written to a temporary sibling until [`Mp4Writer::finish`]).
    pub fn create(path: &Path, config: VideoConfig) -> Result<Self, VideoError> {
        config.validate()?;
        let (temp, file) = PendingFile::create(path)
            .map_err(|e| VideoError::Io { path: e.path, op: "create temporary video file".into(), source: e.source })?;
        let mp4_config = Mp4Config {
            major_brand: (*b"isom").into(),
            minor_version: 512,
            compatible_brands: vec![(*b"isom").into(), (*b"iso2").into(), (*b"avc1").into(), (*b"mp41").into()],
            // Movie timescale == track timescale, so the per-sample tkhd duration conversion is exact.
            timescale: config.fps * TICKS_PER_FRAME,
        };
        let mp4 = mp4::Mp4Writer::write_start(BufWriter::new(file), &mp4_config)
            .map_err(|e| mp4_error(temp.temp_path(), &e))?;

        let encoder = Encoder::with_api_config(OpenH264API::from_source(), encoder_config(config.fps)).map_err(
            |e| VideoError::Encoder { path: path.to_path_buf(), index: 0, message: e.to_string() },
        )?;
        Ok(Self {
            path: path.to_path_buf(),
            config,
            encoder,
            yuv: YUVBuffer::new(config.width as usize, config.height as usize),
            mp4,
            param_sets: None,
            frames: 0,
            temp,
        })
    }

    /// Encodes one frame: `rgb` is HWC `u8`, `height * width * 3` bytes, rows top to bottom.
    pub fn push_rgb(&mut self, rgb: &[u8]) -> Result<(), VideoError> {
        let expected = self.config.frame_len();
        if rgb.len() != expected {
            return Err(VideoError::FrameLength {
                path: self.path.clone(),
                index: self.frames,
                expected,
                got: rgb.len(),
                width: self.config.width,
                height: self.config.height,
            });
        }
        let index = self.frames;
        let encoder_err = |message: String| VideoError::Encoder { path: self.path.clone(), index, message };
        let dims = (self.config.width as usize, self.config.height as usize);
        self.yuv.read_rgb8(RgbSliceU8::new(rgb, dims));

        let stream = self.encoder.encode(&self.yuv).map_err(|e| encoder_err(e.to_string()))?;
        let frame_type = stream.frame_type();
        // A skipped frame would shift every later timestamp by one frame; skipping is disabled in
        // `encoder_config`, so this is a hard error rather than something to paper over.
        if !matches!(frame_type, FrameType::IDR | FrameType::I | FrameType::P) {
            return Err(encoder_err(format!("encoder returned frame type {frame_type:?}, not a coded picture")));
        }
        let mut sample = Vec::new();
        let (mut sps, mut pps) = (None, None);
        for layer in (0..stream.num_layers()).filter_map(|l| stream.layer(l)) {
            for nal in (0..layer.nal_count()).filter_map(|n| layer.nal_unit(n)) {
                let nal = strip_start_code(nal).ok_or_else(|| encoder_err("NAL unit without start code".into()))?;
                match nal[0] & 0x1f {
                    NAL_SPS => sps = Some(nal.to_vec()),
                    NAL_PPS => pps = Some(nal.to_vec()),
                    _ => {
                        // MP4 stores NAL units with a 4-byte big-endian length prefix (avcC length_size 4).
                        let len = u32::try_from(nal.len()).map_err(|_| encoder_err("NAL unit over 4 GiB".into()))?;
                        sample.extend_from_slice(&len.to_be_bytes());
                        sample.extend_from_slice(nal);
                    }
                }
            }
        }
        if sample.is_empty() {
            return Err(encoder_err("encoder returned no slice data".into()));
        }
        self.check_param_sets(index, sps, pps)?;

        let sample = Mp4Sample {
            start_time: index as u64 * u64::from(TICKS_PER_FRAME),
            duration: TICKS_PER_FRAME,
            rendering_offset: 0,
            is_sync: matches!(frame_type, FrameType::IDR),
            bytes: sample.into(),
        };
        self.mp4.write_sample(1, &sample).map_err(|e| mp4_error(self.temp.temp_path(), &e))?;
        self.frames += 1;
        Ok(())
    }

    /// Records the parameter sets of the first frame (adding the track, whose `avcC` needs them) and
    /// checks that later IDR frames repeat them unchanged: they live only in the sample entry.
    fn check_param_sets(&mut self, index: usize, sps: Option<Vec<u8>>, pps: Option<Vec<u8>>) -> Result<(), VideoError> {
        let encoder_err = |message: &str| VideoError::Encoder { path: self.path.clone(), index, message: message.into() };
        match (&self.param_sets, sps, pps) {
            (None, Some(sps), Some(pps)) => {
                if sps.len() < 4 {
                    return Err(encoder_err("SPS shorter than 4 bytes"));
                }
                let avc = AvcConfig {
                    width: self.config.width as u16,
                    height: self.config.height as u16,
                    seq_param_set: sps.clone(),
                    pic_param_set: pps.clone(),
                };
                let track = TrackConfig {
                    track_type: TrackType::Video,
                    timescale: self.config.fps * TICKS_PER_FRAME,
                    language: "und".into(),
                    media_conf: MediaConfig::AvcConfig(avc),
                };
                self.mp4.add_track(&track).map_err(|e| mp4_error(self.temp.temp_path(), &e))?;
                self.param_sets = Some((sps, pps));
                Ok(())
            }
            (None, _, _) => Err(encoder_err("first frame lacks SPS/PPS")),
            (Some((old_sps, old_pps)), sps, pps) => {
                let changed = sps.is_some_and(|s| &s != old_sps) || pps.is_some_and(|p| &p != old_pps);
                if changed {
                    Err(encoder_err("encoder changed SPS/PPS mid-stream"))
                } else {
                    Ok(())
                }
            }
        }
    }

    /// Flushes the samples, writes the `moov` index, syncs and renames the file onto the target path.
    pub fn finish(mut self) -> Result<VideoSummary, VideoError> {
        if self.frames == 0 {
            return Err(VideoError::NoFrames { path: self.path });
        }
        self.mp4.write_end().map_err(|e| mp4_error(self.temp.temp_path(), &e))?;
        let temp_path = self.temp.temp_path().to_path_buf();
        let io_err = |op: &str, source| VideoError::Io { path: temp_path.clone(), op: op.into(), source };
        let file = self.mp4.into_writer().into_inner().map_err(|e| io_err("flush", e.into_error()))?;
        let bytes = file.metadata().map_err(|e| io_err("stat", e))?.len();
        // fsync, rename onto `path`, fsync the folder.
        self.temp.commit(file)?;
        Ok(VideoSummary {
            frames: self.frames,
            bytes,
            width: self.config.width,
            height: self.config.height,
            fps: self.config.fps,
            codec: CODEC,
            pix_fmt: PIX_FMT,
        })
    }
}

/// OpenH264 settings for small (224x224) simulator frames: constant QP, fixed GOP, no frame skipping.
fn encoder_config(fps: u32) -> EncoderConfig {
    EncoderConfig::new()
        // Default is on: the rate controller then drops frames, which breaks frame i <-> time i/fps.
        .skip_frames(false)
        // Constant quality, not a bitrate target: without frame skipping OpenH264 cannot hold a bitrate
        // anyway (it warns so for the Quality/Bitrate modes), and `Off` ignores the QP range (always
        // QP 26). The buffer-based mode clips every frame's QP to the range, so `QP..=QP` pins it
        // (scene-change frames get QP + 2).
        .rate_control_mode(RateControlMode::Bufferbased)
        .qp(QpRange::new(QP, QP))
        .max_frame_rate(FrameRate::from_hz(fps as f32))
        .intra_frame_period(IntraFramePeriod::from_num_frames(INTRA_PERIOD_FRAMES))
        .complexity(Complexity::High)
        // One thread: byte-identical output for identical input, and the simulator parallelises over
        // episodes anyway.
        .num_threads(1)
        // OpenH264 converts RGB -> YUV with BT.601 limited-range coefficients; say so in the VUI so
        // ffmpeg / PyAV convert back with the same matrix.
        .vui(VuiConfig::bt601())
}

/// The NAL unit without its Annex B start code (`00 00 01` or `00 00 00 01`); `None` if it has none or
/// is empty after it.
fn strip_start_code(nal: &[u8]) -> Option<&[u8]> {
    let zeros = nal.iter().take_while(|&&b| b == 0).count();
    if zeros < 2 || nal.get(zeros) != Some(&1) || nal.len() <= zeros + 1 {
        return None;
    }
    Some(&nal[zeros + 1..])
}

/// Wraps an `mp4` crate error with the file it concerns.
pub(crate) fn mp4_error(path: &Path, e: &mp4::Error) -> VideoError {
    VideoError::Mp4 { path: path.to_path_buf(), message: e.to_string() }
}
