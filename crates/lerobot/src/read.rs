//! Reading LeRobot v2.1 episode files: the `observation.state` column of an episode, and every
//! float32/int64 column of an episode file, as plain arrays.
//!
//! Parquet is read with the `parquet` crate's row (record) API, without Arrow.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::errors::ParquetError;
use parquet::basic::{ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use parquet::schema::types::Type;

use crate::error::LerobotReadError;
use crate::info::{list_lerobot_episodes, read_lerobot_info, LeRobotInfo, STATE_COLUMN};

/// The `observation.state` of one episode, as [`read_lerobot_state`] reads it.
#[derive(Clone, Debug, PartialEq)]
pub struct LeRobotState {
    /// The dataset's `meta/info.json`; `info.state_names` names the values of a frame.
    pub info: LeRobotInfo,
    /// The episode's parquet file.
    pub path: PathBuf,
    /// Every row's state, in file order (frame order where the file has `frame_index`): rows x
    /// `info.state_names.len()` values, row-major, widened from float32 to f64.
    pub values: Vec<f64>,
}

/// Reads the `observation.state` column of episode `episode` of the LeRobot dataset at `root`.
///
/// Every row must hold one value per state name of `info.json`, finite; when the file has a
/// `frame_index` column the rows must be in frame order. Errors name the parquet file (or
/// `info.json`); a missing episode lists the episodes on disk.
pub fn read_lerobot_state(root: impl AsRef<Path>, episode: usize) -> Result<LeRobotState, LerobotReadError> {
    let root = root.as_ref();
    let info = read_lerobot_info(root)?;
    let path = info.episode_path(episode)?;
    if !path.is_file() {
        // The listing is only there to make the error useful; failing to list does not change it.
        let on_disk = list_lerobot_episodes(root).unwrap_or_default();
        return Err(LerobotReadError::EpisodeNotFound { path, episode, on_disk });
    }
    let values = catching_decoder_panics(&path, || read_state_column(&path, info.state_names.len()))?;
    Ok(LeRobotState { info, path, values })
}

/// `read` (a decode of the parquet file `path`) with a panic of the parquet crate turned into
/// [`LerobotReadError::Decoder`]. Its decoder and record reader panic on some corrupt pages and
/// schemas instead of returning an error (the newest release, 60.2, still does: found by
/// wbwam-fuzz), so every row decode of this crate runs under `catch_unwind`, and a corrupt file is
/// an error like every other corruption.
fn catching_decoder_panics<T>(path: &Path, read: impl FnOnce() -> Result<T, LerobotReadError>) -> Result<T, LerobotReadError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).unwrap_or_else(|panic| {
        let message = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()));
        Err(LerobotReadError::Decoder { path: path.to_path_buf(), message: message.unwrap_or_else(|| "a panic without a message".into()) })
    })
}

/// A [`ParquetError`] on `path` as a [`LerobotReadError::Parquet`].
fn parquet_err(path: &Path) -> impl FnOnce(ParquetError) -> LerobotReadError + '_ {
    move |source| LerobotReadError::Parquet { path: path.to_path_buf(), source }
}

/// Bytes a column chunk may inflate to beyond the file's size: the rule of `wbwam_motion::gzip`
/// (48 MiB plus the compressed size), so a snappy bomb is an error and not an out-of-memory kill.
const INFLATE_HEADROOM: u64 = 48 << 20;

/// Opens the parquet file `path`, its footer read and checked against the file ([`check_footer`]).
fn open_parquet(path: &Path) -> Result<SerializedFileReader<File>, LerobotReadError> {
    let file = File::open(path).map_err(|source| LerobotReadError::Io { path: path.to_path_buf(), source })?;
    let file_len = file.metadata().map_err(|source| LerobotReadError::Io { path: path.to_path_buf(), source })?.len();
    let reader = SerializedFileReader::new(file).map_err(parquet_err(path))?;
    check_footer(path, &reader, file_len)?;
    Ok(reader)
}

