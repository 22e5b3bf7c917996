//! Fitting [`PcaCodec`] on LeRobot v2.1 demonstration datasets (as `wbwam sim demos` writes them),
//! with a held-out report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde_json::Value;

use crate::codec::{CodecError, PcaCodec, PcaCodecConfig, PcaFitStats, PcaFitter, VideoCodec, GROUP_FRAMES};
use crate::{psnr, read_mp4_rgb, resize_rgb_area};

/// One dataset's episodes and where their videos are.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetVideos {
    /// The dataset root.
    pub root: PathBuf,
    /// The video feature (e.g. `observation.images.ego`).
    pub video_key: String,
    /// `(episode index, mp4 path)` of every episode on disk, ascending.
    pub episodes: Vec<(usize, PathBuf)>,
}

/// The episodes of the LeRobot dataset at `root` with their video files for `video_key` (`None`:
/// the dataset's only video feature), by `meta/info.json`'s `video_path` template
/// (`videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`) and
/// `chunks_size`; episodes are those whose parquet files are on disk
/// ([`wbwam_lerobot::list_lerobot_episodes`]). A missing video is an error naming it.
pub fn dataset_videos(root: &Path, video_key: Option<&str>) -> Result<DatasetVideos, CodecError> {
    let info = wbwam_lerobot::read_lerobot_info(root)?;
    let info_path = root.join("meta").join("info.json");
    let bad = |reason: String| CodecError::Dataset { path: info_path.clone(), reason };
    let text = std::fs::read_to_string(&info_path).map_err(|source| CodecError::Io { path: info_path.clone(), source })?;
    let json: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let template = json.get("video_path").and_then(Value::as_str).ok_or_else(|| bad("no string `video_path`: the dataset has no videos".into()))?;
    let videos: Vec<&str> = json
        .get("features")
        .and_then(Value::as_object)
        .map(|f| f.iter().filter(|(_, v)| v.get("dtype").and_then(Value::as_str) == Some("video")).map(|(k, _)| k.as_str()).collect())
        .unwrap_or_default();
    let key = match video_key {
        Some(k) if videos.contains(&k) => k.to_string(),
        Some(k) => return Err(bad(format!("no video feature `{k}` (video features: {videos:?})"))),
        None => match videos.as_slice() {
            [one] => one.to_string(),
            _ => return Err(bad(format!("{} video features {videos:?}: name one (config `video_key`)", videos.len()))),
        },
    };
    let mut episodes = Vec::new();
    for ep in wbwam_lerobot::list_lerobot_episodes(root)? {
        let rel = fill_video_template(template, ep / info.chunks_size, ep, &key).map_err(bad)?;
        let path = root.join(rel);
        if !path.is_file() {
            return Err(CodecError::Dataset { path, reason: format!("the video of episode {ep} is missing") });
        }
        episodes.push((ep, path));
    }
    Ok(DatasetVideos { root: root.to_path_buf(), video_key: key, episodes })
}

