//! The errors of reading and of writing a LeRobot dataset; every variant names the path concerned.

use std::io;
use std::path::{Path, PathBuf};

use parquet::errors::ParquetError;
use wbwam_atomic::AtomicError;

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
    /// The parquet footer claims what the file cannot hold (checked before any page is read).
    #[error("{}: parquet footer: {field} is {value}, but {holds}", .path.display())]
    Footer {
        /// The parquet file.
        path: PathBuf,
        /// The footer field, with its row group and column (`row group 0, column 2: data_page_offset`).
        field: String,
        /// The value the footer gives.
        value: i64,
        /// What the file holds instead.
        holds: String,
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
    /// The parquet crate panicked decoding the file (parquet 60.2 unwraps and asserts on some corrupt
    /// page headers, definition levels and list schemas, found by wbwam-fuzz); caught, so a corrupt
    /// file is an error, not a crash.
    #[error("{}: the parquet reader failed on a corrupt file: {message}", .path.display())]
    Decoder {
        /// The parquet file.
        path: PathBuf,
        /// The decoder's panic message.
        message: String,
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

/// What went wrong writing a LeRobot dataset; every variant names the path concerned.
#[derive(Debug, thiserror::Error)]
pub enum LerobotWriteError {
    /// Looking at the dataset root or creating a folder inside the dataset failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The [`DatasetSpec`](crate::DatasetSpec) cannot describe a LeRobot dataset.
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
    /// An RGB frame given to [`ImageStats::push_rgb`](crate::ImageStats::push_rgb) has the wrong byte count or size.
    #[error("RGB frame for image stats: {reason}")]
    Frame {
        /// What was wrong.
        reason: String,
    },
    /// The parquet writer failed.
    #[error("{}: parquet: {source}", .path.display())]
    Parquet {
        /// The episode file (or, for the schema, the `data` folder).
        path: PathBuf,
        /// What the parquet crate reported.
        #[source]
        source: ParquetError,
    },
    /// Writing a file of the dataset, moving a video in, or putting the finished dataset in place
    /// failed (the atomic-write steps of `wbwam-atomic`).
    #[error(transparent)]
    Atomic(#[from] AtomicError),
    /// A metadata record could not be serialized as JSON.
    #[error("{}: {source}", .path.display())]
    Json {
        /// The metadata file.
        path: PathBuf,
        /// The serializer's error.
        #[source]
        source: serde_json::Error,
    },
    /// [`DatasetWriter::finish`](crate::DatasetWriter::finish) was called before any episode was added.
    #[error("{}: no episodes were added; an empty dataset is not written", .path.display())]
    Empty {
        /// The dataset root.
        path: PathBuf,
    },
}

/// An [`io::Error`] on `path` as a [`LerobotWriteError::Io`].
pub(crate) fn io_err(path: &Path) -> impl FnOnce(io::Error) -> LerobotWriteError + '_ {
    move |source| LerobotWriteError::Io { path: path.to_path_buf(), source }
}