/// Checks what the footer says against the file before a page is read: every column chunk lies
/// inside the file, inflates to at most [`INFLATE_HEADROOM`] plus the file's size, and the row
/// groups' rows sum to the file's `num_rows`. The parquet crate trusts these fields (a negative
/// offset panics in its `byte_range`, a page is allocated at its claimed size); the pages' own
/// headers are checked by the crate against the bytes it decodes.
fn check_footer(path: &Path, reader: &SerializedFileReader<File>, file_len: u64) -> Result<(), LerobotReadError> {
    let lie = |field: String, value: i64, holds: String| LerobotReadError::Footer { path: path.to_path_buf(), field, value, holds };
    let cap = INFLATE_HEADROOM + file_len;
    let metadata = reader.metadata();
    let mut rows = 0i64;
    for (g, group) in metadata.row_groups().iter().enumerate() {
        if group.num_rows() < 0 {
            return Err(lie(format!("row group {g}: num_rows"), group.num_rows(), "a count is not negative".into()));
        }
        rows = rows.saturating_add(group.num_rows());
        for (c, column) in group.columns().iter().enumerate() {
            let field = |name: &str| format!("row group {g}, column {c}: {name}");
            let start = column.dictionary_page_offset().unwrap_or(column.data_page_offset());
            let within = |v: i64| u64::try_from(v).is_ok_and(|v| v <= file_len);
            for (name, value) in [("data_page_offset", column.data_page_offset()), ("compressed_size", column.compressed_size())]
                .into_iter()
                .chain(column.dictionary_page_offset().map(|v| ("dictionary_page_offset", v)))
            {
                if !within(value) {
                    return Err(lie(field(name), value, format!("the file holds {file_len} bytes")));
                }
            }
            if !within(start.saturating_add(column.compressed_size())) {
                let holds = format!("the chunk from byte {start} ends past the file's {file_len} bytes");
                return Err(lie(field("compressed_size"), column.compressed_size(), holds));
            }
            if !u64::try_from(column.uncompressed_size()).is_ok_and(|v| v <= cap) {
                let holds = format!("a chunk of a {file_len}-byte file may inflate to {cap} bytes (48 MiB plus the file's size)");
                return Err(lie(field("total_uncompressed_size"), column.uncompressed_size(), holds));
            }
        }
    }
    let num_rows = metadata.file_metadata().num_rows();
    if rows != num_rows {
        return Err(lie("num_rows".into(), num_rows, format!("its row groups hold {rows} rows")));
    }
    Ok(())
}

/// The rows decoded must be the rows the footer claims (a row group whose pages end early is a lie
/// of its `num_rows`).
fn check_rows_read(path: &Path, claimed: i64, read: usize) -> Result<(), LerobotReadError> {
    if i64::try_from(read).ok() != Some(claimed) {
        let holds = format!("its pages hold {read} rows");
        return Err(LerobotReadError::Footer { path: path.to_path_buf(), field: "num_rows".into(), value: claimed, holds });
    }
    Ok(())
}

/// Rows a file can plausibly hold, for reserving its values: `num_rows` is checked against the row
/// groups, but both are the footer's word, so the reservation is also bounded by the file's bytes
/// (the vector grows past it if the file really holds more).
fn reserve_rows(claimed: i64, values_per_row: usize, file_len: usize) -> usize {
    usize::try_from(claimed).unwrap_or(0).saturating_mul(values_per_row).min(file_len)
}

