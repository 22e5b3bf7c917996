//! Decoding an H.264 MP4 back to RGB with OpenH264, for checks and tests.

use std::cell::Cell;
use std::fs::File;
use std::io::{self, BufReader, Read, Seek, SeekFrom};
use std::path::Path;
use std::rc::Rc;

use mp4::{MediaType, Mp4Reader, Mp4Track};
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
    let forward_only = Rc::new(Cell::new(true));
    let reader = ForwardOnly { inner: BufReader::new(file), forward_only: Rc::clone(&forward_only) };
    let mut mp4 = Mp4Reader::read_header(reader, size).map_err(|e| mp4_error(path, &e))?;
    forward_only.set(false);
    if !mp4.moofs.is_empty() {
        return Err(malformed("fragmented MP4 (moof boxes) is not supported".into()));
    }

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
    if timescale == 0 || width == 0 || height == 0 || sample_count == 0 {
        return Err(malformed(format!("track has timescale {timescale}, size {width}x{height}, {sample_count} samples")));
    }
    check_sample_tables(track, sample_count, size).map_err(malformed)?;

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

/// A reader that refuses to seek backwards while `forward_only` is set. mp4 0.14 skips a box by
/// seeking to its start plus its size, so a box of size 0 to 7 inside another seeks back into
/// itself and `Mp4Reader::read_header` loops forever (found by wbwam-fuzz). No box of a
/// well-formed file ends before reading has got there, so while the header is parsed every seek
/// goes forward; sample reads (after the header) seek anywhere.
struct ForwardOnly<R> {
    inner: R,
    forward_only: Rc<Cell<bool>>,
}

impl<R: Read> Read for ForwardOnly<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.inner.read(buf)
    }
}

impl<R: Seek> Seek for ForwardOnly<R> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        if self.forward_only.get() {
            let here = self.inner.stream_position()?;
            let target = match to {
                SeekFrom::Start(p) => Some(p),
                SeekFrom::Current(d) => here.checked_add_signed(d),
                SeekFrom::End(_) => None,
            };
            if let Some(t) = target.filter(|&t| t < here) {
                let message = format!("a box ends at byte {t}, before byte {here} where reading had got to (a box size smaller than its header)");
                return Err(io::Error::new(io::ErrorKind::InvalidData, message));
            }
        }
        self.inner.seek(to)
    }
}

/// The sample tables of `track` must cover every one of its `samples` and no sample may be larger
/// than the file (`bytes`): mp4 0.14 allocates a sample's stated size before reading it, divides
/// by `samples_per_chunk`, and unwraps a missing `stts` entry or one whose running count
/// overflows (found by wbwam-fuzz).
fn check_sample_tables(track: &Mp4Track, samples: u32, bytes: u64) -> Result<(), String> {
    let stbl = &track.trak.mdia.minf.stbl;
    // mp4 0.14 sums a table's counts in u32 starting from 1 (the first sample's id), so the sum
    // must stay below u32::MAX as well as cover every sample.
    let covers = |table: &str, counts: &mut dyn Iterator<Item = u32>| {
        let sum: u64 = counts.map(u64::from).sum();
        if sum < u64::from(samples) {
            Err(format!("{table} covers {sum} of the track's {samples} samples"))
        } else if sum >= u64::from(u32::MAX) {
            Err(format!("{table} counts sum to {sum}, past 2^32 - 2"))
        } else {
            Ok(())
        }
    };
    covers("stts", &mut stbl.stts.entries.iter().map(|e| e.sample_count))?;
    if let Some(ctts) = &stbl.ctts {
        covers("ctts", &mut ctts.entries.iter().map(|e| e.sample_count))?;
    }
    if samples > 0 && stbl.stsc.entries.is_empty() {
        return Err("stsc has no entries".into());
    }
    if let Some(e) = stbl.stsc.entries.iter().find(|e| e.first_chunk == 0 || e.samples_per_chunk == 0) {
        return Err(format!("stsc entry with first chunk {} and {} samples per chunk", e.first_chunk, e.samples_per_chunk));
    }
    let stsz = &stbl.stsz;
    if stsz.sample_size == 0 && stsz.sample_sizes.len() < samples as usize {
        return Err(format!("stsz sizes {} of the track's {samples} samples", stsz.sample_sizes.len()));
    }
    let largest = stsz.sample_sizes.iter().copied().max().unwrap_or(0).max(stsz.sample_size);
    if u64::from(largest) > bytes {
        return Err(format!("stsz says a sample of {largest} bytes, the file holds {bytes}"));
    }
    Ok(())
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
