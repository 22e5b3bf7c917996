//! Writing LeRobot v2.1 datasets, episode by episode, in the layout LeRobot's own
//! `LeRobotDataset.save_episode` produces:
//!
//! ```text
//! root/
//!   data/chunk-000/episode_000000.parquet        one row per frame
//!   videos/chunk-000/{video_key}/episode_000000.mp4
//!   meta/info.json  tasks.jsonl  episodes.jsonl  episodes_stats.jsonl  norm_stats.json
//! ```
//!
//! Chunks hold [`CHUNKS_SIZE`] episodes. An episode file has one `fixed_size_list<float32>[dim]`
//! column per float32 feature, in spec order, then `timestamp` (float32, s), `frame_index`,
//! `episode_index`, `index` (global frame number) and `task_index` (all int64), typed and annotated
//! (the `huggingface` features JSON, the `ARROW:schema` IPC schema) as pyarrow writes them for
//! LeRobot. Video features are not parquet columns: their mp4 files (encoded elsewhere) are moved in.
//!
//! `episodes_stats.jsonl` follows LeRobot's `compute_episode_stats`: per feature `min`, `max`,
//! `mean`, `std` (population) per component and `count` (frames); for a video, per RGB channel in
//! [0, 1] with shape [3, 1, 1] and `count` the frames the [`ImageStats`] saw. `norm_stats.json` is
//! openpi's layout (`{"norm_stats": {"state": .., "actions": ..}}`) over every frame of every episode.
//!
//! The dataset is built in `root.partial` and renamed onto `root` by [`DatasetWriter::finish`], so
//! `root` never holds a half-written dataset.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::{Compression, ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::data_type::{DataType, FloatType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::{SerializedFileWriter, SerializedRowGroupWriter};
use parquet::schema::types::{Type, TypePtr};
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::arrow_schema::{encode_arrow_schema, ArrowColumn};
use crate::STATE_COLUMN;

/// The parquet column holding the commanded action.
pub const ACTION_COLUMN: &str = "action";
/// Episodes per `chunk-XXX` directory, as LeRobot uses.
pub const CHUNKS_SIZE: usize = 1000;

/// The dataset format version written to `info.json`.
const CODEBASE_VERSION: &str = "v2.1";
/// `info.json` path templates (Python `str.format`), matching the paths [`DatasetWriter`] writes.
const DATA_PATH: &str = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
const VIDEO_PATH: &str = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";
/// The int64 columns LeRobot adds to every frame, in its column order (after `timestamp`).
const INDEX_COLUMNS: [&str; 4] = ["frame_index", "episode_index", "index", "task_index"];
/// Keys LeRobot reserves for its own per-frame columns (`task` is the frame's task text).
const RESERVED_KEYS: [&str; 6] = ["timestamp", "frame_index", "episode_index", "index", "task_index", "task"];
/// `episodes.jsonl` fields the writer fills itself; extra fields may not replace them.
const EPISODE_FIELDS: [&str; 3] = ["episode_index", "tasks", "length"];
/// The largest vector dim accepted: the Arrow schema stores list sizes as int32.
const MAX_DIM: usize = i32::MAX as usize;
/// Features whose values go to openpi's `norm_stats.json`, with openpi's names for them.
const NORM_FEATURES: [(&str, &str); 2] = [(STATE_COLUMN, "state"), (ACTION_COLUMN, "actions")];

/// What went wrong writing a LeRobot dataset; every variant names the path concerned.
#[derive(Debug, thiserror::Error)]
pub enum LerobotWriteError {
    /// Creating, writing, moving or removing a file or directory failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The [`DatasetSpec`] cannot describe a LeRobot dataset.
    #[error("{}: bad dataset spec: {reason}", .path.display())]
    Spec {
        /// The dataset root.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The dataset root holds something that is only replaced deliberately (`overwrite`), or never.
    #[error("{}: {reason}", .path.display())]
    Exists {
        /// The dataset root.
        path: PathBuf,
        /// What is there.
        reason: String,
    },
    /// A float32 feature's column does not hold `frames x dim` values.
    #[error(
        "{}: episode {episode}: feature `{feature}` has {got} values, expected {expected} ({frames} frames x {dim})",
        .path.display()
    )]
    ColumnLength {
        /// The dataset root.
        path: PathBuf,
        /// The episode index it would have had.
        episode: usize,
        /// The feature key.
        feature: String,
        /// `frames * dim`.
        expected: usize,
        /// Values given.
        got: usize,
        /// The episode's frames.
        frames: usize,
        /// The feature's dim.
        dim: usize,
    },
    /// An episode is unusable otherwise: a missing or unknown feature, a non-finite value, a missing
    /// video file, empty image stats, no frames, no task, a clashing extra field.
    #[error("{}: episode {episode}: {reason}", .path.display())]
    Episode {
        /// The dataset root.
        path: PathBuf,
        /// The episode index it would have had.
        episode: usize,
        /// What was wrong.
        reason: String,
    },
    /// An RGB frame given to [`ImageStats::push_rgb`] has the wrong byte count or size.
    #[error("RGB frame for image stats: {reason}")]
    Frame {
        /// What was wrong.
        reason: String,
    },
    /// The parquet writer failed.
    #[error("{}: parquet: {reason}", .path.display())]
    Parquet {
        /// The episode file.
        path: PathBuf,
        /// What the parquet crate reported.
        reason: String,
    },
    /// A metadata record could not be serialized as JSON.
    #[error("{}: {source}", .path.display())]
    Json {
        /// The metadata file.
        path: PathBuf,
        /// The serializer's error.
        #[source]
        source: serde_json::Error,
    },
    /// [`DatasetWriter::finish`] was called before any episode was added.
    #[error("{}: no episodes were added; an empty dataset is not written", .path.display())]
    Empty {
        /// The dataset root.
        path: PathBuf,
    },
}