/// The `observation.state` lists of every row of `path`, concatenated (rows x `width`), as f64.
fn read_state_column(path: &Path, width: usize) -> Result<Vec<f64>, LerobotReadError> {
    let err = |reason: String| LerobotReadError::Column { path: path.to_path_buf(), reason };
    let reader = open_parquet(path)?;
    let metadata = reader.metadata().file_metadata();
    let schema = metadata.schema();
    let field = |name: &str| schema.get_fields().iter().find(|f| f.name() == name).cloned();
    let state = field(STATE_COLUMN).ok_or_else(|| {
        let columns: Vec<&str> = schema.get_fields().iter().map(|f| f.name()).collect();
        err(format!("no column `{STATE_COLUMN}` (columns: {columns:?})"))
    })?;
    // Only the columns used are decoded; `frame_index` checks the row order where present.
    let mut columns = vec![state];
    columns.extend(field("frame_index"));
    let projection =
        Type::group_type_builder(schema.name()).with_fields(columns).build().map_err(parquet_err(path))?;
    let file_len = path.metadata().map_or(0, |m| m.len() as usize);
    let mut values = Vec::with_capacity(reserve_rows(metadata.num_rows(), width, file_len));
    let iter = reader.get_row_iter(Some(projection)).map_err(parquet_err(path))?;
    let mut read = 0;
    for (t, row) in iter.enumerate() {
        let row = row.map_err(|source| LerobotReadError::ParquetRow { path: path.to_path_buf(), row: t, source })?;
        read += 1;
        for (name, value) in row.get_column_iter() {
            match (name.as_str(), value) {
                (STATE_COLUMN, Field::ListInternal(list)) => {
                    if list.len() != width {
                        return Err(err(format!("row {t}: {} state values, info.json names {width}", list.len())));
                    }
                    for (k, v) in list.elements().iter().enumerate() {
                        let v = match v {
                            Field::Float(v) => f64::from(*v),
                            Field::Double(v) => *v,
                            other => return Err(err(format!("row {t}, value {k}: {other} is not a float"))),
                        };
                        if !v.is_finite() {
                            return Err(err(format!("row {t}, value {k}: {v} is not finite")));
                        }
                        values.push(v);
                    }
                }
                (STATE_COLUMN, other) => return Err(err(format!("row {t}: `{STATE_COLUMN}` is {other}, not a list"))),
                ("frame_index", Field::Long(i)) if usize::try_from(*i).ok() == Some(t) => {}
                ("frame_index", other) => {
                    return Err(err(format!("row {t} has frame_index {other}: rows are not in frame order")))
                }
                _ => {}
            }
        }
    }
    check_rows_read(path, metadata.num_rows(), read)?;
    Ok(values)
}

/// Every float32 and int64 column of one LeRobot episode parquet file, decoded.
///
/// A `fixed_size_list<float32>` column (a vector feature such as `observation.state`) is a `(dim,
/// values)` pair with `values` row-major, rows x dim; a scalar float32 column (`timestamp`) has
/// dim 1. Columns of other types (strings, booleans, doubles) are named in `other`, not decoded.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LeRobotColumns {
    /// Rows in the file: the episode's frames.
    pub rows: usize,
    /// float32 columns by name: `(dim, rows * dim values)`, bit for bit as stored.
    pub float32: BTreeMap<String, (usize, Vec<f32>)>,
    /// int64 columns by name (`frame_index`, `episode_index`, `index`, `task_index`), one per row.
    pub int64: BTreeMap<String, Vec<i64>>,
    /// Top-level columns of any other type, in file order.
    pub other: Vec<String>,
}

/// How [`read_lerobot_columns`] decodes a top-level parquet column.
#[derive(Clone, Copy, Debug, PartialEq)]
enum ColumnKind {
    /// A three-level LIST of float leaves (what pyarrow writes for `fixed_size_list<float32>`).
    FloatList,
    /// A float32 leaf.
    Float,
    /// An int64 leaf.
    Int64,
}

