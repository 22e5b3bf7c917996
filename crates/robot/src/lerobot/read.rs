//! Reading LeRobot v2.1 datasets: `meta/info.json`, the `observation.state` column of an episode as
//! a [`JointStateMotion`], and every float32/int64 column of an episode file as plain arrays.
//!
//! The state names in `info.json` come in three shapes across LeRobot datasets: a flat list
//! `["a", "b"]`, a nested list `[["a", "b"]]` (the G1 sample), or a dict `{"motors": ["a", "b"]}`;
//! all three are read. Names go through [`canonical_joint_name`], so `kLeftShoulderPitch` becomes
//! the model name `left_shoulder_pitch_joint`. LeRobot state has no floating base, so the motions
//! have no root pose.
//!
//! Parquet is read with the `parquet` crate's row (record) API, without Arrow.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::{ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use parquet::schema::types::Type;
use serde_json::Value;

use crate::humanoid::{canonical_joint_name, HumanoidError, JointStateMotion};

/// The parquet column holding the robot joint state.
pub const STATE_COLUMN: &str = "observation.state";

/// What this reader needs from a dataset's `meta/info.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct LeRobotInfo {
    /// The dataset root (the directory holding `meta/` and `data/`).
    pub root: PathBuf,
    /// Frames per second.
    pub fps: f64,
    /// `codebase_version` (e.g. `v2.1`), when stated.
    pub codebase_version: Option<String>,
    /// `robot_type`, when stated.
    pub robot_type: Option<String>,
    /// Names of the `observation.state` values as `info.json` spells them (e.g. `kLeftShoulderPitch`).
    pub state_names: Vec<String>,
    /// The episode file template relative to the root, e.g.
    /// `data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`.
    pub data_path: String,
    /// Episodes per chunk directory.
    pub chunks_size: usize,
    /// Episodes the whole dataset has per `info.json`; a copy may hold fewer on disk
    /// (see [`list_lerobot_episodes`]).
    pub total_episodes: Option<usize>,
}

impl LeRobotInfo {
    /// The parquet file of episode `episode`, by the `data_path` template (whether or not it exists).
    pub fn episode_path(&self, episode: usize) -> Result<PathBuf, HumanoidError> {
        let chunk = episode / self.chunks_size;
        let rel = fill_template(&self.data_path, chunk, episode)
            .map_err(|reason| HumanoidError::Metadata { path: info_path(&self.root), reason })?;
        Ok(self.root.join(rel))
    }
}

/// `meta/info.json` of the dataset at `root`.
fn info_path(root: &Path) -> PathBuf {
    root.join("meta").join("info.json")
}

/// Reads `root/meta/info.json`: fps, the state names (flat, nested or dict form), the data path
/// template and chunk size. Errors name the file and the field.
pub fn read_lerobot_info(root: impl AsRef<Path>) -> Result<LeRobotInfo, HumanoidError> {
    let root = root.as_ref();
    let path = info_path(root);
    let meta = |reason: String| HumanoidError::Metadata { path: path.clone(), reason };
    let text = fs::read_to_string(&path).map_err(|source| HumanoidError::Io { path: path.clone(), source })?;
    let json: Value = serde_json::from_str(&text).map_err(|e| meta(format!("not valid JSON: {e}")))?;
    let fps = json.get("fps").and_then(Value::as_f64).ok_or_else(|| meta("no numeric `fps`".into()))?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(meta(format!("`fps` {fps} is not a positive number")));
    }
    let text_field = |key: &str| json.get(key).and_then(Value::as_str).map(str::to_owned);
    let data_path = text_field("data_path").ok_or_else(|| meta("no string `data_path`".into()))?;
    let chunks_size = match json.get("chunks_size").and_then(Value::as_u64) {
        Some(0) | None => return Err(meta("no positive integer `chunks_size`".into())),
        Some(n) => usize::try_from(n).map_err(|_| meta(format!("`chunks_size` {n} is too large")))?,
    };
    let total_episodes = json.get("total_episodes").and_then(Value::as_u64).and_then(|n| usize::try_from(n).ok());
    let feature = json
        .get("features")
        .and_then(|f| f.get(STATE_COLUMN))
        .ok_or_else(|| meta(format!("no feature `{STATE_COLUMN}` in `features`")))?;
    let names = feature.get("names").ok_or_else(|| meta(format!("feature `{STATE_COLUMN}` has no `names`")))?;
    let state_names = state_names(names).map_err(|reason| meta(format!("`{STATE_COLUMN}.names`: {reason}")))?;
    // `shape` is `[n]` for a vector feature; when stated it must agree with the names.
    if let Some(shape) = feature.get("shape").and_then(Value::as_array) {
        let n: Option<Vec<u64>> = shape.iter().map(Value::as_u64).collect();
        if n.as_deref() != Some(&[state_names.len() as u64]) {
            return Err(meta(format!(
                "`{STATE_COLUMN}` shape {shape:?} disagrees with its {} names",
                state_names.len()
            )));
        }
    }
    Ok(LeRobotInfo {
        root: root.to_path_buf(),
        fps,
        codebase_version: text_field("codebase_version"),
        robot_type: text_field("robot_type"),
        state_names,
        data_path,
        chunks_size,
        total_episodes,
    })
}