/// An [`io::Error`] on `path` as a [`LerobotWriteError::Io`].
fn io_err(path: &Path) -> impl FnOnce(io::Error) -> LerobotWriteError + '_ {
    move |source| LerobotWriteError::Io { path: path.to_path_buf(), source }
}

/// The shape of a dataset: frame rate, robot and the per-frame features. LeRobot's own columns
/// (`timestamp`, `frame_index`, `episode_index`, `index`, `task_index`) are added by the writer.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second (LeRobot stores an integer rate; timestamps are `frame / fps` s).
    pub fps: u32,
    /// `robot_type` in `info.json`, e.g. `unitree_g1`.
    pub robot_type: String,
    /// The features in column order: float32 vectors and videos.
    pub features: Vec<FeatureSpec>,
}

/// One feature of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureSpec {
    /// The feature key, e.g. `observation.state` or `observation.images.ego`.
    pub key: String,
    /// Its kind and shape.
    pub kind: FeatureKind,
    /// Component names: one per value for a float32 vector (or none: `null` in `info.json`); for a
    /// video none (LeRobot's `["height", "width", "channel"]` is written) or exactly those three.
    pub names: Vec<String>,
}

/// The kind of a feature.
#[derive(Clone, Debug, PartialEq)]
pub enum FeatureKind {
    /// A float32 vector of `dim` values per frame, stored as a `fixed_size_list<float32>` column.
    Float32 {
        /// Values per frame.
        dim: usize,
    },
    /// An RGB video, one mp4 per episode, one video frame per dataset frame.
    Video {
        /// Frame width, pixels.
        width: u32,
        /// Frame height, pixels.
        height: u32,
        /// `video.codec` in `info.json`, e.g. `h264`.
        codec: String,
        /// `video.pix_fmt` in `info.json`, e.g. `yuv420p`.
        pix_fmt: String,
    },
}

impl FeatureSpec {
    /// A float32 vector feature with one value per name.
    pub fn float32(key: impl Into<String>, names: Vec<String>) -> Self {
        Self { key: key.into(), kind: FeatureKind::Float32 { dim: names.len() }, names }
    }

    /// An H.264 yuv420p video feature of `width` x `height` pixels (what the project's encoder writes).
    pub fn video_h264(key: impl Into<String>, width: u32, height: u32) -> Self {
        let kind = FeatureKind::Video { width, height, codec: "h264".into(), pix_fmt: "yuv420p".into() };
        Self { key: key.into(), kind, names: Vec::new() }
    }
}

/// One episode to add: its task, frames, float32 columns and video files.
#[derive(Clone, Debug, Default)]
pub struct EpisodeRecord {
    /// The task text (`tasks.jsonl` gives each distinct text one `task_index`).
    pub task: String,
    /// Frames in the episode (parquet rows).
    pub frames: usize,
    /// Per float32 feature key: `frames x dim` values, row-major (frame after frame).
    pub columns: BTreeMap<String, Vec<f32>>,
    /// Per video feature key: the already-encoded mp4 to move into the dataset, and its image stats.
    pub videos: BTreeMap<String, VideoFile>,
    /// Extra fields for this episode's `episodes.jsonl` line (e.g. `seed`, `variation`).
    pub extra: Map<String, Value>,
}

/// An encoded episode video to move into the dataset.
#[derive(Clone, Debug, Default)]
pub struct VideoFile {
    /// The mp4 file; it is moved (renamed, or copied then removed across filesystems).
    pub path: PathBuf,
    /// Stats of the RGB frames that were encoded (or of LeRobot's sample of them).
    pub stats: ImageStats,
}

/// Per-channel statistics of RGB u8 frames as LeRobot v2.1 stores them for an image feature.
///
/// Exact: a 256-bin histogram per channel, so sums are integers and nothing is lost to rounding.
/// LeRobot computes these on a sample of the episode's frames ([`image_stats_sample_indices`]);
/// feeding that sample gives its numbers, feeding every frame gives the full-episode ones.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageStats {
    /// Frames pushed.
    frames: u64,
    /// `(width, height)` of the frames, fixed by the first one.
    size: Option<(usize, usize)>,
    /// Pixel counts per channel (R, G, B) and value 0..=255.
    histogram: [[u64; 256]; 3],
}

impl Default for ImageStats {
    fn default() -> Self {
        Self { frames: 0, size: None, histogram: [[0; 256]; 3] }
    }
}

/// [`ImageStats`] reduced: per channel (R, G, B) values in [0, 1] (u8 / 255).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageStatsSummary {
    /// Smallest value per channel.
    pub min: [f64; 3],
    /// Largest value per channel.
    pub max: [f64; 3],
    /// Mean per channel.
    pub mean: [f64; 3],
    /// Population standard deviation per channel.
    pub std: [f64; 3],
    /// Frames the stats were computed on.
    pub count: u64,
}

impl ImageStats {
    /// No frames yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one RGB frame: `width * height * 3` bytes, row-major HWC. Every frame must have the
    /// first frame's size.
    pub fn push_rgb(&mut self, rgb: &[u8], width: usize, height: usize) -> Result<(), LerobotWriteError> {
        let frame_err = |reason: String| LerobotWriteError::Frame { reason };
        let expected = width.checked_mul(height).and_then(|p| p.checked_mul(3));
        if width == 0 || height == 0 || expected != Some(rgb.len()) {
            return Err(frame_err(format!("{} bytes do not make a {width}x{height} RGB frame", rgb.len())));
        }
        if let Some((w, h)) = self.size.filter(|&size| size != (width, height)) {
            return Err(frame_err(format!("frame is {width}x{height}, earlier frames are {w}x{h}")));
        }
        for pixel in rgb.chunks_exact(3) {
            for (channel, &value) in pixel.iter().enumerate() {
                self.histogram[channel][usize::from(value)] += 1;
            }
        }
        self.frames += 1;
        self.size = Some((width, height));
        Ok(())
    }