/// The kind of a top-level column, or `None` when it is not one [`read_lerobot_columns`] decodes.
fn column_kind(field: &Type) -> Option<ColumnKind> {
    if field.is_primitive() {
        return match field.get_physical_type() {
            PhysicalType::FLOAT => Some(ColumnKind::Float),
            PhysicalType::INT64 => Some(ColumnKind::Int64),
            _ => None,
        };
    }
    let info = field.get_basic_info();
    let is_list = info.converted_type() == ConvertedType::LIST || info.logical_type_ref() == Some(&LogicalType::List);
    // LIST annotation > one repeated group > one float leaf (parquet's three-level list layout);
    // the legacy two-level form (a repeated leaf) is not what pyarrow writes and is not decoded.
    let [list] = field.get_fields() else { return None };
    let list_info = list.get_basic_info();
    if !(is_list && list.is_group() && list_info.has_repetition() && list_info.repetition() == Repetition::REPEATED) {
        return None;
    }
    let [element] = list.get_fields() else { return None };
    (element.is_primitive() && element.get_physical_type() == PhysicalType::FLOAT).then_some(ColumnKind::FloatList)
}

/// Reads every float32 (scalar or list) and int64 column of the LeRobot episode file `path`.
///
/// Each list column must have the same length in every row (its dim); null values and non-finite
/// floats are errors, as LeRobot never writes them. Errors name the file, the column and the row;
/// a panic of the parquet decoder is [`LerobotReadError::Decoder`].
pub fn read_lerobot_columns(path: impl AsRef<Path>) -> Result<LeRobotColumns, LerobotReadError> {
    let path = path.as_ref();
    catching_decoder_panics(path, || read_columns(path))
}

fn read_columns(path: &Path) -> Result<LeRobotColumns, LerobotReadError> {
    let err = |reason: String| LerobotReadError::Column { path: path.to_path_buf(), reason };
    let reader = open_parquet(path)?;
    let metadata = reader.metadata().file_metadata();
    let schema = metadata.schema();
    let mut out = LeRobotColumns { rows: usize::try_from(metadata.num_rows()).unwrap_or(0), ..Default::default() };
    let mut kinds = BTreeMap::new();
    let mut decoded: Vec<Arc<Type>> = Vec::new();
    for field in schema.get_fields() {
        match column_kind(field) {
            Some(kind) => {
                kinds.insert(field.name().to_owned(), kind);
                decoded.push(field.clone());
            }
            None => out.other.push(field.name().to_owned()),
        }
    }
    let projection =
        Type::group_type_builder(schema.name()).with_fields(decoded).build().map_err(parquet_err(path))?;
    let iter = reader.get_row_iter(Some(projection)).map_err(parquet_err(path))?;
    let mut read = 0;
    for (t, row) in iter.enumerate() {
        let row = row.map_err(|source| LerobotReadError::ParquetRow { path: path.to_path_buf(), row: t, source })?;
        read += 1;
        for (name, value) in row.get_column_iter() {
            let bad = |what: &dyn std::fmt::Display| err(format!("row {t}, column `{name}`: {what}"));
            match (kinds.get(name), value) {
                (Some(ColumnKind::FloatList), Field::ListInternal(list)) => {
                    let (dim, values) = out.float32.entry(name.clone()).or_insert((list.len(), Vec::new()));
                    if list.len() != *dim {
                        return Err(bad(&format!("{} values, earlier rows have {dim}", list.len())));
                    }
                    for (k, v) in list.elements().iter().enumerate() {
                        match v {
                            Field::Float(v) if v.is_finite() => values.push(*v),
                            Field::Float(v) => return Err(bad(&format!("value {k} is {v}, not a finite number"))),
                            other => return Err(bad(&format!("value {k} is {other}, not a float32"))),
                        }
                    }
                }
                (Some(ColumnKind::Float), Field::Float(v)) if v.is_finite() => {
                    out.float32.entry(name.clone()).or_insert((1, Vec::new())).1.push(*v)
                }
                (Some(ColumnKind::Float), Field::Float(v)) => return Err(bad(&format!("{v} is not a finite number"))),
                (Some(ColumnKind::Int64), Field::Long(v)) => out.int64.entry(name.clone()).or_default().push(*v),
                (_, other) => return Err(bad(other)),
            }
        }
    }
    check_rows_read(path, metadata.num_rows(), read)?;
    Ok(out)
}