/// The state names from `names` in any of its three forms: flat list, nested list, one-key dict.
fn state_names(names: &Value) -> Result<Vec<String>, String> {
    let strings = |list: &[Value]| -> Result<Vec<String>, String> {
        list.iter().map(|v| v.as_str().map(str::to_owned).ok_or_else(|| format!("{v} is not a string"))).collect()
    };
    match names {
        Value::Array(list) if list.iter().all(Value::is_string) => strings(list),
        // Nested: `[["a", "b"]]`; several inner lists are one state vector split in parts.
        Value::Array(list) => {
            let mut out = Vec::new();
            for inner in list {
                let inner = inner.as_array().ok_or_else(|| format!("{inner} is neither a name nor a list of names"))?;
                out.extend(strings(inner)?);
            }
            Ok(out)
        }
        // serde_json sorts object keys, so only a single key gives a defined order.
        Value::Object(map) if map.len() == 1 => match map.values().next() {
            Some(Value::Array(list)) => strings(list),
            _ => Err(format!("{names} does not hold a list of names")),
        },
        Value::Object(map) => Err(format!(
            "a dict of names needs exactly one key (like `motors`), found {:?}",
            map.keys().collect::<Vec<_>>()
        )),
        other => Err(format!("{other} is not a list of names")),
    }
}

/// Fills `{episode_chunk}` and `{episode_index}` (each optionally with a zero-pad spec `:0Nd`).
fn fill_template(template: &str, chunk: usize, episode: usize) -> Result<String, String> {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').ok_or_else(|| format!("unclosed `{{` in data_path `{template}`"))? + open;
        let spec = &rest[open + 1..close];
        let (name, format) = spec.split_once(':').unwrap_or((spec, ""));
        let value = match name {
            "episode_chunk" => chunk,
            "episode_index" => episode,
            _ => return Err(format!("unknown placeholder `{{{spec}}}` in data_path `{template}`")),
        };
        let width = match format {
            "" | "d" => 0,
            f => f
                .strip_prefix('0')
                .and_then(|w| w.strip_suffix('d'))
                .and_then(|w| w.parse::<usize>().ok())
                .ok_or_else(|| format!("unsupported format `{{{spec}}}` in data_path `{template}` (only `:0Nd`)"))?,
        };
        out.push_str(&format!("{value:0width$}"));
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The episodes whose parquet files are on disk under `root/data/*/`, ascending.
///
/// This lists what is present, not what `info.json` promises: a partial copy (like the G1 sample,
/// whose `info.json` says 100 episodes while only episode 0 is on disk) lists only its files. A file
/// counts when its name `episode_N.parquet` and its directory match the `data_path` template for N.
pub fn list_lerobot_episodes(root: impl AsRef<Path>) -> Result<Vec<usize>, HumanoidError> {
    let root = root.as_ref();
    let info = read_lerobot_info(root)?;
    let data = root.join("data");
    let io_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| HumanoidError::Io { path, source }
    };
    let mut episodes = Vec::new();
    for chunk in fs::read_dir(&data).map_err(io_err(&data))? {
        let chunk = chunk.map_err(io_err(&data))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for file in fs::read_dir(&chunk).map_err(io_err(&chunk))? {
            let file = file.map_err(io_err(&chunk))?.path();
            let index = file
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("episode_")?.strip_suffix(".parquet")?.parse::<usize>().ok());
            if let Some(index) = index {
                if info.episode_path(index)? == file {
                    episodes.push(index);
                }
            }
        }
    }
    episodes.sort_unstable();
    Ok(episodes)
}