    /// Frames pushed so far.
    pub fn count(&self) -> u64 {
        self.frames
    }

    /// The per-channel stats, or `None` before the first frame.
    pub fn summary(&self) -> Option<ImageStatsSummary> {
        if self.frames == 0 {
            return None;
        }
        let mut out =
            ImageStatsSummary { min: [0.0; 3], max: [0.0; 3], mean: [0.0; 3], std: [0.0; 3], count: self.frames };
        for (c, bins) in self.histogram.iter().enumerate() {
            let occupied = || bins.iter().enumerate().filter(|(_, &n)| n > 0).map(|(v, _)| v as f64);
            out.min[c] = occupied().next().unwrap_or(0.0) / 255.0;
            out.max[c] = occupied().next_back().unwrap_or(0.0) / 255.0;
            // n, sum and sum of squares as exact integers; n^2 var = n * sum_sq - sum^2.
            let (mut n, mut sum, mut sum_sq) = (0u128, 0u128, 0u128);
            for (v, &count) in bins.iter().enumerate() {
                let (v, count) = (v as u128, u128::from(count));
                n += count;
                sum += v * count;
                sum_sq += v * v * count;
            }
            let n_f = n as f64;
            out.mean[c] = sum as f64 / n_f / 255.0;
            out.std[c] = ((n * sum_sq - sum * sum) as f64).sqrt() / n_f / 255.0;
        }
        Some(out)
    }
}

/// The frame indices LeRobot v2.1 samples from an episode of `frames` frames for its image stats
/// (`sample_indices` in `compute_stats.py`): every frame up to 100, then `frames^0.75` (at most
/// 10 000) evenly spaced frames, rounded half to even as numpy does.
pub fn image_stats_sample_indices(frames: usize) -> Vec<usize> {
    if frames == 0 {
        return Vec::new();
    }
    let fewest = frames.min(100);
    let samples = fewest.max(((frames as f64).powf(0.75) as usize).min(10_000));
    if samples == 1 {
        return vec![0];
    }
    // numpy.linspace(0, frames - 1, samples): i * step, the last one exactly frames - 1.
    let step = (frames - 1) as f64 / (samples - 1) as f64;
    let mut out: Vec<usize> = (0..samples).map(|i| (i as f64 * step).round_ties_even() as usize).collect();
    out[samples - 1] = frames - 1;
    out
}

/// What [`DatasetWriter::finish`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSummary {
    /// The dataset root.
    pub root: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Frames over all episodes.
    pub frames: usize,
    /// Distinct tasks.
    pub tasks: usize,
    /// Video files (episodes x video features).
    pub videos: usize,
}

/// All values of one [`NORM_FEATURES`] feature, kept for the exact quantiles of `norm_stats.json`.
#[derive(Debug)]
struct NormColumn {
    /// The feature key (`observation.state`).
    key: String,
    /// openpi's name for it (`state`).
    name: &'static str,
    /// Values per frame.
    dim: usize,
    /// Every frame of every episode so far, row-major (frames x dim).
    values: Vec<f32>,
}

/// Builds a LeRobot v2.1 dataset episode by episode; see the module docs for the layout.
#[derive(Debug)]
pub struct DatasetWriter {
    /// Where the finished dataset goes.
    root: PathBuf,
    /// `root.partial`, where it is built.
    partial: PathBuf,
    /// Replace an existing non-empty `root` at `finish`.
    overwrite: bool,
    /// The validated spec.
    spec: DatasetSpec,
    /// The parquet schema of an episode file, the same for every episode.
    schema: TypePtr,
    /// Its `ARROW:schema` and `huggingface` key-value metadata.
    key_value: Vec<KeyValue>,
    /// Task texts by `task_index`.
    tasks: Vec<String>,
    /// Serialized `episodes.jsonl` lines, by episode index.
    episode_lines: Vec<String>,
    /// Serialized `episodes_stats.jsonl` lines, by episode index.
    stats_lines: Vec<String>,
    /// Frames written so far: the global `index` of the next frame.
    total_frames: usize,
    /// The values behind `norm_stats.json` (state and action, where the spec has them).
    norm: Vec<NormColumn>,
}

impl DatasetWriter {
    /// Starts a dataset at `root`, built in the sibling `root.partial` (any earlier one, left by a
    /// failed run, is removed first). An existing `root` that is a non-empty directory is an error
    /// unless `overwrite`, in which case it is replaced only when [`finish`](Self::finish) succeeds.
    pub fn create(root: impl AsRef<Path>, spec: DatasetSpec, overwrite: bool) -> Result<Self, LerobotWriteError> {
        let root = root.as_ref().to_path_buf();
        validate_spec(&root, &spec)?;
        let partial = sibling(&root, ".partial")?;
        target_state(&root, overwrite)?;
        if fs::symlink_metadata(&partial).is_ok() {
            fs::remove_dir_all(&partial).map_err(io_err(&partial))?;
        }
        for dir in ["meta", "data"] {
            let dir = partial.join(dir);
            fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        }
        let (schema, key_value) = parquet_schema(&spec)
            .map_err(|e| LerobotWriteError::Parquet { path: partial.join("data"), reason: e.to_string() })?;
        let norm = NORM_FEATURES
            .iter()
            .filter_map(|&(key, name)| {
                spec.features.iter().find_map(|f| match f.kind {
                    FeatureKind::Float32 { dim } if f.key == key => {
                        Some(NormColumn { key: key.to_owned(), name, dim, values: Vec::new() })
                    }
                    _ => None,
                })
            })
            .collect();
        Ok(Self {
            root,
            partial,
            overwrite,
            spec,
            schema,
            key_value,
            tasks: Vec::new(),
            episode_lines: Vec::new(),
            stats_lines: Vec::new(),
            total_frames: 0,
            norm,
        })
    }