/// Fills `{episode_chunk}`, `{episode_index}` (each with an optional `:0Nd`) and `{video_key}`.
fn fill_video_template(template: &str, chunk: usize, episode: usize, key: &str) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').ok_or_else(|| format!("`video_path` {template:?}: unclosed `{{`"))? + open;
        let spec = &rest[open + 1..close];
        let (name, format) = spec.split_once(':').unwrap_or((spec, ""));
        let width = match format {
            "" | "d" => 0,
            f => f
                .strip_prefix('0')
                .and_then(|w| w.strip_suffix('d'))
                .and_then(|w| w.parse::<usize>().ok())
                .ok_or_else(|| format!("`video_path` {template:?}: unsupported format `{spec}`"))?,
        };
        match name {
            "episode_chunk" => out.push_str(&format!("{chunk:0width$}")),
            "episode_index" => out.push_str(&format!("{episode:0width$}")),
            "video_key" => out.push_str(key),
            _ => return Err(format!("`video_path` {template:?}: unknown placeholder `{spec}`")),
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The episodes of `n` (ascending by index) held out: the last `ceil(n * fraction)`, at least one
/// when `n >= 2` and `fraction > 0`, never all of them.
pub fn heldout_count(n: usize, fraction: f64) -> usize {
    if n < 2 || fraction <= 0.0 {
        return 0;
    }
    ((n as f64 * fraction).ceil() as usize).clamp(1, n - 1)
}

/// Every frame of the MP4 at `path`, resized to `side x side` by [`resize_rgb_area`].
pub fn read_frames_resized(path: &Path, side: usize) -> Result<Vec<Vec<u8>>, CodecError> {
    let video = read_mp4_rgb(path)?;
    let (w, h) = (video.width as usize, video.height as usize);
    Ok(video.frames.par_iter().map(|f| resize_rgb_area(f, w, h, side, side)).collect())
}

/// What [`fit_from_demos`] did and how well the codec reconstructs held-out episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct FitReport {
    /// Datasets read.
    pub datasets: usize,
    /// Episodes fitted on.
    pub train_episodes: usize,
    /// Episodes held out (the last ~10 % of each dataset by episode index).
    pub heldout_episodes: usize,
    /// Frames of the fitted episodes (all offered to the patch sampler).
    pub train_frames: usize,
    /// Frames of the held-out episodes.
    pub heldout_frames: usize,
    /// The fit itself: patches sampled and offered, explained variance, iterations, seconds.
    pub stats: PcaFitStats,
    /// PSNR (dB, peak 255) of decoded current-frame latents against every held-out frame at the
    /// codec's size, over the pooled squared error of all of them; `NaN` without held-out episodes.
    pub psnr_current_db: f64,
    /// PSNR (dB) of decoded group latents against the held-out frames, groups of frames
    /// `4k..4k+4` of each episode (a partial last group left out), pooled.
    pub psnr_group_db: f64,
    /// Lowest per-frame PSNR of the current-frame reconstruction (dB).
    pub psnr_current_min_db: f64,
    /// Lowest per-group PSNR of the group reconstruction (dB).
    pub psnr_group_min_db: f64,
    /// Seconds reading, decoding and resizing the fitted episodes and sampling their patches.
    pub read_seconds: f64,
    /// Seconds of the fit proper (both covariances, eigenvectors, coefficient statistics).
    pub fit_seconds: f64,
    /// Seconds of the held-out evaluation (decoding included).
    pub eval_seconds: f64,
}

/// Fits a [`PcaCodec`] on the demonstration datasets `dirs` (LeRobot v2.1 with an H.264 video
/// feature, as `wbwam sim demos` writes), holding out `config.heldout_fraction` of each dataset's
/// episodes (the last by episode index) to measure reconstruction.
///
/// Frames are decoded ([`read_mp4_rgb`]), resized to `config.image_size` ([`resize_rgb_area`]) and
/// streamed into a [`PcaFitter`] episode by episode in dataset then episode order, so the codec
/// depends only on the data, the config and `seed`.
pub fn fit_from_demos(dirs: &[PathBuf], config: &PcaCodecConfig, seed: u64) -> Result<(PcaCodec, FitReport), CodecError> {
    config.validate()?;
    if dirs.is_empty() {
        return Err(CodecError::NoData("no dataset given".into()));
    }
    let side = config.image_size;
    let (mut train, mut heldout) = (Vec::new(), Vec::new());
    for dir in dirs {
        let d = dataset_videos(dir, config.video_key.as_deref())?;
        let n_held = heldout_count(d.episodes.len(), config.heldout_fraction);
        let split = d.episodes.len() - n_held;
        train.extend(d.episodes[..split].iter().map(|(_, p)| p.clone()));
        heldout.extend(d.episodes[split..].iter().map(|(_, p)| p.clone()));
    }
    if train.is_empty() {
        return Err(CodecError::NoData(format!("the datasets {dirs:?} have no episodes")));
    }
    let started = Instant::now();
    let mut fitter = PcaFitter::new(config, seed)?;
    let mut train_frames = 0;
    // Decode a few episodes at a time in parallel, offer them in order.
    let batch = rayon::current_num_threads().max(1);
    for paths in train.chunks(batch) {
        let episodes: Vec<Vec<Vec<u8>>> = paths.par_iter().map(|p| read_frames_resized(p, side)).collect::<Result<_, _>>()?;
        for frames in &episodes {
            train_frames += frames.len();
            fitter.add_episode(frames)?;
        }
    }
    let read_seconds = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let (codec, stats) = fitter.finish()?;
    let fit_seconds = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let mut eval = Reconstruction::default();
    let mut heldout_frames = 0;
    for path in &heldout {
        let frames = read_frames_resized(path, side)?;
        heldout_frames += frames.len();
        eval.add(&codec.reconstruction(&frames)?);
    }
    let report = FitReport {
        datasets: dirs.len(),
        train_episodes: train.len(),
        heldout_episodes: heldout.len(),
        train_frames,
        heldout_frames,
        stats,
        psnr_current_db: eval.current.psnr(),
        psnr_group_db: eval.group.psnr(),
        psnr_current_min_db: eval.current.min_db,
        psnr_group_min_db: eval.group.min_db,
        read_seconds,
        fit_seconds,
        eval_seconds: started.elapsed().as_secs_f64(),
    };
    Ok((codec, report))
}

