//! Reading a LeRobot v2.1 dataset's `meta/info.json` and listing the episodes on disk.
//!
//! The state names in `info.json` come in three shapes across LeRobot datasets: a flat list
//! `["a", "b"]`, a nested list `[["a", "b"]]` (the G1 sample), or a dict `{"motors": ["a", "b"]}`;
//! all three are read, as `info.json` spells them (mapping them onto a robot's joints is the
//! robot crate's business).

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::{LerobotReadError, TemplateError};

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
    pub fn episode_path(&self, episode: usize) -> Result<PathBuf, LerobotReadError> {
        let chunk = episode / self.chunks_size;
        let rel = fill_template(&self.data_path, chunk, episode)
            .map_err(|source| LerobotReadError::Template { path: info_path(&self.root), source })?;
        Ok(self.root.join(rel))
    }
}

/// `meta/info.json` of the dataset at `root`.
fn info_path(root: &Path) -> PathBuf {
    root.join("meta").join("info.json")
}

/// Reads `root/meta/info.json`: fps, the state names (flat, nested or dict form), the data path
/// template and chunk size. Errors name the file and the field.
pub fn read_lerobot_info(root: impl AsRef<Path>) -> Result<LeRobotInfo, LerobotReadError> {
    let root = root.as_ref();
    let path = info_path(root);
    let meta = |reason: String| LerobotReadError::Metadata { path: path.clone(), reason };
    let text = fs::read_to_string(&path).map_err(|source| LerobotReadError::Io { path: path.clone(), source })?;
    let json: Value =
        serde_json::from_str(&text).map_err(|source| LerobotReadError::InfoJson { path: path.clone(), source })?;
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
fn fill_template(template: &str, chunk: usize, episode: usize) -> Result<String, TemplateError> {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close =
            rest[open..].find('}').ok_or_else(|| TemplateError::Unclosed { template: template.to_owned() })? + open;
        let spec = &rest[open + 1..close];
        let (name, format) = spec.split_once(':').unwrap_or((spec, ""));
        let value = match name {
            "episode_chunk" => chunk,
            "episode_index" => episode,
            _ => {
                return Err(TemplateError::UnknownPlaceholder { spec: spec.to_owned(), template: template.to_owned() })
            }
        };
        let width = match format {
            "" | "d" => 0,
            f => f
                .strip_prefix('0')
                .and_then(|w| w.strip_suffix('d'))
                .and_then(|w| w.parse::<usize>().ok())
                .ok_or_else(|| TemplateError::UnsupportedFormat {
                    spec: spec.to_owned(),
                    template: template.to_owned(),
                })?,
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
pub fn list_lerobot_episodes(root: impl AsRef<Path>) -> Result<Vec<usize>, LerobotReadError> {
    let root = root.as_ref();
    let info = read_lerobot_info(root)?;
    let data = root.join("data");
    let io_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| LerobotReadError::Io { path, source }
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