    /// The directory the dataset is being built in (`root.partial`).
    pub fn partial_dir(&self) -> &Path {
        &self.partial
    }

    /// Writes one episode (parquet file, moved videos) and records its metadata; returns its index.
    ///
    /// The episode is checked whole before anything is written: on a validation error the writer
    /// is unchanged and can take the next episode. After an I/O error the dataset in `root.partial`
    /// may hold part of this episode; drop the writer.
    pub fn add_episode(&mut self, episode: EpisodeRecord) -> Result<usize, LerobotWriteError> {
        let index = self.episode_lines.len();
        let image_stats = self.validate_episode(index, &episode)?;
        let frames = episode.frames;
        let chunk = index / CHUNKS_SIZE;
        let task_index = self.tasks.iter().position(|t| *t == episode.task).unwrap_or(self.tasks.len());

        // LeRobot's per-frame columns: timestamp in s (frame / fps, computed in f64, stored f32).
        let fps = f64::from(self.spec.fps);
        let timestamps: Vec<f32> = (0..frames).map(|i| (i as f64 / fps) as f32).collect();
        let as_i64 = |v: usize| i64::try_from(v).unwrap_or(i64::MAX);
        let index_columns: [Vec<i64>; 4] = [
            (0..frames).map(as_i64).collect(),
            vec![as_i64(index); frames],
            (self.total_frames..self.total_frames + frames).map(as_i64).collect(),
            vec![as_i64(task_index); frames],
        ];

        // The paths of the DATA_PATH and VIDEO_PATH templates in info.json.
        let data = self.partial.join(format!("data/chunk-{chunk:03}/episode_{index:06}.parquet"));
        self.write_parquet(&data, &episode.columns, &timestamps, &index_columns)?;

        // Stats in LeRobot's order: the spec's features, then its own columns.
        let mut stats = Vec::new();
        for feature in &self.spec.features {
            let entry = match &feature.kind {
                FeatureKind::Float32 { dim } => {
                    let values: Vec<f64> = episode.columns[&feature.key].iter().map(|&v| f64::from(v)).collect();
                    vector_stats(&values, *dim, false)
                }
                FeatureKind::Video { .. } => {
                    let to =
                        self.partial.join(format!("videos/chunk-{chunk:03}/{}/episode_{index:06}.mp4", feature.key));
                    move_file(&episode.videos[&feature.key].path, &to)?;
                    image_stats_entry(&image_stats[feature.key.as_str()])
                }
            };
            stats.push((feature.key.clone(), entry));
        }
        let ts: Vec<f64> = timestamps.iter().map(|&t| f64::from(t)).collect();
        stats.push(("timestamp".to_owned(), vector_stats(&ts, 1, false)));
        for (name, column) in INDEX_COLUMNS.iter().zip(&index_columns) {
            let values: Vec<f64> = column.iter().map(|&v| v as f64).collect();
            stats.push(((*name).to_owned(), vector_stats(&values, 1, true)));
        }

        let stats_line = json_line(
            &self.partial.join("meta/episodes_stats.jsonl"),
            &EpisodeStatsLine { episode_index: index, stats: Ordered(stats) },
        )?;
        let episode_line = json_line(
            &self.partial.join("meta/episodes.jsonl"),
            &EpisodeLine { episode_index: index, tasks: [&episode.task], length: frames, extra: &episode.extra },
        )?;

        for norm in &mut self.norm {
            norm.values.extend_from_slice(&episode.columns[&norm.key]);
        }
        if task_index == self.tasks.len() {
            self.tasks.push(episode.task);
        }
        self.stats_lines.push(stats_line);
        self.episode_lines.push(episode_line);
        self.total_frames += frames;
        Ok(index)
    }

    /// Writes the metadata files and renames `root.partial` onto `root` (replacing an existing
    /// `root` only when created with `overwrite`). On error the dataset stays in `root.partial`.
    pub fn finish(self) -> Result<DatasetSummary, LerobotWriteError> {
        let episodes = self.episode_lines.len();
        if episodes == 0 {
            return Err(LerobotWriteError::Empty { path: self.root });
        }
        let meta = self.partial.join("meta");
        let video_features = self.spec.features.iter().filter(|f| matches!(f.kind, FeatureKind::Video { .. })).count();
        let summary = DatasetSummary {
            root: self.root.clone(),
            episodes,
            frames: self.total_frames,
            tasks: self.tasks.len(),
            videos: episodes * video_features,
        };

        let info = self.info_json(&summary, video_features > 0);
        let path = meta.join("info.json");
        let mut text = Vec::new();
        let mut ser =
            serde_json::Serializer::with_formatter(&mut text, serde_json::ser::PrettyFormatter::with_indent(b"    "));
        info.serialize(&mut ser).map_err(|source| LerobotWriteError::Json { path: path.clone(), source })?;
        text.push(b'\n');
        write_atomic(&path, &text)?;

        let path = meta.join("tasks.jsonl");
        let mut lines = Vec::with_capacity(self.tasks.len());
        for (task_index, task) in self.tasks.iter().enumerate() {
            lines.push(json_line(&path, &TaskLine { task_index, task })?);
        }
        write_atomic(&path, jsonl(&lines).as_bytes())?;
        write_atomic(&meta.join("episodes.jsonl"), jsonl(&self.episode_lines).as_bytes())?;
        write_atomic(&meta.join("episodes_stats.jsonl"), jsonl(&self.stats_lines).as_bytes())?;

        let path = meta.join("norm_stats.json");
        let norm = NormStatsFile {
            norm_stats: Ordered(self.norm.iter().map(|n| (n.name.to_owned(), norm_stats(n))).collect()),
        };
        let mut text = serde_json::to_vec_pretty(&norm)
            .map_err(|source| LerobotWriteError::Json { path: path.clone(), source })?;
        text.push(b'\n');
        write_atomic(&path, &text)?;

        install(&self.partial, &self.root, self.overwrite)?;
        Ok(summary)
    }

