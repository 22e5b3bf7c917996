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
//! Chunks hold [`CHUNKS_SIZE`] episodes. The episode files are laid out by
//! [`parquet_file`](crate::parquet_file), the metadata by [`meta`](crate::meta), the stats by
//! [`stats`](crate::stats). Video features are not parquet columns: their mp4 files (encoded
//! elsewhere) are moved in.
//!
//! The dataset is built in `root.partial` and renamed onto `root` by [`DatasetWriter::finish`], so
//! `root` never holds a half-written dataset.

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde::Serialize;
use wbwam_atomic::{move_file, PartialDir};

use crate::error::{io_err, LerobotWriteError};
use crate::meta::{
    info_json, json_line, jsonl, EpisodeLine, EpisodeStatsLine, NormStatsFile, Ordered, TaskLine,
};
use crate::parquet_file::EpisodeSchema;
use crate::spec::{validate_spec, DatasetSpec, EpisodeRecord, FeatureKind, ACTION_COLUMN, CHUNKS_SIZE, INDEX_COLUMNS};
use crate::stats::{image_stats_entry, norm_stats, vector_stats, ImageStatsSummary};
use crate::STATE_COLUMN;

/// `episodes.jsonl` fields the writer fills itself; extra fields may not replace them.
const EPISODE_FIELDS: [&str; 3] = ["episode_index", "tasks", "length"];

/// Features whose values go to openpi's `norm_stats.json`, with openpi's names for them.
const NORM_FEATURES: [(&str, &str); 2] = [(STATE_COLUMN, "state"), (ACTION_COLUMN, "actions")];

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
    partial: PartialDir,
    /// Replace an existing non-empty `root` at `finish`.
    overwrite: bool,
    /// The validated spec.
    spec: DatasetSpec,
    /// The parquet layout of the episode files.
    episode_schema: EpisodeSchema,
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
        if root.file_name().is_none() {
            let reason = "the dataset path has no final name to build beside".into();
            return Err(LerobotWriteError::Spec { path: root, reason });
        }
        check_target(&root, overwrite)?;
        let partial = PartialDir::create(&root)?;
        for dir in ["meta", "data"] {
            let dir = partial.path().join(dir);
            fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        }
        let episode_schema = EpisodeSchema::new(&spec, &partial.path().join("data"))?;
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
            episode_schema,
            tasks: Vec::new(),
            episode_lines: Vec::new(),
            stats_lines: Vec::new(),
            total_frames: 0,
            norm,
        })
    }

    /// The directory the dataset is being built in (`root.partial`).
    pub fn partial_dir(&self) -> &Path {
        self.partial.path()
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
        let data = self.partial.path().join(format!("data/chunk-{chunk:03}/episode_{index:06}.parquet"));
        self.episode_schema.write(&data, &self.spec, &episode.columns, &timestamps, &index_columns)?;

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
                        self.partial.path().join(format!("videos/chunk-{chunk:03}/{}/episode_{index:06}.mp4", feature.key));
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
            &self.partial.path().join("meta/episodes_stats.jsonl"),
            &EpisodeStatsLine { episode_index: index, stats: Ordered(stats) },
        )?;
        let episode_line = json_line(
            &self.partial.path().join("meta/episodes.jsonl"),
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
        let meta = self.partial.path().join("meta");
        let video_features = self.spec.features.iter().filter(|f| matches!(f.kind, FeatureKind::Video { .. })).count();
        let summary = DatasetSummary {
            root: self.root.clone(),
            episodes,
            frames: self.total_frames,
            tasks: self.tasks.len(),
            videos: episodes * video_features,
        };

        let info = info_json(&self.spec, &summary);
        let path = meta.join("info.json");
        let mut text = Vec::new();
        let mut ser =
            serde_json::Serializer::with_formatter(&mut text, serde_json::ser::PrettyFormatter::with_indent(b"    "));
        info.serialize(&mut ser).map_err(|source| LerobotWriteError::Json { path: path.clone(), source })?;
        text.push(b'\n');
        self.partial.write("meta/info.json", &text)?;

        let path = meta.join("tasks.jsonl");
        let mut lines = Vec::with_capacity(self.tasks.len());
        for (task_index, task) in self.tasks.iter().enumerate() {
            lines.push(json_line(&path, &TaskLine { task_index, task })?);
        }
        // Files inside the folder being built: written and fsynced, the folder renamed whole.
        self.partial.write("meta/tasks.jsonl", jsonl(&lines).as_bytes())?;
        self.partial.write("meta/episodes.jsonl", jsonl(&self.episode_lines).as_bytes())?;
        self.partial.write("meta/episodes_stats.jsonl", jsonl(&self.stats_lines).as_bytes())?;

        let path = meta.join("norm_stats.json");
        let norm = NormStatsFile {
            norm_stats: Ordered(self.norm.iter().map(|n| (n.name.to_owned(), norm_stats(&n.values, n.dim))).collect()),
        };
        let mut text = serde_json::to_vec_pretty(&norm)
            .map_err(|source| LerobotWriteError::Json { path: path.clone(), source })?;
        text.push(b'\n');
        self.partial.write("meta/norm_stats.json", &text)?;

        install(self.partial, &self.root, self.overwrite)?;
        Ok(summary)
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
}


/// Checks that `root` may become the dataset: nothing there, an empty directory, or (only with
/// `overwrite`) a non-empty directory; anything else is an error.
fn check_target(root: &Path, overwrite: bool) -> Result<(), LerobotWriteError> {
    let exists = |reason: &str| Err(LerobotWriteError::Exists { path: root.to_path_buf(), reason: reason.into() });
    match fs::symlink_metadata(root) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(LerobotWriteError::Io { path: root.to_path_buf(), source }),
        Ok(meta) if !meta.is_dir() => exists("exists and is not a directory; it is never replaced"),
        Ok(_) => {
            let empty = fs::read_dir(root).map_err(io_err(root))?.next().is_none();
            if empty || overwrite {
                Ok(())
            } else {
                exists("is a non-empty directory; pass overwrite to replace it")
            }
        }
    }
}

/// Puts the finished `partial` in place of `root`, checking `root` again (it may have changed since
/// [`DatasetWriter::create`] looked): an old dataset (or empty directory) is set aside and removed
/// only once the new one is in place ([`PartialDir::commit`]).
fn install(partial: PartialDir, root: &Path, overwrite: bool) -> Result<(), LerobotWriteError> {
    check_target(root, overwrite)?;
    partial.commit()?;
    Ok(())
}
