//! Decoding an H.264 MP4 back to RGB with OpenH264, for checks and tests.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use mp4::{MediaType, Mp4Reader};
use openh264::decoder::{DecodedYUV, Decoder, DecoderConfig};
use openh264::formats::YUVSource;
use openh264::OpenH264API;

use crate::writer::mp4_error;
use crate::VideoError;

/// Every frame of a video, decoded to RGB.
#[derive(Debug, Clone)]
pub struct DecodedVideo {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames per second: track timescale over the first sample's duration.
    pub fps: f64,
    /// Frames in presentation order, each HWC `u8` RGB of `height * width * 3` bytes.
    pub frames: Vec<Vec<u8>>,
    /// Presentation time of each frame in seconds (decode time + composition offset, over the timescale).
    pub timestamps_s: Vec<f64>,
}

/// Decodes every frame of the first H.264 track of the MP4 at `path` with OpenH264's decoder.
///
/// Expects what [`crate::Mp4Writer`] writes (no B-frames, so decode order is presentation order);
/// fails if the decoder returns a different number of pictures than the track has samples.
pub fn read_mp4_rgb(path: &Path) -> Result<DecodedVideo, VideoError> {
    let malformed = |message: String| VideoError::Mp4 { path: path.to_path_buf(), message };
    let decoder_err = |message: String| VideoError::Decoder { path: path.to_path_buf(), message };

    let file = File::open(path).map_err(|source| VideoError::Io { path: path.to_path_buf(), op: "open".into(), source })?;
    let size = file
        .metadata()
        .map_err(|source| VideoError::Io { path: path.to_path_buf(), op: "stat".into(), source })?
        .len();
    let mut mp4 = Mp4Reader::read_header(BufReader::new(file), size).map_err(|e| mp4_error(path, &e))?;

    let track = mp4
        .tracks()
        .values()
        .filter(|t| matches!(t.media_type(), Ok(MediaType::H264)))
        .min_by_key(|t| t.track_id())
        .ok_or_else(|| malformed("no H.264 track".into()))?;
    let track_id = track.track_id();
    let (width, height) = (u32::from(track.width()), u32::from(track.height()));
    let timescale = track.timescale();
    let sample_count = track.sample_count();
    let avcc = &track
        .trak
        .mdia
        .minf
        .stbl
        .stsd
        .avc1
        .as_ref()
        .ok_or_else(|| malformed("H.264 track without avc1 sample entry".into()))?
        .avcc;
    let length_size = usize::from(avcc.length_size_minus_one & 0x3) + 1;
    // Annex B parameter sets, fed to the decoder before every sync sample so decoding never depends on
    // whether the stream also carries them in-band.
    let mut param_sets = Vec::new();
    for nal in avcc.sequence_parameter_sets.iter().chain(&avcc.picture_parameter_sets) {
        param_sets.extend_from_slice(&[0, 0, 0, 1]);
        param_sets.extend_from_slice(&nal.bytes);
    }
    if timescale == 0 || width == 0 || height == 0 {
        return Err(malformed(format!("track has timescale {timescale}, size {width}x{height}")));
    }

    let mut decoder = Decoder::with_api_config(OpenH264API::from_source(), DecoderConfig::new())
        .map_err(|e| decoder_err(e.to_string()))?;
    let frame_len = width as usize * height as usize * 3;
    // The header's sample count is only a hint: a corrupt file must not reserve gigabytes.
    let hint = (sample_count as usize).min(4096);
    let mut frames = Vec::with_capacity(hint);
    let mut timestamps_s = Vec::with_capacity(hint);
    let mut fps = 0.0;
    let mut annex_b = Vec::new();
    let to_rgb = |image: &DecodedYUV<'_>, frames: &mut Vec<Vec<u8>>| -> Result<(), VideoError> {
        if image.dimensions() != (width as usize, height as usize) {
            return Err(decoder_err(format!(
                "picture {} is {:?}, track says {width}x{height}",
                frames.len(),
                image.dimensions()
            )));
        }
        let mut rgb = vec![0u8; frame_len];
        image.write_rgb8(&mut rgb);
        frames.push(rgb);
        Ok(())
    };

    for sample_id in 1..=sample_count {
        let sample = mp4
            .read_sample(track_id, sample_id)
            .map_err(|e| mp4_error(path, &e))?
            .ok_or_else(|| malformed(format!("sample {sample_id} of {sample_count} missing")))?;
        if sample_id == 1 {
            fps = f64::from(timescale) / f64::from(sample.duration.max(1));
        }
        let pts = sample.start_time as i64 + i64::from(sample.rendering_offset);
        timestamps_s.push(pts as f64 / f64::from(timescale));

        annex_b.clear();
        if sample.is_sync {
            annex_b.extend_from_slice(&param_sets);
        }
        length_prefixed_to_annex_b(&sample.bytes, length_size, &mut annex_b)
            .map_err(|m| malformed(format!("sample {sample_id}: {m}")))?;
        if let Some(image) = decoder.decode(&annex_b).map_err(|e| decoder_err(format!("sample {sample_id}: {e}")))? {
            to_rgb(&image, &mut frames)?;
        }
    }
    for image in decoder.flush_remaining().map_err(|e| decoder_err(format!("flush: {e}")))? {
        to_rgb(&image, &mut frames)?;
    }
    if frames.len() != timestamps_s.len() {
        return Err(decoder_err(format!("{} samples but {} decoded pictures", timestamps_s.len(), frames.len())));
    }
    Ok(DecodedVideo { width, height, fps, frames, timestamps_s })
}

/// Appends the NAL units of an MP4 sample (each prefixed by a `length_size`-byte big-endian length) to
/// `out` in Annex B form (each prefixed by `00 00 00 01`), as OpenH264's decoder expects.
fn length_prefixed_to_annex_b(mut sample: &[u8], length_size: usize, out: &mut Vec<u8>) -> Result<(), String> {
    while !sample.is_empty() {
        if sample.len() < length_size {
            return Err(format!("{} trailing bytes, shorter than a NAL length field", sample.len()));
        }
        let (len_bytes, rest) = sample.split_at(length_size);
        let len = len_bytes.iter().fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
        if len == 0 || len > rest.len() {
            return Err(format!("NAL length {len} with {} bytes left", rest.len()));
        }
        out.extend_from_slice(&[0, 0, 0, 1]);
        out.extend_from_slice(&rest[..len]);
        sample = &rest[len..];
    }
    Ok(())
}