    /// `info.json` for the episodes written.
    fn info_json<'a>(&'a self, summary: &DatasetSummary, has_videos: bool) -> InfoJson<'a> {
        let fps = self.spec.fps;
        let mut features = Vec::with_capacity(self.spec.features.len() + 1 + INDEX_COLUMNS.len());
        for f in &self.spec.features {
            let names = |default: Value| {
                if f.names.is_empty() {
                    default
                } else {
                    Value::from(f.names.clone())
                }
            };
            let json = match &f.kind {
                FeatureKind::Float32 { dim } => {
                    FeatureJson { dtype: "float32", shape: vec![*dim], names: names(Value::Null), info: None }
                }
                FeatureKind::Video { width, height, codec, pix_fmt } => FeatureJson {
                    dtype: "video",
                    shape: vec![*height as usize, *width as usize, 3],
                    names: names(json!(["height", "width", "channel"])),
                    info: Some(VideoInfoJson {
                        height: *height,
                        width: *width,
                        codec,
                        pix_fmt,
                        is_depth_map: false,
                        fps,
                        channels: 3,
                        has_audio: false,
                    }),
                },
            };
            features.push((f.key.clone(), json));
        }
        for (key, dtype) in std::iter::once(("timestamp", "float32")).chain(INDEX_COLUMNS.iter().map(|&k| (k, "int64")))
        {
            features.push((key.to_owned(), FeatureJson { dtype, shape: vec![1], names: Value::Null, info: None }));
        }
        InfoJson {
            codebase_version: CODEBASE_VERSION,
            robot_type: &self.spec.robot_type,
            total_episodes: summary.episodes,
            total_frames: summary.frames,
            total_tasks: summary.tasks,
            total_videos: summary.videos,
            total_chunks: summary.episodes.div_ceil(CHUNKS_SIZE),
            chunks_size: CHUNKS_SIZE,
            fps,
            splits: Splits { train: format!("0:{}", summary.episodes) },
            data_path: DATA_PATH,
            video_path: has_videos.then_some(VIDEO_PATH),
            features: Ordered(features),
        }
    }

    /// Checks `episode` against the spec before anything of it is written; returns the image stats
    /// summary of each video feature.
    fn validate_episode<'a>(
        &self,
        index: usize,
        episode: &'a EpisodeRecord,
    ) -> Result<BTreeMap<&'a str, ImageStatsSummary>, LerobotWriteError> {
        let bad = |reason: String| LerobotWriteError::Episode { path: self.root.clone(), episode: index, reason };
        let frames = episode.frames;
        if frames == 0 {
            return Err(bad("has no frames".into()));
        }
        if episode.task.trim().is_empty() {
            return Err(bad("has no task text".into()));
        }
        let is_kind = |key: &str, video: bool| {
            self.spec.features.iter().any(|f| f.key == key && matches!(f.kind, FeatureKind::Video { .. }) == video)
        };
        if let Some(key) = episode.columns.keys().find(|k| !is_kind(k, false)) {
            return Err(bad(format!("column `{key}` is not a float32 feature of the dataset")));
        }
        if let Some(key) = episode.videos.keys().find(|k| !is_kind(k, true)) {
            return Err(bad(format!("video `{key}` is not a video feature of the dataset")));
        }
        let mut image_stats = BTreeMap::new();
        for feature in &self.spec.features {
            let key = &feature.key;
            match feature.kind {
                FeatureKind::Float32 { dim } => {
                    let values =
                        episode.columns.get(key).ok_or_else(|| bad(format!("no column for feature `{key}`")))?;
                    let expected =
                        frames.checked_mul(dim).ok_or_else(|| bad(format!("{frames} frames x {dim} overflows")))?;
                    if values.len() != expected {
                        return Err(LerobotWriteError::ColumnLength {
                            path: self.root.clone(),
                            episode: index,
                            feature: key.clone(),
                            expected,
                            got: values.len(),
                            frames,
                            dim,
                        });
                    }
                    // A NaN or infinity (a diverged simulation) would poison every stat.
                    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                        let (t, c) = (k / dim, k % dim);
                        return Err(bad(format!("feature `{key}`, frame {t}, value {c}: {} is not finite", values[k])));
                    }
                }
                FeatureKind::Video { .. } => {
                    let (key, video) = episode
                        .videos
                        .get_key_value(key)
                        .ok_or_else(|| bad(format!("no video for feature `{key}`")))?;
                    if !video.path.is_file() {
                        return Err(bad(format!("video `{key}`: {} is not a file", video.path.display())));
                    }
                    let summary = video
                        .stats
                        .summary()
                        .ok_or_else(|| bad(format!("video `{key}`: its image stats saw no frames")))?;
                    image_stats.insert(key.as_str(), summary);
                }
            }
        }
        if let Some(key) = EPISODE_FIELDS.iter().find(|k| episode.extra.contains_key(**k)) {
            return Err(bad(format!("extra field `{key}` would replace the writer's own")));
        }
        Ok(image_stats)
    }

    /// Writes one episode's parquet file at `path`: one row group, columns in schema order.
    fn write_parquet(
        &self,
        path: &Path,
        columns: &BTreeMap<String, Vec<f32>>,
        timestamps: &[f32],
        index_columns: &[Vec<i64>; 4],
    ) -> Result<(), LerobotWriteError> {
        let parent = path.parent().unwrap_or(&self.partial);
        fs::create_dir_all(parent).map_err(io_err(parent))?;
        let file = File::create(path).map_err(io_err(path))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(self.key_value.clone()))
            .build();
        let write = || -> Result<(), ParquetError> {
            let mut writer = SerializedFileWriter::new(file, self.schema.clone(), Arc::new(props))?;
            let mut group = writer.next_row_group()?;
            for feature in &self.spec.features {
                if let FeatureKind::Float32 { dim } = feature.kind {
                    let values = &columns[&feature.key];
                    // Repetition level 0 starts a row's list, 1 continues it.
                    let rep: Vec<i16> = (0..values.len()).map(|k| i16::from(k % dim != 0)).collect();
                    write_column::<FloatType>(&mut group, values, Some(&rep))?;
                }
            }
            write_column::<FloatType>(&mut group, timestamps, None)?;
            for column in index_columns {
                write_column::<Int64Type>(&mut group, column, None)?;
            }
            group.close()?;
            writer.close()?;
            Ok(())
        };
        write().map_err(|e| LerobotWriteError::Parquet { path: path.to_path_buf(), reason: e.to_string() })
    }
}

