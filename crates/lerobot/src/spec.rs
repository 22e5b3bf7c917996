//! The shape of a LeRobot dataset to write ([`DatasetSpec`], its [`FeatureSpec`]s) and of one
//! episode to add ([`EpisodeRecord`]), with the checks a spec must pass.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use crate::error::LerobotWriteError;
use crate::stats::ImageStats;

/// The parquet column holding the commanded action.
pub const ACTION_COLUMN: &str = "action";

/// Episodes per `chunk-XXX` directory, as LeRobot uses.
pub const CHUNKS_SIZE: usize = 1000;

/// The int64 columns LeRobot adds to every frame, in its column order (after `timestamp`).
pub(crate) const INDEX_COLUMNS: [&str; 4] = ["frame_index", "episode_index", "index", "task_index"];

/// Keys LeRobot reserves for its own per-frame columns (`task` is the frame's task text).
const RESERVED_KEYS: [&str; 6] = ["timestamp", "frame_index", "episode_index", "index", "task_index", "task"];

/// The largest vector dim accepted: the Arrow schema stores list sizes as int32.
const MAX_DIM: usize = i32::MAX as usize;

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

/// Checks the spec: a positive fps, at least one feature, unique non-reserved keys, usable dims,
/// names and video sizes.
pub(crate) fn validate_spec(root: &Path, spec: &DatasetSpec) -> Result<(), LerobotWriteError> {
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
