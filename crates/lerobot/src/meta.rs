//! The JSON metadata of a LeRobot v2.1 dataset, laid out field for field as LeRobot writes it:
//! `meta/info.json`, `tasks.jsonl`, `episodes.jsonl`, `episodes_stats.jsonl`, and openpi's
//! `norm_stats.json`.

use std::path::Path;

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::error::LerobotWriteError;
use crate::spec::{DatasetSpec, FeatureKind, CHUNKS_SIZE, INDEX_COLUMNS};
use crate::writer::DatasetSummary;

/// The dataset format version written to `info.json`.
const CODEBASE_VERSION: &str = "v2.1";

/// `info.json` path templates (Python `str.format`), matching the paths [`DatasetWriter`](crate::DatasetWriter)
/// writes.
const DATA_PATH: &str = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
const VIDEO_PATH: &str = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";

/// One compact JSON line for the jsonl file `path` (named in the error).
pub(crate) fn json_line(path: &Path, value: &impl Serialize) -> Result<String, LerobotWriteError> {
    serde_json::to_string(value).map_err(|source| LerobotWriteError::Json { path: path.to_path_buf(), source })
}

/// Lines joined as a jsonl file, each ended by a newline.
pub(crate) fn jsonl(lines: &[String]) -> String {
    lines.iter().flat_map(|l| [l.as_str(), "\n"]).collect()
}

/// `info.json` of a dataset of `spec` holding what `summary` counts.
pub(crate) fn info_json<'a>(spec: &'a DatasetSpec, summary: &DatasetSummary) -> InfoJson<'a> {
    let fps = spec.fps;
    let has_videos = summary.videos > 0;
    let mut features = Vec::with_capacity(spec.features.len() + 1 + INDEX_COLUMNS.len());
    for f in &spec.features {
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
        robot_type: &spec.robot_type,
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

/// A JSON object that keeps its entries in the given order (serde_json's `Map` sorts its keys).
pub(crate) struct Ordered<V>(pub(crate) Vec<(String, V)>);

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
pub(crate) struct InfoJson<'a> {
    pub(crate) codebase_version: &'a str,
    pub(crate) robot_type: &'a str,
    pub(crate) total_episodes: usize,
    pub(crate) total_frames: usize,
    pub(crate) total_tasks: usize,
    pub(crate) total_videos: usize,
    pub(crate) total_chunks: usize,
    pub(crate) chunks_size: usize,
    pub(crate) fps: u32,
    pub(crate) splits: Splits,
    pub(crate) data_path: &'a str,
    /// `null` for a dataset without video features, as LeRobot writes it.
    pub(crate) video_path: Option<&'a str>,
    pub(crate) features: Ordered<FeatureJson<'a>>,
}

/// `splits` of `info.json`: every episode is training data.
#[derive(Serialize)]
pub(crate) struct Splits {
    pub(crate) train: String,
}

/// One feature of `info.json`.
#[derive(Serialize)]
pub(crate) struct FeatureJson<'a> {
    pub(crate) dtype: &'a str,
    pub(crate) shape: Vec<usize>,
    pub(crate) names: Value,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) info: Option<VideoInfoJson<'a>>,
}

/// The `info` of a video feature in `info.json`, keys as LeRobot writes them.
#[derive(Serialize)]
pub(crate) struct VideoInfoJson<'a> {
    #[serde(rename = "video.height")]
    pub(crate) height: u32,
    #[serde(rename = "video.width")]
    pub(crate) width: u32,
    #[serde(rename = "video.codec")]
    pub(crate) codec: &'a str,
    #[serde(rename = "video.pix_fmt")]
    pub(crate) pix_fmt: &'a str,
    #[serde(rename = "video.is_depth_map")]
    pub(crate) is_depth_map: bool,
    #[serde(rename = "video.fps")]
    pub(crate) fps: u32,
    #[serde(rename = "video.channels")]
    pub(crate) channels: u32,
    pub(crate) has_audio: bool,
}

/// One line of `tasks.jsonl`.
#[derive(Serialize)]
pub(crate) struct TaskLine<'a> {
    pub(crate) task_index: usize,
    pub(crate) task: &'a str,
}

/// One line of `episodes.jsonl`: LeRobot's fields, then the caller's extra ones.
#[derive(Serialize)]
pub(crate) struct EpisodeLine<'a> {
    pub(crate) episode_index: usize,
    pub(crate) tasks: [&'a str; 1],
    pub(crate) length: usize,
    #[serde(flatten)]
    pub(crate) extra: &'a Map<String, Value>,
}

/// One line of `episodes_stats.jsonl`.
#[derive(Serialize)]
pub(crate) struct EpisodeStatsLine {
    pub(crate) episode_index: usize,
    pub(crate) stats: Ordered<FeatureStats>,
}

/// One feature's entry in `episodes_stats.jsonl`, keys in LeRobot's order.
#[derive(Serialize)]
pub(crate) struct FeatureStats {
    pub(crate) min: Value,
    pub(crate) max: Value,
    pub(crate) mean: Value,
    pub(crate) std: Value,
    pub(crate) count: [u64; 1],
}

/// `meta/norm_stats.json`, openpi's layout.
#[derive(Serialize)]
pub(crate) struct NormStatsFile {
    pub(crate) norm_stats: Ordered<NormStats>,
}

/// openpi's `NormStats` of one feature, per component.
#[derive(Serialize)]
pub(crate) struct NormStats {
    pub(crate) mean: Vec<f64>,
    pub(crate) std: Vec<f64>,
    pub(crate) q01: Vec<f64>,
    pub(crate) q99: Vec<f64>,
}