/// Writes the next leaf column of `group`: every value present (definition level at its maximum,
/// LeRobot has no nulls), `rep` the repetition levels of a list column.
fn write_column<T: DataType>(
    group: &mut SerializedRowGroupWriter<'_, File>,
    values: &[T::T],
    rep: Option<&[i16]>,
) -> Result<(), ParquetError> {
    let mut column =
        group.next_column()?.ok_or_else(|| ParquetError::General("more columns written than the schema has".into()))?;
    let writer = column.typed::<T>();
    let def = vec![writer.get_descriptor().max_def_level(); values.len()];
    writer.write_batch(values, Some(&def), rep)?;
    column.close()
}

/// The parquet schema of an episode file and its key-value metadata (`huggingface`, `ARROW:schema`),
/// laid out as pyarrow writes a LeRobot episode: every column optional, vectors as three-level
/// LISTs (`list` / `element`) that the Arrow schema declares `fixed_size_list<float32>`.
fn parquet_schema(spec: &DatasetSpec) -> Result<(TypePtr, Vec<KeyValue>), ParquetError> {
    let mut fields = Vec::new();
    let mut arrow = Vec::new();
    let mut hf = Vec::new();
    let leaf = |name: &str, physical| {
        Type::primitive_type_builder(name, physical).with_repetition(Repetition::OPTIONAL).build().map(Arc::new)
    };
    for f in &spec.features {
        if let FeatureKind::Float32 { dim } = f.kind {
            let list = Type::group_type_builder("list")
                .with_repetition(Repetition::REPEATED)
                .with_fields(vec![leaf("element", PhysicalType::FLOAT)?])
                .build()?;
            let column = Type::group_type_builder(&f.key)
                .with_repetition(Repetition::OPTIONAL)
                .with_logical_type(Some(LogicalType::List))
                .with_converted_type(ConvertedType::LIST)
                .with_fields(vec![Arc::new(list)])
                .build()?;
            fields.push(Arc::new(column));
            arrow.push((f.key.as_str(), ArrowColumn::FixedSizeListF32(dim)));
            let value = json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": dim, "_type": "Sequence"});
            hf.push((f.key.clone(), value));
        }
    }
    for (name, physical, column, dtype) in
        std::iter::once(("timestamp", PhysicalType::FLOAT, ArrowColumn::Float32, "float32"))
            .chain(INDEX_COLUMNS.iter().map(|&n| (n, PhysicalType::INT64, ArrowColumn::Int64, "int64")))
    {
        fields.push(leaf(name, physical)?);
        arrow.push((name, column));
        hf.push((name.to_owned(), json!({"dtype": dtype, "_type": "Value"})));
    }
    let schema = Type::group_type_builder("schema").with_fields(fields).build()?;
    // `datasets` reads its feature types back from this entry (videos are not columns, so absent).
    let hf = serde_json::to_string(&HfMetadata { info: HfInfo { features: Ordered(hf) } })
        .map_err(|e| ParquetError::General(format!("huggingface metadata: {e}")))?;
    let arrow_schema = encode_arrow_schema(&arrow, &[("huggingface", &hf)]);
    let key_value = vec![KeyValue::new("ARROW:schema".into(), arrow_schema), KeyValue::new("huggingface".into(), hf)];
    Ok((Arc::new(schema), key_value))
}

/// Checks the spec: a positive fps, at least one feature, unique non-reserved keys, usable dims,
/// names and video sizes.
fn validate_spec(root: &Path, spec: &DatasetSpec) -> Result<(), LerobotWriteError> {
    let bad = |reason: String| Err(LerobotWriteError::Spec { path: root.to_path_buf(), reason });
    if spec.fps == 0 {
        return bad("fps is 0".into());
    }
    if spec.features.is_empty() {
        return bad("no features".into());
    }
    for (i, f) in spec.features.iter().enumerate() {
        let key = &f.key;
        if key.is_empty() {
            return bad(format!("feature {i} has an empty key"));
        }
        if RESERVED_KEYS.contains(&key.as_str()) {
            return bad(format!("`{key}` is one of LeRobot's own columns {RESERVED_KEYS:?}"));
        }
        if spec.features[..i].iter().any(|g| g.key == *key) {
            return bad(format!("feature `{key}` appears twice"));
        }
        match &f.kind {
            FeatureKind::Float32 { dim } => {
                if *dim == 0 || *dim > MAX_DIM {
                    return bad(format!("feature `{key}` has dim {dim}"));
                }
                if !f.names.is_empty() && f.names.len() != *dim {
                    return bad(format!("feature `{key}` has dim {dim} but {} names", f.names.len()));
                }
            }
            FeatureKind::Video { width, height, codec, pix_fmt } => {
                // The key is a directory name under videos/chunk-XXX/.
                if key.contains(['/', '\\']) || key == "." || key == ".." {
                    return bad(format!("video feature `{key}` is not usable as a directory name"));
                }
                if *width == 0 || *height == 0 {
                    return bad(format!("video feature `{key}` is {width}x{height}"));
                }
                if codec.is_empty() || pix_fmt.is_empty() {
                    return bad(format!("video feature `{key}` has no codec or pixel format"));
                }
                if !(f.names.is_empty() || f.names.len() == 3) {
                    return bad(format!("video feature `{key}` needs 0 or 3 names (height, width, channel)"));
                }
            }
        }
    }
    Ok(())
}

