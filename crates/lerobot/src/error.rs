//! The errors of reading a LeRobot dataset; every variant names the file concerned.

use std::io;
use std::path::PathBuf;

use parquet::errors::ParquetError;

/// What went wrong reading a LeRobot dataset (`meta/info.json`, the listing, an episode file).
#[derive(Debug, thiserror::Error)]
pub enum LerobotReadError {
    /// Opening or reading a file or directory failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The parquet reader rejected the file (its footer, schema or projection).
    #[error("{}: {source}", .path.display())]
    Parquet {
        /// The parquet file.
        path: PathBuf,
        /// What the parquet crate reported.
        #[source]
        source: ParquetError,
    },
    /// The parquet reader failed on one row.
    #[error("{}: row {row}: {source}", .path.display())]
    ParquetRow {
        /// The parquet file.
        path: PathBuf,
        /// The row (frame), from 0.
        row: usize,
        /// What the parquet crate reported.
        #[source]
        source: ParquetError,
    },
    /// A parquet file reads but its columns are not a LeRobot episode's (a missing column, a wrong
    /// length, type or value, rows out of frame order).
    #[error("{}: {reason}", .path.display())]
    Column {
        /// The parquet file.
        path: PathBuf,
        /// What was wrong, naming the row and column.
        reason: String,
    },
    /// `meta/info.json` is not JSON.
    #[error("{}: not valid JSON: {source}", .path.display())]
    InfoJson {
        /// The metadata file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// `meta/info.json` is missing a field or has a bad value.
    #[error("{}: {reason}", .path.display())]
    Metadata {
        /// The metadata file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The `data_path` template of `meta/info.json` cannot be filled.
    #[error("{}: {source}", .path.display())]
    Template {
        /// The metadata file.
        path: PathBuf,
        /// What is wrong with the template.
        #[source]
        source: TemplateError,
    },
    /// An episode is not on disk (datasets are often copied partially).
    #[error("{}: episode {episode} is not on disk (episodes on disk: {on_disk:?})", .path.display())]
    EpisodeNotFound {
        /// Where the episode's parquet file would be.
        path: PathBuf,
        /// The episode asked for.
        episode: usize,
        /// The episodes whose files are present.
        on_disk: Vec<usize>,
    },
}

/// Why a `data_path` template (Python `str.format`, e.g. `episode_{episode_index:06d}`) cannot be
/// filled; each names the template.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    /// A `{` without its `}`.
    #[error("unclosed `{{` in data_path `{template}`")]
    Unclosed {
        /// The template.
        template: String,
    },
    /// A placeholder other than `episode_chunk` and `episode_index`.
    #[error("unknown placeholder `{{{spec}}}` in data_path `{template}`")]
    UnknownPlaceholder {
        /// The placeholder's text between the braces.
        spec: String,
        /// The template.
        template: String,
    },
    /// A format spec other than none, `d` or `0Nd`.
    #[error("unsupported format `{{{spec}}}` in data_path `{template}` (only `:0Nd`)")]
    UnsupportedFormat {
        /// The placeholder's text between the braces.
        spec: String,
        /// The template.
        template: String,
    },
}