/// Reads episode `episode` of the LeRobot dataset at `root` as a [`JointStateMotion`].
///
/// The joint names are `info.json`'s state names through [`canonical_joint_name`]; the values are
/// the `observation.state` list of every row, in file order, which must be frame order when the
/// file has a `frame_index` column. No root pose. Errors name the parquet file (or `info.json`).
pub fn read_lerobot_episode(root: impl AsRef<Path>, episode: usize) -> Result<JointStateMotion, HumanoidError> {
    let root = root.as_ref();
    let info = read_lerobot_info(root)?;
    let path = info.episode_path(episode)?;
    if !path.is_file() {
        // The listing is only there to make the error useful; failing to list does not change it.
        let on_disk = list_lerobot_episodes(root).unwrap_or_default();
        return Err(HumanoidError::EpisodeNotFound { path, episode, on_disk });
    }
    let dof_pos = read_state_column(&path, info.state_names.len())?;
    let motion = JointStateMotion {
        fps: info.fps,
        joint_names: info.state_names.iter().map(|n| canonical_joint_name(n)).collect(),
        root_pos: None,
        root_quat: None,
        dof_pos,
        source: path,
    };
    motion.validate()?;
    Ok(motion)
}

/// The `observation.state` lists of every row of `path`, concatenated (rows x `width`), as f64.
fn read_state_column(path: &Path, width: usize) -> Result<Vec<f64>, HumanoidError> {
    let err = |reason: String| HumanoidError::Parquet { path: path.to_path_buf(), reason };
    let file = File::open(path).map_err(|source| HumanoidError::Io { path: path.to_path_buf(), source })?;
    let reader = SerializedFileReader::new(file).map_err(|e| err(e.to_string()))?;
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
        Type::group_type_builder(schema.name()).with_fields(columns).build().map_err(|e| err(e.to_string()))?;
    let rows = usize::try_from(metadata.num_rows()).unwrap_or(0);
    let mut values = Vec::with_capacity(rows * width);
    let iter = reader.get_row_iter(Some(projection)).map_err(|e| err(e.to_string()))?;
    for (t, row) in iter.enumerate() {
        let row = row.map_err(|e| err(format!("row {t}: {e}")))?;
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
/// Each list column must have the same length in every row (its dim); null values are errors, as
/// LeRobot never writes them. Errors name the file, the column and the row.
pub fn read_lerobot_columns(path: impl AsRef<Path>) -> Result<LeRobotColumns, HumanoidError> {
    let path = path.as_ref();
    let err = |reason: String| HumanoidError::Parquet { path: path.to_path_buf(), reason };
    let file = File::open(path).map_err(|source| HumanoidError::Io { path: path.to_path_buf(), source })?;
    let reader = SerializedFileReader::new(file).map_err(|e| err(e.to_string()))?;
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
        Type::group_type_builder(schema.name()).with_fields(decoded).build().map_err(|e| err(e.to_string()))?;
    let iter = reader.get_row_iter(Some(projection)).map_err(|e| err(e.to_string()))?;
    for (t, row) in iter.enumerate() {
        let row = row.map_err(|e| err(format!("row {t}: {e}")))?;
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
                            Field::Float(v) => values.push(*v),
                            other => return Err(bad(&format!("value {k} is {other}, not a float32"))),
                        }
                    }
                }
                (Some(ColumnKind::Float), Field::Float(v)) => {
                    out.float32.entry(name.clone()).or_insert((1, Vec::new())).1.push(*v)
                }
                (Some(ColumnKind::Int64), Field::Long(v)) => out.int64.entry(name.clone()).or_default().push(*v),
                (_, other) => return Err(bad(other)),
            }
        }
    }
    Ok(out)
}