/// `path` with `suffix` appended to its last component (`out/ds` -> `out/ds.partial`).
fn sibling(path: &Path, suffix: &str) -> Result<PathBuf, LerobotWriteError> {
    let name = path.file_name().ok_or_else(|| LerobotWriteError::Spec {
        path: path.to_path_buf(),
        reason: "the dataset path has no final name to build beside".into(),
    })?;
    let mut name = name.to_os_string();
    name.push(suffix);
    Ok(path.with_file_name(name))
}

/// What is at the dataset root now.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    /// Nothing.
    Absent,
    /// An empty directory.
    Empty,
    /// A non-empty directory, allowed because `overwrite` is set.
    Replace,
}

/// What is at `root`, or an error if it may not be replaced.
fn target_state(root: &Path, overwrite: bool) -> Result<Target, LerobotWriteError> {
    let exists = |reason: &str| Err(LerobotWriteError::Exists { path: root.to_path_buf(), reason: reason.into() });
    match fs::symlink_metadata(root) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(Target::Absent),
        Err(source) => Err(LerobotWriteError::Io { path: root.to_path_buf(), source }),
        Ok(meta) if !meta.is_dir() => exists("exists and is not a directory; it is never replaced"),
        Ok(_) => {
            let empty = fs::read_dir(root).map_err(io_err(root))?.next().is_none();
            match (empty, overwrite) {
                (true, _) => Ok(Target::Empty),
                (false, true) => Ok(Target::Replace),
                (false, false) => exists("is a non-empty directory; pass overwrite to replace it"),
            }
        }
    }
}

/// Renames the finished `partial` onto `root`. An old dataset is first renamed aside
/// (`root.replaced`) and removed only once the new one is in place.
fn install(partial: &Path, root: &Path, overwrite: bool) -> Result<(), LerobotWriteError> {
    let rename = |from: &Path, to: &Path| fs::rename(from, to).map_err(io_err(from));
    match target_state(root, overwrite)? {
        Target::Absent => rename(partial, root),
        Target::Empty => {
            fs::remove_dir(root).map_err(io_err(root))?;
            rename(partial, root)
        }
        Target::Replace => {
            let old = sibling(root, ".replaced")?;
            if fs::symlink_metadata(&old).is_ok() {
                fs::remove_dir_all(&old).map_err(io_err(&old))?;
            }
            rename(root, &old)?;
            rename(partial, root)?;
            fs::remove_dir_all(&old).map_err(io_err(&old))
        }
    }
}

/// Moves `from` to `to` (creating `to`'s directory): a rename, or copy and remove when the two are
/// on different filesystems (an encoder's temp directory).
fn move_file(from: &Path, to: &Path) -> Result<(), LerobotWriteError> {
    if let Some(parent) = to.parent() {
        fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    match fs::rename(from, to) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::CrossesDevices => {
            fs::copy(from, to).map_err(io_err(to))?;
            fs::remove_file(from).map_err(io_err(from))
        }
        Err(source) => Err(LerobotWriteError::Io { path: from.to_path_buf(), source }),
    }
}

/// Writes `bytes` to `path` through a synced temporary sibling and a rename, so a reader sees the
/// old file or the whole new one.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), LerobotWriteError> {
    let tmp = sibling(path, ".tmp")?;
    let mut file = File::create(&tmp).map_err(io_err(&tmp))?;
    file.write_all(bytes).and_then(|()| file.sync_all()).map_err(io_err(&tmp))?;
    fs::rename(&tmp, path).map_err(io_err(path))
}

/// One compact JSON line for the jsonl file `path` (named in the error).
fn json_line(path: &Path, value: &impl Serialize) -> Result<String, LerobotWriteError> {
    serde_json::to_string(value).map_err(|source| LerobotWriteError::Json { path: path.to_path_buf(), source })
}

/// Lines joined as a jsonl file, each ended by a newline.
fn jsonl(lines: &[String]) -> String {
    lines.iter().flat_map(|l| [l.as_str(), "\n"]).collect()
}