/// Pooled squared error of reconstructions, for a PSNR over many frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PooledError {
    /// Sum of squared byte differences.
    pub sse: f64,
    /// Bytes compared.
    pub bytes: u64,
    /// Lowest PSNR of one item (frame or group), dB; infinite when none.
    pub min_db: f64,
}

impl Default for PooledError {
    fn default() -> Self {
        PooledError { sse: 0.0, bytes: 0, min_db: f64::INFINITY }
    }
}

impl PooledError {
    /// PSNR of the pooled error, dB (peak 255); `NaN` when nothing was compared.
    pub fn psnr(&self) -> f64 {
        if self.bytes == 0 {
            return f64::NAN;
        }
        let mse = self.sse / self.bytes as f64;
        if mse == 0.0 {
            f64::INFINITY
        } else {
            10.0 * (255.0f64 * 255.0 / mse).log10()
        }
    }

    /// Adds one item: `a` against `b`.
    pub fn add(&mut self, a: &[u8], b: &[u8]) {
        let sse: u64 = a.iter().zip(b).map(|(&x, &y)| u64::from(x.abs_diff(y)).pow(2)).sum();
        self.sse += sse as f64;
        self.bytes += a.len() as u64;
        self.min_db = self.min_db.min(psnr(a, b));
    }

    fn merge(&mut self, o: &PooledError) {
        self.sse += o.sse;
        self.bytes += o.bytes;
        self.min_db = self.min_db.min(o.min_db);
    }
}

/// Reconstruction error of a codec on frames ([`PcaCodec::reconstruction`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reconstruction {
    /// Every frame through `decode_current(encode_current(frame))`.
    pub current: PooledError,
    /// Frames `4k..4k+4` through `decode_group(encode_group(..))`.
    pub group: PooledError,
}

impl Reconstruction {
    /// Adds another's errors.
    pub fn add(&mut self, o: &Reconstruction) {
        self.current.merge(&o.current);
        self.group.merge(&o.group);
    }
}

impl PcaCodec {
    /// The reconstruction error of an episode's frames (at the codec's size, in order): every
    /// frame as a current frame, and consecutive groups of 4 (a partial last group left out).
    pub fn reconstruction(&self, frames: &[Vec<u8>]) -> Result<Reconstruction, CodecError> {
        let current = frames
            .par_iter()
            .map(|f| {
                let back = self.decode_current(&self.encode_current(f)?)?;
                let mut e = PooledError::default();
                e.add(f, &back);
                Ok(e)
            })
            .collect::<Result<Vec<_>, CodecError>>()?;
        let group = frames
            .par_chunks_exact(GROUP_FRAMES)
            .map(|g| {
                let back = self.decode_group(&self.encode_group(&std::array::from_fn(|j| g[j].as_slice()))?)?;
                let mut e = PooledError::default();
                let (a, b): (Vec<u8>, Vec<u8>) = (g.concat(), back.concat());
                e.add(&a, &b);
                Ok(e)
            })
            .collect::<Result<Vec<_>, CodecError>>()?;
        let mut r = Reconstruction::default();
        current.iter().for_each(|e| r.current.merge(e));
        group.iter().for_each(|e| r.group.merge(e));
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn video_template_and_heldout() {
        let t = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";
        assert_eq!(fill_video_template(t, 1, 1234, "observation.images.ego").unwrap(), "videos/chunk-001/observation.images.ego/episode_001234.mp4");
        assert!(fill_video_template("{nope}", 0, 0, "k").is_err());
        assert_eq!(heldout_count(10, 0.1), 1);
        assert_eq!(heldout_count(11, 0.1), 2);
        assert_eq!(heldout_count(100, 0.1), 10);
        assert_eq!(heldout_count(2, 0.1), 1);
        assert_eq!(heldout_count(1, 0.1), 0);
        assert_eq!(heldout_count(10, 0.0), 0);
    }
}
