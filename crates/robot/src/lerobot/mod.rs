//! LeRobot v2.1 datasets: `meta/info.json` plus one parquet file per episode
//! (`data/chunk-XXX/episode_YYYYYY.parquet` by the `data_path` template) and, per video feature, one
//! mp4 per episode (`videos/chunk-XXX/{video_key}/episode_YYYYYY.mp4`).
//!
//! Reading (the `read` half): [`read_lerobot_info`], [`list_lerobot_episodes`],
//! [`read_lerobot_episode`] (the `observation.state` column as a [`JointStateMotion`]) and
//! [`read_lerobot_columns`] (every float32 and int64 column of one episode file).
//!
//! Writing (the `write` half): [`DatasetWriter`] builds a dataset from [`EpisodeRecord`]s in
//! LeRobot's layout: typed parquet (`fixed_size_list<float32>` vectors, int64 indices, the
//! `huggingface` and `ARROW:schema` metadata that `datasets` and pyarrow read), `meta/info.json`,
//! `tasks.jsonl`, `episodes.jsonl`, `episodes_stats.jsonl`, and an openpi `norm_stats.json`.
//!
//! Parquet is read and written with the `parquet` crate's record and column APIs, without Arrow.
//!
//! [`JointStateMotion`]: crate::humanoid::JointStateMotion

mod arrow_schema;
mod read;
mod write;

pub use read::{
    list_lerobot_episodes, read_lerobot_columns, read_lerobot_episode, read_lerobot_info, LeRobotColumns, LeRobotInfo,
    STATE_COLUMN,
};
pub use write::{
    image_stats_sample_indices, DatasetSpec, DatasetSummary, DatasetWriter, EpisodeRecord, FeatureKind, FeatureSpec,
    ImageStats, ImageStatsSummary, LerobotWriteError, VideoFile, ACTION_COLUMN, CHUNKS_SIZE,
};