/// LeRobot's stats of a (frames x dim) feature: per component min, max, mean, population std and the
/// frame count. Integer columns (`ints`) keep integer min/max, as numpy gives for int64 arrays.
fn vector_stats(values: &[f64], dim: usize, ints: bool) -> FeatureStats {
    let frames = values.len() / dim;
    let mut min = vec![f64::INFINITY; dim];
    let mut max = vec![f64::NEG_INFINITY; dim];
    let mut mean = vec![0.0; dim];
    for row in values.chunks_exact(dim) {
        for (k, &v) in row.iter().enumerate() {
            min[k] = min[k].min(v);
            max[k] = max[k].max(v);
            mean[k] += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= frames as f64);
    // Two passes: the spread about the mean, not the cancelling sum of squares.
    let mut var = vec![0.0; dim];
    for row in values.chunks_exact(dim) {
        for (k, &v) in row.iter().enumerate() {
            var[k] += (v - mean[k]) * (v - mean[k]);
        }
    }
    let std: Vec<f64> = var.iter().map(|v| (v / frames as f64).sqrt()).collect();
    let extreme = |v: Vec<f64>| {
        if ints {
            Value::from(v.into_iter().map(|x| x as i64).collect::<Vec<_>>())
        } else {
            Value::from(v)
        }
    };
    FeatureStats {
        min: extreme(min),
        max: extreme(max),
        mean: Value::from(mean),
        std: Value::from(std),
        count: [frames as u64],
    }
}

/// LeRobot's stats of an image feature: per channel values of shape [3, 1, 1], count = frames seen.
fn image_stats_entry(s: &ImageStatsSummary) -> FeatureStats {
    let shaped = |v: [f64; 3]| Value::from(v.iter().map(|&c| json!([[c]])).collect::<Vec<_>>());
    FeatureStats { min: shaped(s.min), max: shaped(s.max), mean: shaped(s.mean), std: shaped(s.std), count: [s.count] }
}

/// openpi's `NormStats` of one feature over every frame: mean, population std, and the 1 % and 99 %
/// quantiles per component, exact (numpy's default linear interpolation), where openpi approximates
/// them with histograms.
fn norm_stats(column: &NormColumn) -> NormStats {
    let dim = column.dim;
    let frames = column.values.len() / dim;
    let mut out = NormStats { mean: vec![0.0; dim], std: vec![0.0; dim], q01: vec![0.0; dim], q99: vec![0.0; dim] };
    let mut component = Vec::with_capacity(frames);
    for k in 0..dim {
        component.clear();
        component.extend(column.values.iter().skip(k).step_by(dim).map(|&v| f64::from(v)));
        component.sort_by(f64::total_cmp);
        let n = component.len() as f64;
        let mean = component.iter().sum::<f64>() / n;
        out.mean[k] = mean;
        out.std[k] = (component.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt();
        out.q01[k] = quantile(&component, 0.01);
        out.q99[k] = quantile(&component, 0.99);
    }
    out
}

/// The `q` quantile of the ascending, non-empty `sorted`: position `q * (n - 1)`, linearly
/// interpolated between its neighbours (numpy's default method).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = q * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// A JSON object that keeps its entries in the given order (serde_json's `Map` sorts its keys).
struct Ordered<V>(Vec<(String, V)>);

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (key, value) in &self.0 {
            map.serialize_entry(key, value)?;
        }
        map.end()
    }
}

/// `meta/info.json`, fields in LeRobot's order.
#[derive(Serialize)]
struct InfoJson<'a> {
    codebase_version: &'a str,
    robot_type: &'a str,
    total_episodes: usize,
    total_frames: usize,
    total_tasks: usize,
    total_videos: usize,
    total_chunks: usize,
    chunks_size: usize,
    fps: u32,
    splits: Splits,
    data_path: &'a str,
    /// `null` for a dataset without video features, as LeRobot writes it.
    video_path: Option<&'a str>,
    features: Ordered<FeatureJson<'a>>,
}

/// `splits` of `info.json`: every episode is training data.
#[derive(Serialize)]
struct Splits {
    train: String,
}

/// One feature of `info.json`.
#[derive(Serialize)]
struct FeatureJson<'a> {
    dtype: &'a str,
    shape: Vec<usize>,
    names: Value,
    #[serde(skip_serializing_if = "Option::is_none")]
    info: Option<VideoInfoJson<'a>>,
}

/// The `info` of a video feature in `info.json`, keys as LeRobot writes them.
#[derive(Serialize)]
struct VideoInfoJson<'a> {
    #[serde(rename = "video.height")]
    height: u32,
    #[serde(rename = "video.width")]
    width: u32,
    #[serde(rename = "video.codec")]
    codec: &'a str,
    #[serde(rename = "video.pix_fmt")]
    pix_fmt: &'a str,
    #[serde(rename = "video.is_depth_map")]
    is_depth_map: bool,
    #[serde(rename = "video.fps")]
    fps: u32,
    #[serde(rename = "video.channels")]
    channels: u32,
    has_audio: bool,
}

/// One line of `tasks.jsonl`.
#[derive(Serialize)]
struct TaskLine<'a> {
    task_index: usize,
    task: &'a str,
}

/// One line of `episodes.jsonl`: LeRobot's fields, then the caller's extra ones.
#[derive(Serialize)]
struct EpisodeLine<'a> {
    episode_index: usize,
    tasks: [&'a str; 1],
    length: usize,
    #[serde(flatten)]
    extra: &'a Map<String, Value>,
}

/// One line of `episodes_stats.jsonl`.
#[derive(Serialize)]
struct EpisodeStatsLine {
    episode_index: usize,
    stats: Ordered<FeatureStats>,
}

/// One feature's entry in `episodes_stats.jsonl`, keys in LeRobot's order.
#[derive(Serialize)]
struct FeatureStats {
    min: Value,
    max: Value,
    mean: Value,
    std: Value,
    count: [u64; 1],
}

/// The `huggingface` parquet metadata: the `datasets` feature types of the columns, in order.
#[derive(Serialize)]
struct HfMetadata {
    info: HfInfo,
}

/// `info` of [`HfMetadata`].
#[derive(Serialize)]
struct HfInfo {
    features: Ordered<Value>,
}

/// `meta/norm_stats.json`, openpi's layout.
#[derive(Serialize)]
struct NormStatsFile {
    norm_stats: Ordered<NormStats>,
}

/// openpi's `NormStats` of one feature, per component.
#[derive(Serialize)]
struct NormStats {
    mean: Vec<f64>,
    std: Vec<f64>,
    q01: Vec<f64>,
    q99: Vec<f64>,
}
