//! LeRobot v2.1 datasets: `meta/info.json` plus one parquet file per episode
//! (`data/chunk-XXX/episode_YYYYYY.parquet` by the `data_path` template) and, per video feature, one
//! mp4 per episode (`videos/chunk-XXX/{video_key}/episode_YYYYYY.mp4`).
//!
//! Reading: [`read_lerobot_info`], [`list_lerobot_episodes`], [`read_lerobot_state`] (the
//! `observation.state` column of one episode) and [`read_lerobot_columns`] (every float32 and int64
//! column of one episode file).
//!
//! Writing: [`DatasetWriter`] builds a dataset from [`EpisodeRecord`]s in LeRobot's layout: typed
//! parquet (`fixed_size_list<float32>` vectors, int64 indices, the `huggingface` and `ARROW:schema`
//! metadata that `datasets` and pyarrow read), `meta/info.json`, `tasks.jsonl`, `episodes.jsonl`,
//! `episodes_stats.jsonl`, and an openpi `norm_stats.json`.
//!
//! The crate knows datasets, not robots: column names and values go in and come out as they are;
//! mapping state names onto a robot's joints is the robot crate's. Parquet is read and written with
//! the `parquet` crate's record and column APIs, without Arrow.

mod arrow_schema;
mod error;
mod info;
mod meta;
mod parquet_file;
mod read;
mod spec;
mod stats;
mod writer;

pub use error::{LerobotReadError, LerobotWriteError, TemplateError};
pub use info::{list_lerobot_episodes, read_lerobot_info, LeRobotInfo, STATE_COLUMN};
pub use read::{read_lerobot_columns, read_lerobot_state, LeRobotColumns, LeRobotState};
pub use spec::{DatasetSpec, EpisodeRecord, FeatureKind, FeatureSpec, VideoFile, ACTION_COLUMN, CHUNKS_SIZE};
pub use stats::{image_stats_sample_indices, ImageStats, ImageStatsSummary};
pub use writer::{DatasetSummary, DatasetWriter};
