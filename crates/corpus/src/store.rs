//! The on-disk corpus: versioned, self-describing, written atomically, memory-mapped for reading,
//! readable from Python with nothing but `json` and `safetensors` (or numpy).
//!
//! Layout of a corpus directory (format version [`FORMAT_VERSION`]):
//!
//! ```text
//! meta/info.json                  format_version, fps, pose_dim, joint_names, dtype, shard list
//!                                 (frames, bytes, sha256), totals, split/subset rules, the
//!                                 builder's metadata. Written last: its presence marks a whole corpus.
//! frames/shard-00000.safetensors  tensors poses (N,63), root_orient (N,3), trans (N,3), float32
//! frames/shard-00001.safetensors  little-endian, C order: the frames of consecutive sequences
//! ...                             (sorted by id), a sequence never split across shards.
//! index.jsonl                     one JSON object per sequence ([`SequenceEntry`]), sorted by id:
//!                                 its frames are rows offset..offset+frames of shard `shard`.
//! stats.json                      [`NormStats`] of the 63-D poses over train frames only.
//! ```
//!
//! Python, without this crate:
//!
//! ```text
//! from safetensors.numpy import load_file
//! rows = [json.loads(l) for l in open(d + "/index.jsonl")]
//! shard = load_file(d + "/frames/shard-%05d.safetensors" % rows[0]["shard"])
//! poses = shard["poses"][rows[0]["offset"] : rows[0]["offset"] + rows[0]["frames"]]   # (T, 63)
//! ```

use crate::split::{assign_subsets, split_of, Split, HELDOUT_FRACTION, SUBSET_PERCENTS};
use crate::stats::{NormStats, RunningStats, QUANTILE_BINS, QUANTILE_HI, QUANTILE_LO, QUANTILE_RESOLUTION};
use memmap2::Mmap;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, Metadata, SafeTensorError, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use wbwam_motion::skeleton::{JOINT_NAMES, POSE_DIM};
use wbwam_motion::{CanonicalMotion, CANONICAL_FPS};

/// Version of the on-disk layout; [`Corpus::open`] refuses any other.
pub const FORMAT_VERSION: u32 = 1;
/// Default shard size target: bytes of `poses` per shard (64 MiB ~ 266k frames ~ 2.5 hours).
/// A shard is closed before the sequence that would push it past the target; a longer sequence
/// gets a shard of its own.
pub const SHARD_TARGET_BYTES: u64 = 64 << 20;
/// Path of the info file, relative to the corpus directory.
pub const INFO_FILE: &str = "meta/info.json";
/// Path of the sequence index, relative to the corpus directory.
pub const INDEX_FILE: &str = "index.jsonl";
/// Path of the normalization statistics, relative to the corpus directory.
pub const STATS_FILE: &str = "stats.json";
/// Directory of the frame shards, relative to the corpus directory.
pub const FRAMES_DIR: &str = "frames";

/// Bytes of one f32.
const F32_BYTES: usize = 4;

/// Errors of writing, reading and merging corpora. Every variant names the file or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file system operation failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A JSON file did not parse or did not match the expected structure.
    #[error("bad JSON in {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// A line of `index.jsonl` did not parse.
    #[error("bad JSON in {path} line {line}: {source}")]
    JsonLine {
        /// The index file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// A shard is not a valid safetensors file (or could not be serialised).
    #[error("safetensors error on {path}: {source}")]
    SafeTensors {
        /// The shard.
        path: PathBuf,
        /// The safetensors crate's error.
        source: SafeTensorError,
    },
    /// The directory has no `meta/info.json`.
    #[error("{path} is not a corpus or an interrupted build: it has no meta/info.json")]
    NotACorpus {
        /// The directory.
        path: PathBuf,
    },
    /// `write_corpus` will not replace a directory that is neither empty nor a corpus.
    #[error("refusing to replace {path}: it exists, is not empty and has no meta/info.json")]
    RefuseOverwrite {
        /// The output directory.
        path: PathBuf,
    },
    /// The output path has no final component to name the temporary siblings after.
    #[error("bad output directory {path}: it must end in a directory name")]
    BadDir {
        /// The path given.
        path: PathBuf,
    },
    /// `meta/info.json` declares another format version.
    #[error("{path}: format_version {found:?}, this reader supports {expected}")]
    UnsupportedVersion {
        /// The info file.
        path: PathBuf,
        /// Version in the file (`None` if missing or not an integer).
        found: Option<u64>,
        /// [`FORMAT_VERSION`].
        expected: u32,
    },
    /// A file parsed but disagrees with the layout or with another file.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong, with the values.
        reason: String,
    },
    /// A tensor's data is not 4-byte aligned in the map, so it cannot be viewed as f32.
    #[error("{path}: tensor {tensor} starts at byte {offset}, not 4-byte aligned")]
    Misaligned {
        /// The shard.
        path: PathBuf,
        /// Tensor name.
        tensor: String,
        /// Byte offset of its data in the file.
        offset: usize,
    },
    /// Shards are little-endian f32; zero-copy views need a little-endian target.
    #[error("the corpus reader needs a little-endian target")]
    BigEndian,
    /// A shard's bytes do not match the SHA-256 recorded in `meta/info.json`.
    #[error("{path}: sha256 {found}, info.json records {expected}")]
    Checksum {
        /// The shard.
        path: PathBuf,
        /// Digest of the file.
        found: String,
        /// Digest in info.json.
        expected: String,
    },
    /// Two records share an id.
    #[error("duplicate sequence id {id:?}")]
    DuplicateId {
        /// The id.
        id: String,
    },
    /// A record's arrays disagree in length.
    #[error("sequence {id:?}: {array} has {len} floats, expected {expected}")]
    BadShape {
        /// Sequence id.
        id: String,
        /// `poses`, `root_orient` or `trans`.
        array: &'static str,
        /// Its length.
        len: usize,
        /// The length it should have.
        expected: usize,
    },
    /// A record has no frames.
    #[error("sequence {id:?} has no frames")]
    EmptySequence {
        /// Sequence id.
        id: String,
    },
    /// A record is not at the canonical frame rate.
    #[error("sequence {id:?} is at {fps} fps, the corpus stores {CANONICAL_FPS} fps")]
    WrongFps {
        /// Sequence id.
        id: String,
        /// Its rate.
        fps: f64,
    },
    /// A record holds a NaN or infinity.
    #[error("sequence {id:?}: {array}[{index}] = {value} is not finite")]
    NonFinite {
        /// Sequence id.
        id: String,
        /// `poses`, `root_orient` or `trans`.
        array: &'static str,
        /// Flat index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A record's sampling weight is negative or not finite.
    #[error("sequence {id:?}: weight {weight} must be finite and >= 0")]
    BadWeight {
        /// Sequence id.
        id: String,
        /// The weight.
        weight: f64,
    },
    /// Write options out of range.
    #[error("bad write options: {reason}")]
    BadOptions {
        /// What is wrong, with the value.
        reason: String,
    },
    /// Parts given to `merge_corpora` cannot be merged.
    #[error("cannot merge {path}: {reason}")]
    Merge {
        /// The part at fault.
        path: PathBuf,
        /// Why, with the values.
        reason: String,
    },
}

/// Shorthand for an I/O error on `path`.
fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io { path: path.to_path_buf(), source }
}

/// One sequence to store.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceRecord {
    /// Unique id within the corpus; records are stored sorted by it.
    pub id: String,
    /// Source name from the config.
    pub source: String,
    /// Path of the input file, relative as given.
    pub file: String,
    /// Capture id: copies of one capture share it (the same CMU subject_trial in several rigs);
    /// the split and the subsets are decided per capture.
    pub capture: String,
    /// Text descriptions (may be empty).
    pub texts: Vec<String>,
    /// Per-source sampling weight (finite, >= 0).
    pub weight: f64,
    /// The frames, at [`CANONICAL_FPS`].
    pub motion: CanonicalMotion,
}

/// Free-form metadata from the builder, stored verbatim in `meta/info.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CorpusMeta {
    /// Per-source config and counts: an object of source name -> object. [`merge_corpora`] sums
    /// the top-level numeric fields of each source's object (counts) and keeps every other field
    /// (strings, arrays, nested objects such as a config block) from the first part.
    pub sources: serde_json::Value,
    /// Rejected input files with reason and value: an array. Stored sorted by each element's JSON
    /// text, so the order in which builders found them does not matter.
    pub rejections: serde_json::Value,
    /// Build information (config path etc.), kept from the first part by [`merge_corpora`].
    pub build: serde_json::Value,
}

/// Settings of a write beyond the records; [`write_corpus`] uses the defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct WriteOptions {
    /// Fraction of captures held out, in [0, 1] (default [`HELDOUT_FRACTION`]).
    pub heldout_fraction: f64,
    /// Nested subsets in percent of the training hours (default [`SUBSET_PERCENTS`]).
    pub subset_percents: Vec<u32>,
    /// Bytes of poses per shard to aim for, > 0 (default [`SHARD_TARGET_BYTES`]).
    pub shard_target_bytes: u64,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            heldout_fraction: HELDOUT_FRACTION,
            subset_percents: SUBSET_PERCENTS.to_vec(),
            shard_target_bytes: SHARD_TARGET_BYTES,
        }
    }
}

/// Sequence, frame and hour counts. Hours are derived from frames at 30 fps.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    /// Number of sequences.
    pub sequences: usize,
    /// Number of frames.
    pub frames: usize,
    /// Duration in hours.
    pub hours: f64,
}

impl Totals {
    fn add(&mut self, frames: usize) {
        self.sequences += 1;
        self.frames += frames;
        self.hours = hours_of(self.frames);
    }
}

/// Totals of one source, per split side.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SourceSummary {
    /// Training sequences of the source.
    pub train: Totals,
    /// Held-out sequences of the source.
    pub heldout: Totals,
}

/// What a corpus holds: totals, per split side and per source (also stored in `meta/info.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CorpusSummary {
    /// All sequences.
    pub sequences: usize,
    /// All frames.
    pub frames: usize,
    /// All hours.
    pub hours: f64,
    /// The training side.
    pub train: Totals,
    /// The held-out side.
    pub heldout: Totals,
    /// Per source name.
    pub sources: BTreeMap<String, SourceSummary>,
}

/// One shard in `meta/info.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// Path relative to the corpus directory, e.g. `frames/shard-00000.safetensors`.
    pub file: String,
    /// Sequences stored in it.
    pub sequences: usize,
    /// Frames (rows of each tensor).
    pub frames: usize,
    /// File size in bytes.
    pub bytes: u64,
    /// SHA-256 of the file, lowercase hex.
    pub sha256: String,
}

/// One nested scale subset in `meta/info.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubsetInfo {
    /// Percent of the training hours aimed for.
    pub percent: u32,
    /// Captures in it.
    pub captures: usize,
    /// Sequences in it.
    pub sequences: usize,
    /// Frames in it.
    pub frames: usize,
    /// Hours in it.
    pub hours: f64,
    /// Its hours over all training hours (>= percent/100 up to one capture's hours).
    pub fraction_of_train_hours: f64,
}

/// Contents of `meta/info.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorpusInfo {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A short description of the layout for readers without this crate.
    pub layout: String,
    /// Frames per second of every sequence (30).
    pub fps: f64,
    /// Floats per frame of `poses` (63).
    pub pose_dim: usize,
    /// Names of the 21 joints of the 63-D, in order (joint k is floats 3k..3k+3).
    pub joint_names: Vec<String>,
    /// Element type of every tensor: `"float32"` (little-endian).
    pub dtype: String,
    /// Number of sequences.
    pub sequences: usize,
    /// Number of frames.
    pub frames: usize,
    /// Total hours.
    pub hours: f64,
    /// Shard size target the corpus was written with (bytes of poses).
    pub shard_target_bytes: u64,
    /// The shards, in index order.
    pub shards: Vec<ShardInfo>,
    /// Fraction of captures held out.
    pub heldout_fraction: f64,
    /// How the split is decided.
    pub split_rule: String,
    /// Percents of the nested subsets.
    pub subset_percents: Vec<u32>,
    /// How the subsets are built.
    pub subset_rule: String,
    /// The subsets as built.
    pub subsets: Vec<SubsetInfo>,
    /// How `stats.json` is computed.
    pub stats_rule: String,
    /// Totals per split side and source.
    pub summary: CorpusSummary,
    /// [`CorpusMeta::sources`].
    pub sources: serde_json::Value,
    /// [`CorpusMeta::rejections`], sorted.
    pub rejections: serde_json::Value,
    /// [`CorpusMeta::build`].
    pub build: serde_json::Value,
}

/// One row of `index.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceEntry {
    /// Unique id.
    pub id: String,
    /// Source name.
    pub source: String,
    /// Input file, relative as given to the builder.
    pub file: String,
    /// Capture id.
    pub capture: String,
    /// Number of frames T.
    pub frames: usize,
    /// Frames per second (30).
    pub fps: f64,
    /// Duration, T / fps.
    pub seconds: f64,
    /// Text descriptions.
    pub texts: Vec<String>,
    /// Per-source sampling weight.
    pub weight: f64,
    /// Side of the held-out split.
    pub split: Split,
    /// Percents of the nested subsets containing it, ascending; empty when held out.
    pub subsets: Vec<u32>,
    /// Index of its shard in `meta/info.json`'s list (`frames/shard-{shard:05}.safetensors`).
    pub shard: usize,
    /// Row of its first frame in the shard's tensors.
    pub offset: usize,
}

/// Contents of `stats.json`: the rule and resolution beside the numbers.
#[derive(Serialize, Deserialize)]
struct StatsFile {
    over: String,
    quantile_bins: usize,
    quantile_range: [f64; 2],
    quantile_resolution_rad: f64,
    #[serde(flatten)]
    stats: NormStats,
}

/// Hours of `frames` frames at the canonical rate.
fn hours_of(frames: usize) -> f64 {
    frames as f64 / (CANONICAL_FPS * 3600.0)
}

/// Write `records` as a corpus at `dir` with the default [`WriteOptions`].
/// See [`write_corpus_with`].
pub fn write_corpus(dir: &Path, records: Vec<SequenceRecord>, meta: CorpusMeta) -> Result<CorpusSummary, StoreError> {
    write_corpus_with(dir, records, meta, &WriteOptions::default())
}

/// Write `records` as a corpus at `dir`, deterministically and atomically.
///
/// Records are sorted by id first (ids must be unique), so the same records in any order give
/// byte-identical files. Each record is checked: frames at 30 fps, consistent array lengths,
/// at least one frame, finite values, finite non-negative weight.
///
/// Everything is written into the sibling `<dir>.partial-<pid>` (stale `<dir>.partial-*` are removed
/// first), fsynced, `meta/info.json` last; then an existing `dir` is renamed to `<dir>.old-<pid>`,
/// the new one renamed into place and the old one deleted. A reader therefore sees the old corpus,
/// the new one, or (after a crash in between) no `dir` at all, never a partial one. An existing
/// `dir` is only replaced if it is empty or a corpus (has `meta/info.json`).
pub fn write_corpus_with(
    dir: &Path,
    mut records: Vec<SequenceRecord>,
    meta: CorpusMeta,
    options: &WriteOptions,
) -> Result<CorpusSummary, StoreError> {
    check_options(options)?;
    for r in &records {
        check_record(r)?;
    }
    records.sort_by(|a, b| a.id.cmp(&b.id));
    if let Some(w) = records.windows(2).find(|w| w[0].id == w[1].id) {
        return Err(StoreError::DuplicateId { id: w[0].id.clone() });
    }
    let (parent, name) = split_dir(dir)?;
    check_replaceable(dir)?;

    let entries = plan_entries(&records, options);
    let summary = summarize(&entries);
    let subsets = subset_infos(&entries, options, summary.train.hours);

    fs::create_dir_all(&parent).map_err(io_err(&parent))?;
    remove_siblings(&parent, &format!("{name}.partial-"))?;
    let tmp = parent.join(format!("{name}.partial-{}", std::process::id()));
    let guard = PartialDir { path: tmp.clone(), armed: true };
    for sub in ["meta", FRAMES_DIR] {
        let p = tmp.join(sub);
        fs::create_dir_all(&p).map_err(io_err(&p))?;
    }

    let (stats, shards) = rayon::join(
        || {
            let mut rs = RunningStats::new(POSE_DIM);
            for (r, e) in records.iter().zip(&entries) {
                if e.split == Split::Train {
                    rs.push(&r.motion.poses);
                }
            }
            rs.finish()
        },
        || write_shards(&tmp, &records, &entries),
    );
    let shards = shards?;

    let mut index = String::new();
    for e in &entries {
        let line =
            serde_json::to_string(e).map_err(|source| StoreError::Json { path: tmp.join(INDEX_FILE), source })?;
        index.push_str(&line);
        index.push('\n');
    }
    write_synced(&tmp.join(INDEX_FILE), index.as_bytes())?;

    let stats_file = StatsFile {
        over: "train frames of poses (63-D), population std; add an eps before dividing by std".into(),
        quantile_bins: QUANTILE_BINS,
        quantile_range: [QUANTILE_LO, QUANTILE_HI],
        quantile_resolution_rad: QUANTILE_RESOLUTION,
        stats,
    };
    write_json(&tmp.join(STATS_FILE), &stats_file)?;

    let mut rejections = meta.rejections;
    if let serde_json::Value::Array(items) = &mut rejections {
        items.sort_by_cached_key(|v| v.to_string());
    }
    let info = CorpusInfo {
        format_version: FORMAT_VERSION,
        layout: "frames/shard-NNNNN.safetensors hold float32 little-endian C-order tensors poses (N,63), \
                 root_orient (N,3) axis-angle and trans (N,3) meters; row k of index.jsonl is rows \
                 offset..offset+frames of shard `shard`; stats.json summarises poses over train frames"
            .into(),
        fps: CANONICAL_FPS,
        pose_dim: POSE_DIM,
        joint_names: JOINT_NAMES[1..].iter().map(|s| s.to_string()).collect(),
        dtype: "float32".into(),
        sequences: summary.sequences,
        frames: summary.frames,
        hours: summary.hours,
        shard_target_bytes: options.shard_target_bytes,
        shards,
        heldout_fraction: options.heldout_fraction,
        split_rule: "heldout iff int.from_bytes(sha256(capture)[:8], 'big') / 2**64 < heldout_fraction".into(),
        subset_percents: subsets.iter().map(|s| s.percent).collect(),
        subset_rule: "train captures ordered by sha256('subset:' + capture)[:8] big-endian; subset p takes \
                      captures in that order while the hours taken before are below p% of the train hours \
                      (the crossing capture included); nested, whole captures"
            .into(),
        subsets,
        stats_rule: format!(
            "Welford mean/std over train frames; q01/q99 numpy-linear from a {QUANTILE_BINS}-bin histogram \
             over [-pi, pi], resolution {QUANTILE_RESOLUTION:.3e} rad"
        ),
        summary: summary.clone(),
        sources: meta.sources,
        rejections,
        build: meta.build,
    };
    write_json(&tmp.join(INFO_FILE), &info)?;
    for sub in [FRAMES_DIR, "meta", ""] {
        sync_dir(&tmp.join(sub))?;
    }

    install(&tmp, dir, &parent, &name)?;
    guard.disarm();
    Ok(summary)
}

/// Removes the temporary directory of a failed write when dropped.
struct PartialDir {
    path: PathBuf,
    armed: bool,
}

impl PartialDir {
    /// The write succeeded: the directory was renamed into place, nothing to remove.
    fn disarm(mut self) {
        self.armed = false;
    }
}

impl Drop for PartialDir {
    fn drop(&mut self) {
        if self.armed {
            // Best effort on an error path; a leftover is removed by the next write anyway.
            let _ = fs::remove_dir_all(&self.path);
        }
    }
}

fn check_options(o: &WriteOptions) -> Result<(), StoreError> {
    if !(0.0..=1.0).contains(&o.heldout_fraction) {
        return Err(StoreError::BadOptions {
            reason: format!("heldout_fraction {} not in [0, 1]", o.heldout_fraction),
        });
    }
    if o.shard_target_bytes == 0 {
        return Err(StoreError::BadOptions { reason: "shard_target_bytes is 0".into() });
    }
    Ok(())
}

fn check_record(r: &SequenceRecord) -> Result<(), StoreError> {
    let m = &r.motion;
    if (m.fps - CANONICAL_FPS).abs() > 1e-9 {
        return Err(StoreError::WrongFps { id: r.id.clone(), fps: m.fps });
    }
    let t = m.poses.len() / POSE_DIM;
    let shapes = [
        ("poses", m.poses.len(), t * POSE_DIM),
        ("root_orient", m.root_orient.len(), t * 3),
        ("trans", m.trans.len(), t * 3),
    ];
    for (array, len, expected) in shapes {
        if len != expected {
            return Err(StoreError::BadShape { id: r.id.clone(), array, len, expected });
        }
    }
    if t == 0 {
        return Err(StoreError::EmptySequence { id: r.id.clone() });
    }
    for (array, v) in [("poses", &m.poses), ("root_orient", &m.root_orient), ("trans", &m.trans)] {
        if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(StoreError::NonFinite { id: r.id.clone(), array, index, value });
        }
    }
    if !r.weight.is_finite() || r.weight < 0.0 {
        return Err(StoreError::BadWeight { id: r.id.clone(), weight: r.weight });
    }
    Ok(())
}

/// Parent directory and final name of `dir`.
fn split_dir(dir: &Path) -> Result<(PathBuf, String), StoreError> {
    let name =
        dir.file_name().and_then(|n| n.to_str()).ok_or_else(|| StoreError::BadDir { path: dir.to_path_buf() })?;
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name.to_string()))
}

/// An existing `dir` may be replaced only if it is an empty directory or a corpus.
fn check_replaceable(dir: &Path) -> Result<(), StoreError> {
    let Ok(md) = fs::symlink_metadata(dir) else {
        return Ok(());
    };
    if md.is_dir() {
        if dir.join(INFO_FILE).is_file() {
            return Ok(());
        }
        let mut it = fs::read_dir(dir).map_err(io_err(dir))?;
        if it.next().is_none() {
            return Ok(());
        }
    }
    Err(StoreError::RefuseOverwrite { path: dir.to_path_buf() })
}

/// Remove every entry of `parent` whose name starts with `prefix` (leftovers of earlier writes).
pub fn remove_siblings(parent: &Path, prefix: &str) -> Result<(), StoreError> {
    for entry in fs::read_dir(parent).map_err(io_err(parent))? {
        let entry = entry.map_err(io_err(parent))?;
        if entry.file_name().to_str().is_some_and(|n| n.starts_with(prefix)) {
            let p = entry.path();
            fs::remove_dir_all(&p).map_err(io_err(&p))?;
        }
    }
    Ok(())
}

/// Move the finished folder `tmp` to `dir` (`parent/name`), replacing what was there: the old
/// folder is set aside first and put back if the swap fails. Also used by other stores.
pub fn install(tmp: &Path, dir: &Path, parent: &Path, name: &str) -> Result<(), StoreError> {
    let old = parent.join(format!("{name}.old-{}", std::process::id()));
    let had_old = fs::symlink_metadata(dir).is_ok();
    if had_old {
        if fs::symlink_metadata(&old).is_ok() {
            fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        fs::rename(dir, &old).map_err(io_err(dir))?;
    }
    if let Err(source) = fs::rename(tmp, dir) {
        if had_old {
            // Put the previous corpus back; if that fails too the first error is the one to report.
            let _ = fs::rename(&old, dir);
        }
        return Err(StoreError::Io { path: dir.to_path_buf(), source });
    }
    sync_dir(parent)?;
    // The new corpus is in place; old copies (ours and those of crashed writes) are garbage.
    // Best effort: failing to delete them does not make the write fail, the next write retries.
    let _ = remove_siblings(parent, &format!("{name}.old-"));
    Ok(())
}

/// Assign split, subsets, shard and offset to the sorted records.
fn plan_entries(records: &[SequenceRecord], options: &WriteOptions) -> Vec<SequenceEntry> {
    let splits: Vec<Split> = records.iter().map(|r| split_of(&r.capture, options.heldout_fraction)).collect();
    let train: Vec<(String, f64)> = records
        .iter()
        .zip(&splits)
        .filter(|(_, s)| **s == Split::Train)
        .map(|(r, _)| (r.capture.clone(), hours_of(r.motion.frames())))
        .collect();
    let mut train_subsets = assign_subsets(&train, &options.subset_percents).into_iter();
    let target_frames = (options.shard_target_bytes / (POSE_DIM * F32_BYTES) as u64).max(1) as usize;
    let (mut shard, mut offset) = (0, 0);
    records
        .iter()
        .zip(splits)
        .map(|(r, split)| {
            let frames = r.motion.frames();
            if offset > 0 && offset + frames > target_frames {
                shard += 1;
                offset = 0;
            }
            let subsets = match split {
                Split::Train => train_subsets.next().unwrap_or_default(),
                Split::Heldout => vec![],
            };
            let e = SequenceEntry {
                id: r.id.clone(),
                source: r.source.clone(),
                file: r.file.clone(),
                capture: r.capture.clone(),
                frames,
                fps: CANONICAL_FPS,
                seconds: frames as f64 / CANONICAL_FPS,
                texts: r.texts.clone(),
                weight: r.weight,
                split,
                subsets,
                shard,
                offset,
            };
            offset += frames;
            e
        })
        .collect()
}

fn summarize(entries: &[SequenceEntry]) -> CorpusSummary {
    let mut s = CorpusSummary::default();
    for e in entries {
        let src = s.sources.entry(e.source.clone()).or_default();
        match e.split {
            Split::Train => {
                s.train.add(e.frames);
                src.train.add(e.frames);
            }
            Split::Heldout => {
                s.heldout.add(e.frames);
                src.heldout.add(e.frames);
            }
        }
        s.sequences += 1;
        s.frames += e.frames;
    }
    s.hours = hours_of(s.frames);
    s
}

fn subset_infos(entries: &[SequenceEntry], options: &WriteOptions, train_hours: f64) -> Vec<SubsetInfo> {
    let mut percents = options.subset_percents.clone();
    percents.sort_unstable();
    percents.dedup();
    percents
        .into_iter()
        .map(|percent| {
            let mut t = Totals::default();
            let mut captures = BTreeSet::new();
            for e in entries.iter().filter(|e| e.subsets.contains(&percent)) {
                t.add(e.frames);
                captures.insert(e.capture.as_str());
            }
            let fraction = if train_hours > 0.0 { t.hours / train_hours } else { 0.0 };
            SubsetInfo {
                percent,
                captures: captures.len(),
                sequences: t.sequences,
                frames: t.frames,
                hours: t.hours,
                fraction_of_train_hours: fraction,
            }
        })
        .collect()
}

/// Write every shard (in parallel) and describe them.
fn write_shards(
    tmp: &Path,
    records: &[SequenceRecord],
    entries: &[SequenceEntry],
) -> Result<Vec<ShardInfo>, StoreError> {
    let mut ranges: Vec<std::ops::Range<usize>> = vec![];
    for (i, e) in entries.iter().enumerate() {
        match ranges.last_mut() {
            Some(r) if entries[r.start].shard == e.shard => r.end = i + 1,
            _ => ranges.push(i..i + 1),
        }
    }
    ranges
        .into_par_iter()
        .enumerate()
        .map(|(k, range)| {
            let file = format!("{FRAMES_DIR}/shard-{k:05}.safetensors");
            let path = tmp.join(&file);
            let recs = &records[range];
            let frames: usize = recs.iter().map(|r| r.motion.frames()).sum();
            let le = |f: fn(&CanonicalMotion) -> &[f32]| -> Vec<u8> {
                recs.iter().flat_map(|r| f(&r.motion)).flat_map(|x| x.to_le_bytes()).collect()
            };
            let (poses, root, trans) = (le(|m| &m.poses), le(|m| &m.root_orient), le(|m| &m.trans));
            let st = |source| StoreError::SafeTensors { path: path.clone(), source };
            let tensors = vec![
                ("poses", TensorView::new(Dtype::F32, vec![frames, POSE_DIM], &poses).map_err(st)?),
                ("root_orient", TensorView::new(Dtype::F32, vec![frames, 3], &root).map_err(st)?),
                ("trans", TensorView::new(Dtype::F32, vec![frames, 3], &trans).map_err(st)?),
            ];
            let bytes = safetensors::serialize(tensors, &None).map_err(st)?;
            write_synced(&path, &bytes)?;
            Ok(ShardInfo { file, sequences: recs.len(), frames, bytes: bytes.len() as u64, sha256: sha256_hex(&bytes) })
        })
        .collect()
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Create `path` with `bytes` and fsync it.
fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut f = File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).map_err(io_err(path))?;
    f.sync_all().map_err(io_err(path))
}

/// Pretty JSON with a final newline, fsynced.
fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), StoreError> {
    let mut text =
        serde_json::to_vec_pretty(value).map_err(|source| StoreError::Json { path: path.to_path_buf(), source })?;
    text.push(b'\n');
    write_synced(path, &text)
}

/// fsync a directory so the names in it are durable (a no-op where directories cannot be opened).
fn sync_dir(path: &Path) -> Result<(), StoreError> {
    #[cfg(unix)]
    File::open(path).and_then(|f| f.sync_all()).map_err(io_err(path))?;
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, StoreError> {
    let text = fs::read(path).map_err(io_err(path))?;
    serde_json::from_slice(&text).map_err(|source| StoreError::Json { path: path.to_path_buf(), source })
}

/// Where one tensor lies in a shard's map.
#[derive(Debug)]
struct TensorLoc {
    /// Byte offset of its data in the file.
    start: usize,
    /// Floats per row.
    width: usize,
}

/// A memory-mapped shard.
#[derive(Debug)]
struct ShardMap {
    map: Mmap,
    frames: usize,
    poses: TensorLoc,
    root_orient: TensorLoc,
    trans: TensorLoc,
}

impl ShardMap {
    /// Rows `first..first + n` of `loc` as f32, zero-copy.
    fn rows(&self, loc: &TensorLoc, first: usize, n: usize) -> &[f32] {
        let a = loc.start + first * loc.width * F32_BYTES;
        let bytes = &self.map[a..a + n * loc.width * F32_BYTES];
        // SAFETY: `open` checked that the target is little-endian (the file's byte order), that
        // `loc.start` is 4-byte aligned in the map and that the tensor covers `self.frames` rows of
        // `loc.width` f32, and entries were checked to lie within those rows; `bytes` is in bounds
        // (slice indexing above), its address is aligned (start aligned, row sizes multiples of 4),
        // every bit pattern is a valid f32, and the slice borrows `self.map`, which lives as long.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<f32>(), n * loc.width) }
    }
}

/// An opened corpus: info, index and stats in memory, shards memory-mapped.
///
/// The shard files must not be modified while a `Corpus` maps them (the usual mmap contract);
/// [`write_corpus`] never modifies files in place, it writes a new directory and renames it, so an
/// open `Corpus` keeps reading the version it opened.
#[derive(Debug)]
pub struct Corpus {
    dir: PathBuf,
    info: CorpusInfo,
    entries: Vec<SequenceEntry>,
    stats: NormStats,
    shards: Vec<ShardMap>,
}

impl Corpus {
    /// Open the corpus at `dir`. Refuses a directory without `meta/info.json` (not a corpus, or an
    /// interrupted build), another format version, and files inconsistent with each other.
    pub fn open(dir: &Path) -> Result<Corpus, StoreError> {
        if cfg!(target_endian = "big") {
            return Err(StoreError::BigEndian);
        }
        let info_path = dir.join(INFO_FILE);
        if !info_path.is_file() {
            return Err(StoreError::NotACorpus { path: dir.to_path_buf() });
        }
        let raw: serde_json::Value = read_json(&info_path)?;
        let found = raw.get("format_version").and_then(|v| v.as_u64());
        if found != Some(FORMAT_VERSION as u64) {
            return Err(StoreError::UnsupportedVersion { path: info_path, found, expected: FORMAT_VERSION });
        }
        let info: CorpusInfo =
            serde_json::from_value(raw).map_err(|source| StoreError::Json { path: info_path.clone(), source })?;
        let invalid = |path: &Path, reason: String| StoreError::Invalid { path: path.to_path_buf(), reason };
        if info.pose_dim != POSE_DIM || info.fps != CANONICAL_FPS || info.dtype != "float32" {
            return Err(invalid(
                &info_path,
                format!(
                    "pose_dim {}, fps {}, dtype {:?}; expected {POSE_DIM}, {CANONICAL_FPS}, \"float32\"",
                    info.pose_dim, info.fps, info.dtype
                ),
            ));
        }

        let index_path = dir.join(INDEX_FILE);
        let text = fs::read_to_string(&index_path).map_err(io_err(&index_path))?;
        let entries = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                serde_json::from_str(l).map_err(|source| StoreError::JsonLine {
                    path: index_path.clone(),
                    line: i + 1,
                    source,
                })
            })
            .collect::<Result<Vec<SequenceEntry>, _>>()?;
        if entries.len() != info.sequences {
            return Err(invalid(
                &index_path,
                format!("{} rows, info.json says {} sequences", entries.len(), info.sequences),
            ));
        }

        let stats_path = dir.join(STATS_FILE);
        let stats = read_json::<StatsFile>(&stats_path)?.stats;
        let dims = [&stats.mean, &stats.std, &stats.q01, &stats.q99, &stats.min, &stats.max];
        if dims.iter().any(|v| v.len() != POSE_DIM) {
            return Err(invalid(&stats_path, format!("vectors must have {POSE_DIM} entries")));
        }

        let shards = info.shards.iter().map(|s| map_shard(&dir.join(&s.file), s)).collect::<Result<Vec<_>, _>>()?;
        for (i, e) in entries.iter().enumerate() {
            let ok = e.fps == CANONICAL_FPS && shards.get(e.shard).is_some_and(|s| e.offset + e.frames <= s.frames);
            if !ok {
                return Err(invalid(
                    &index_path,
                    format!(
                        "row {} ({:?}): shard {} offset {} frames {} fps {} out of range",
                        i + 1,
                        e.id,
                        e.shard,
                        e.offset,
                        e.frames,
                        e.fps
                    ),
                ));
            }
        }
        Ok(Corpus { dir: dir.to_path_buf(), info, entries, stats, shards })
    }

    /// The directory it was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Contents of `meta/info.json`.
    pub fn info(&self) -> &CorpusInfo {
        &self.info
    }

    /// The index rows, sorted by id; sequence `i` below means `sequences()[i]`.
    pub fn sequences(&self) -> &[SequenceEntry] {
        &self.entries
    }

    /// Normalization statistics of the 63-D poses over train frames.
    pub fn stats(&self) -> &NormStats {
        &self.stats
    }

    /// (T, 63) poses of sequence `i`, radians, zero-copy from the map.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn poses(&self, i: usize) -> &[f32] {
        let e = &self.entries[i];
        let s = &self.shards[e.shard];
        s.rows(&s.poses, e.offset, e.frames)
    }

    /// (T, 3) root orientation (axis-angle, canonical world) of sequence `i`, zero-copy.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn root_orient(&self, i: usize) -> &[f32] {
        let e = &self.entries[i];
        let s = &self.shards[e.shard];
        s.rows(&s.root_orient, e.offset, e.frames)
    }

    /// (T, 3) root translation (meters, canonical world) of sequence `i`, zero-copy.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn trans(&self, i: usize) -> &[f32] {
        let e = &self.entries[i];
        let s = &self.shards[e.shard];
        s.rows(&s.trans, e.offset, e.frames)
    }

    /// Sequence `i` copied out as a record (what was written for it).
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn record(&self, i: usize) -> SequenceRecord {
        let e = &self.entries[i];
        SequenceRecord {
            id: e.id.clone(),
            source: e.source.clone(),
            file: e.file.clone(),
            capture: e.capture.clone(),
            texts: e.texts.clone(),
            weight: e.weight,
            motion: CanonicalMotion {
                fps: e.fps,
                poses: self.poses(i).to_vec(),
                root_orient: self.root_orient(i).to_vec(),
                trans: self.trans(i).to_vec(),
            },
        }
    }

    /// Indices of the sequences in the `percent` subset (train only), ascending. A percent not
    /// among `info().subset_percents` gives an empty list.
    pub fn subset(&self, percent: u32) -> Vec<usize> {
        (0..self.entries.len()).filter(|&i| self.entries[i].subsets.contains(&percent)).collect()
    }

    /// Indices of the sequences on one side of the split, ascending.
    pub fn split_indices(&self, split: Split) -> Vec<usize> {
        (0..self.entries.len()).filter(|&i| self.entries[i].split == split).collect()
    }

    /// Recompute every shard's SHA-256 and compare with `meta/info.json` (reads all frames).
    pub fn verify_checksums(&self) -> Result<(), StoreError> {
        for (s, m) in self.info.shards.iter().zip(&self.shards) {
            let found = sha256_hex(&m.map);
            if found != s.sha256 {
                return Err(StoreError::Checksum { path: self.dir.join(&s.file), found, expected: s.sha256.clone() });
            }
        }
        Ok(())
    }
}

/// Map one shard and locate its three tensors.
fn map_shard(path: &Path, s: &ShardInfo) -> Result<ShardMap, StoreError> {
    let file = File::open(path).map_err(io_err(path))?;
    let len = file.metadata().map_err(io_err(path))?.len();
    if len != s.bytes {
        return Err(StoreError::Invalid {
            path: path.to_path_buf(),
            reason: format!("{len} bytes, info.json says {}", s.bytes),
        });
    }
    // SAFETY: the map is read-only and the corpus contract (see `Corpus`) is that shard files are
    // never modified in place while mapped.
    let map = unsafe { Mmap::map(&file) }.map_err(io_err(path))?;
    let (header_len, meta) = SafeTensors::read_metadata(&map)
        .map_err(|source| StoreError::SafeTensors { path: path.to_path_buf(), source })?;
    let data_start = 8 + header_len;
    let locate = |name: &str, width: usize| -> Result<TensorLoc, StoreError> {
        locate(&map, &meta, data_start, path, name, width, s.frames)
    };
    let (poses, root_orient, trans) = (locate("poses", POSE_DIM)?, locate("root_orient", 3)?, locate("trans", 3)?);
    Ok(ShardMap { map, frames: s.frames, poses, root_orient, trans })
}

/// Find tensor `name` of shape (rows, width) f32 and check its alignment in the map.
fn locate(
    map: &Mmap,
    meta: &Metadata,
    data_start: usize,
    path: &Path,
    name: &str,
    width: usize,
    rows: usize,
) -> Result<TensorLoc, StoreError> {
    let t = meta
        .info(name)
        .ok_or_else(|| StoreError::Invalid { path: path.to_path_buf(), reason: format!("no tensor {name:?}") })?;
    if t.dtype != Dtype::F32 || t.shape != [rows, width] {
        return Err(StoreError::Invalid {
            path: path.to_path_buf(),
            reason: format!("tensor {name:?} is {:?} {:?}, expected F32 [{rows}, {width}]", t.dtype, t.shape),
        });
    }
    let start = data_start + t.data_offsets.0;
    if !map.as_ptr().wrapping_add(start).cast::<f32>().is_aligned() {
        return Err(StoreError::Misaligned { path: path.to_path_buf(), tensor: name.to_string(), offset: start });
    }
    Ok(TensorLoc { start, width })
}

/// Merge corpora written by [`write_corpus`] from disjoint sets of records into one at `out`,
/// equal to a single write of all their records: same index, stats and frame bytes.
///
/// Holds all frames in memory. The parts must agree on their write options (held-out fraction,
/// subset percents, shard target), which the merged corpus keeps. Metadata: `rejections` arrays are
/// concatenated; `sources` objects are merged per source name, summing top-level numeric fields
/// (integers stay integers) and keeping every other field from the first part that has the source;
/// `build` is kept from the first part.
pub fn merge_corpora(parts: &[PathBuf], out: &Path) -> Result<CorpusSummary, StoreError> {
    let (first, rest) = parts
        .split_first()
        .ok_or_else(|| StoreError::Merge { path: out.to_path_buf(), reason: "no parts given".into() })?;
    let c0 = Corpus::open(first)?;
    let i0 = c0.info();
    let options = WriteOptions {
        heldout_fraction: i0.heldout_fraction,
        subset_percents: i0.subset_percents.clone(),
        shard_target_bytes: i0.shard_target_bytes,
    };
    let mut meta =
        CorpusMeta { sources: i0.sources.clone(), rejections: i0.rejections.clone(), build: i0.build.clone() };
    let mut records: Vec<SequenceRecord> = (0..c0.sequences().len()).map(|i| c0.record(i)).collect();
    drop(c0);
    for part in rest {
        let c = Corpus::open(part)?;
        let info = c.info();
        let theirs = (info.heldout_fraction, &info.subset_percents, info.shard_target_bytes);
        if theirs != (options.heldout_fraction, &options.subset_percents, options.shard_target_bytes) {
            return Err(StoreError::Merge {
                path: part.clone(),
                reason: format!(
                    "options (heldout_fraction, subset_percents, shard_target_bytes) {theirs:?} differ from {first:?}'s ({}, {:?}, {})",
                    options.heldout_fraction, options.subset_percents, options.shard_target_bytes
                ),
            });
        }
        merge_sources(&mut meta.sources, &info.sources)
            .map_err(|reason| StoreError::Merge { path: part.clone(), reason })?;
        merge_rejections(&mut meta.rejections, &info.rejections)
            .map_err(|reason| StoreError::Merge { path: part.clone(), reason })?;
        records.extend((0..c.sequences().len()).map(|i| c.record(i)));
    }
    write_corpus_with(out, records, meta, &options)
}

/// Fold `other`'s per-source object into `acc` (see [`merge_corpora`]).
fn merge_sources(acc: &mut serde_json::Value, other: &serde_json::Value) -> Result<(), String> {
    use serde_json::Value;
    match (acc, other) {
        (_, Value::Null) => Ok(()),
        (acc @ Value::Null, other) => {
            *acc = other.clone();
            Ok(())
        }
        (Value::Object(acc), Value::Object(other)) => {
            for (name, theirs) in other {
                let Some(mine) = acc.get_mut(name) else {
                    acc.insert(name.clone(), theirs.clone());
                    continue;
                };
                let (Value::Object(mine), Value::Object(theirs)) = (mine, theirs) else {
                    return Err(format!("sources[{name:?}] is not an object in both parts"));
                };
                for (field, v) in theirs {
                    match (mine.get_mut(field), v) {
                        (None, v) => {
                            mine.insert(field.clone(), v.clone());
                        }
                        (Some(Value::Number(a)), Value::Number(b)) => *a = add_numbers(a, b),
                        _ => {}
                    }
                }
            }
            Ok(())
        }
        _ => Err("sources must be a JSON object in every part".into()),
    }
}

/// a + b, as an integer when both are integers (and the sum fits), else as f64.
fn add_numbers(a: &serde_json::Number, b: &serde_json::Number) -> serde_json::Number {
    if let (Some(x), Some(y)) = (a.as_u64(), b.as_u64()) {
        if let Some(s) = x.checked_add(y) {
            return s.into();
        }
    }
    if let (Some(x), Some(y)) = (a.as_i64(), b.as_i64()) {
        if let Some(s) = x.checked_add(y) {
            return s.into();
        }
    }
    let s = a.as_f64().unwrap_or(0.0) + b.as_f64().unwrap_or(0.0);
    serde_json::Number::from_f64(s).unwrap_or_else(|| a.clone())
}

/// Append `other`'s rejections to `acc`.
fn merge_rejections(acc: &mut serde_json::Value, other: &serde_json::Value) -> Result<(), String> {
    use serde_json::Value;
    match (acc, other) {
        (_, Value::Null) => Ok(()),
        (acc @ Value::Null, other) => {
            *acc = other.clone();
            Ok(())
        }
        (Value::Array(a), Value::Array(b)) => {
            a.extend(b.iter().cloned());
            Ok(())
        }
        _ => Err("rejections must be a JSON array in every part".into()),
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    //! Small synthetic corpora for the tests of this crate.
    use super::*;

    /// A sinusoid motion of `frames` frames; `seed` varies phases and amplitudes.
    pub fn motion(frames: usize, seed: usize) -> CanonicalMotion {
        let mut m = CanonicalMotion { fps: CANONICAL_FPS, poses: vec![], root_orient: vec![], trans: vec![] };
        for t in 0..frames {
            let time = t as f32 / 30.0;
            for d in 0..POSE_DIM {
                let a = 0.2 + 2.5 * (((d * 31 + seed * 17) % 97) as f32 / 97.0);
                let w = 0.5 + ((d + seed) % 7) as f32;
                m.poses.push(a * (w * time + seed as f32 * 0.3 + d as f32).sin());
            }
            // Dimension 62 constant: its std must be exactly 0.
            m.poses[t * POSE_DIM + 62] = 0.25;
            m.root_orient.extend([0.0, 0.1 * (time + seed as f32).sin(), 0.0]);
            m.trans.extend([0.01 * t as f32, 0.9, seed as f32]);
        }
        m
    }

    /// A record of `frames` frames from `source` with capture `capture`.
    pub fn record(id: &str, source: &str, capture: &str, frames: usize, weight: f64, seed: usize) -> SequenceRecord {
        SequenceRecord {
            id: id.into(),
            source: source.into(),
            file: format!("{source}/{id}.bvh"),
            capture: capture.into(),
            texts: vec![format!("motion {id}")],
            weight,
            motion: motion(frames, seed),
        }
    }

    /// 60 records over 40 captures (20 captures have a second rig copy), 15..200 frames.
    pub fn records() -> Vec<SequenceRecord> {
        let mut v = vec![];
        for c in 0..40 {
            let frames = 15 + (c * 37) % 186;
            v.push(record(&format!("a/{c:03}"), "a", &format!("cap{c}"), frames, 1.0, c));
            if c % 2 == 0 {
                v.push(record(&format!("b/{c:03}"), "b", &format!("cap{c}"), frames + 3, 2.0, c + 100));
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::*;
    use super::*;
    use serde_json::json;

    fn meta() -> CorpusMeta {
        CorpusMeta {
            sources: json!({"a": {"files": 40, "kept": 40, "root": "/data/a"}, "b": {"files": 25, "kept": 20, "root": "/data/b"}}),
            rejections: json!([{"file": "b/x.bvh", "reason": "too_short", "value": 3}]),
            build: json!({"config": "configs/corpus.toml"}),
        }
    }

    fn small_shards() -> WriteOptions {
        WriteOptions { shard_target_bytes: 300 * (POSE_DIM * 4) as u64, ..WriteOptions::default() }
    }

    fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        let mut out = BTreeMap::new();
        for sub in ["", "meta", "frames"] {
            for e in fs::read_dir(dir.join(sub)).unwrap() {
                let p = e.unwrap().path();
                if p.is_file() {
                    out.insert(p.strip_prefix(dir).unwrap().display().to_string(), fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    #[test]
    fn round_trip_frames_index_and_layout() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("corpus");
        let recs = records();
        let summary = write_corpus_with(&dir, recs.clone(), meta(), &small_shards()).unwrap();
        let c = Corpus::open(&dir).unwrap();
        assert_eq!(c.sequences().len(), recs.len());
        assert!(c.info().shards.len() > 3, "small target gives several shards");
        assert_eq!(c.info().joint_names.len(), 21);
        assert_eq!(c.info().joint_names[0], "left_hip");
        assert_eq!(summary.sequences, 60);
        assert_eq!(summary.train.sequences + summary.heldout.sequences, 60);
        assert_eq!(summary.sources["b"].train.sequences + summary.sources["b"].heldout.sequences, 20);
        assert_eq!(&c.info().summary, &summary);
        let mut sorted = recs.clone();
        sorted.sort_by(|a, b| a.id.cmp(&b.id));
        for (i, r) in sorted.iter().enumerate() {
            assert_eq!(c.record(i), *r, "record {}", r.id);
            let e = &c.sequences()[i];
            assert_eq!((e.frames, e.seconds), (r.motion.frames(), r.motion.frames() as f64 / 30.0));
            assert_eq!(e.split, split_of(&r.capture, HELDOUT_FRACTION));
            assert_eq!(e.split == Split::Heldout, e.subsets.is_empty());
        }
        // Shards hold consecutive sequences, never split, rows tiling each shard.
        let mut next_row = vec![0usize; c.info().shards.len()];
        for e in c.sequences() {
            assert_eq!(e.offset, next_row[e.shard]);
            next_row[e.shard] += e.frames;
        }
        for (s, rows) in c.info().shards.iter().zip(next_row) {
            assert_eq!(s.frames, rows);
            assert!(s.frames <= 300 || s.sequences == 1);
        }
        c.verify_checksums().unwrap();
        // Subsets and split indices agree with the index rows.
        let train = c.split_indices(Split::Train);
        assert_eq!(c.subset(100), train);
        assert!(c.subset(25).iter().all(|i| c.subset(50).contains(i)));
        assert!(c.subset(7).is_empty());
        assert_eq!(train.len() + c.split_indices(Split::Heldout).len(), 60);
        assert!(!tmp.path().join(format!("corpus.partial-{}", std::process::id())).exists());
    }

    #[test]
    fn record_order_does_not_change_bytes() {
        let tmp = tempfile::tempdir().unwrap();
        let mut recs = records();
        write_corpus_with(&tmp.path().join("x"), recs.clone(), meta(), &small_shards()).unwrap();
        recs.reverse();
        let mut m = meta();
        m.rejections = json!([{"file": "z"}, {"file": "b/x.bvh", "reason": "too_short", "value": 3}]);
        write_corpus_with(&tmp.path().join("y"), recs, m.clone(), &small_shards()).unwrap();
        m.rejections = json!([{"file": "b/x.bvh", "reason": "too_short", "value": 3}, {"file": "z"}]);
        write_corpus_with(&tmp.path().join("z"), records(), m, &small_shards()).unwrap();
        let (x, y, z) = (files(&tmp.path().join("x")), files(&tmp.path().join("y")), files(&tmp.path().join("z")));
        assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>());
        for (k, v) in &x {
            if k != INFO_FILE {
                assert!(v == &y[k], "{k} differs");
            }
        }
        assert_eq!(y, z, "rejections stored sorted");
    }

    #[test]
    fn stats_match_direct_computation_over_train_frames() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        let recs = records();
        write_corpus(&dir, recs.clone(), meta()).unwrap();
        let c = Corpus::open(&dir).unwrap();
        let s = c.stats();
        let train: Vec<&SequenceRecord> =
            recs.iter().filter(|r| !crate::split::is_heldout(&r.capture, HELDOUT_FRACTION)).collect();
        let n: usize = train.iter().map(|r| r.motion.frames()).sum();
        assert!(train.len() < recs.len() && n > 0, "the test corpus has both sides");
        assert_eq!(s.count, n as u64);
        for d in 0..POSE_DIM {
            let mut col: Vec<f64> =
                train.iter().flat_map(|r| r.motion.poses.iter().skip(d).step_by(POSE_DIM)).map(|&v| v as f64).collect();
            let mean = col.iter().sum::<f64>() / n as f64;
            let std = (col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
            assert!((s.mean[d] - mean).abs() < 1e-5 && (s.std[d] - std).abs() < 1e-5, "dim {d}");
            col.sort_by(f64::total_cmp);
            for (p, q) in [(0.01, s.q01[d]), (0.99, s.q99[d])] {
                let rank = p * (n - 1) as f64;
                let k = rank.floor() as usize;
                let exact = col[k] + (rank - k as f64) * (col[(k + 1).min(n - 1)] - col[k]);
                assert!((q - exact).abs() <= QUANTILE_RESOLUTION, "dim {d} p {p}: {q} vs {exact}");
            }
            assert_eq!((s.min[d], s.max[d]), (col[0], col[n - 1]));
        }
        assert_eq!(s.std[62], 0.0, "constant dimension keeps std 0");
        let raw: serde_json::Value = serde_json::from_slice(&fs::read(dir.join(STATS_FILE)).unwrap()).unwrap();
        assert_eq!(raw["quantile_bins"], 65536);
        assert_eq!(raw["mean"].as_array().unwrap().len(), 63);
    }

    #[test]
    fn merge_equals_single_write() {
        let tmp = tempfile::tempdir().unwrap();
        let recs = records();
        let (a, b): (Vec<_>, Vec<_>) = recs.iter().cloned().enumerate().partition(|(i, _)| i % 3 == 0);
        let strip = |v: Vec<(usize, SequenceRecord)>| v.into_iter().map(|x| x.1).collect::<Vec<_>>();
        let m1 = CorpusMeta {
            sources: json!({"a": {"files": 15, "kept": 15, "root": "/data/a"}, "b": {"files": 5, "kept": 5, "root": "/data/b"}}),
            rejections: json!([]),
            build: meta().build,
        };
        let m2 = CorpusMeta {
            sources: json!({"a": {"files": 25, "kept": 25, "root": "/data/a"}, "b": {"files": 20, "kept": 15, "root": "/data/b"}}),
            rejections: meta().rejections,
            build: meta().build,
        };
        let opts = small_shards();
        let (p1, p2) = (tmp.path().join("p1"), tmp.path().join("p2"));
        write_corpus_with(&p1, strip(a), m1, &opts).unwrap();
        write_corpus_with(&p2, strip(b), m2, &opts).unwrap();
        let merged = tmp.path().join("merged");
        let direct = tmp.path().join("direct");
        let sm = merge_corpora(&[p2.clone(), p1.clone()], &merged).unwrap();
        let sd = write_corpus_with(&direct, recs, meta(), &opts).unwrap();
        assert_eq!(sm, sd);
        assert_eq!(files(&merged), files(&direct), "index, stats, shards and info identical");
        // Parts written with other options do not merge.
        let other = tmp.path().join("other");
        write_corpus(&other, vec![record("q", "a", "capq", 20, 1.0, 1)], CorpusMeta::default()).unwrap();
        assert!(matches!(merge_corpora(&[p1, other], &tmp.path().join("m2")), Err(StoreError::Merge { .. })));
    }

    #[test]
    fn interrupted_build_and_overwrite_rules() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("corpus");
        // An interrupted build: frames and index but no meta/info.json.
        fs::create_dir_all(dir.join("frames")).unwrap();
        fs::write(dir.join(INDEX_FILE), "").unwrap();
        let err = Corpus::open(&dir).unwrap_err();
        assert!(matches!(err, StoreError::NotACorpus { .. }));
        assert!(err.to_string().contains("not a corpus or an interrupted build"), "{err}");
        // Not empty and not a corpus: not replaced.
        assert!(matches!(write_corpus(&dir, records(), meta()), Err(StoreError::RefuseOverwrite { .. })));
        fs::remove_dir_all(&dir).unwrap();
        // A stale partial directory is removed; an existing corpus is replaced.
        let stale = tmp.path().join("corpus.partial-999999");
        fs::create_dir_all(stale.join("frames")).unwrap();
        write_corpus(&dir, records()[..5].to_vec(), meta()).unwrap();
        assert!(!stale.exists());
        let old = Corpus::open(&dir).unwrap();
        write_corpus(&dir, records(), meta()).unwrap();
        assert_eq!(Corpus::open(&dir).unwrap().sequences().len(), 60);
        // The previously opened corpus still reads the version it mapped.
        assert_eq!(old.sequences().len(), 5);
        assert_eq!(old.poses(0), records()[0].motion.poses.as_slice());
        let names: Vec<String> =
            fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert_eq!(names, vec!["corpus".to_string()], "no partial or old directories left");
    }

    #[test]
    fn reader_checks_version_checksums_and_consistency() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        write_corpus(&dir, records(), meta()).unwrap();
        let info_path = dir.join(INFO_FILE);
        let text = fs::read_to_string(&info_path).unwrap();
        fs::write(&info_path, text.replacen("\"format_version\": 1", "\"format_version\": 2", 1)).unwrap();
        let err = Corpus::open(&dir).unwrap_err();
        assert!(matches!(err, StoreError::UnsupportedVersion { found: Some(2), .. }));
        assert!(err.to_string().contains("info.json"), "{err}");
        fs::write(&info_path, &text).unwrap();
        // Flip one byte of frame data: same size, so it opens, but the checksum catches it.
        let shard = dir.join("frames/shard-00000.safetensors");
        let mut bytes = fs::read(&shard).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        fs::write(&shard, &bytes).unwrap();
        let c = Corpus::open(&dir).unwrap();
        assert!(matches!(c.verify_checksums(), Err(StoreError::Checksum { .. })));
        drop(c);
        bytes.push(0);
        fs::write(&shard, &bytes).unwrap();
        assert!(matches!(Corpus::open(&dir), Err(StoreError::Invalid { .. })));
    }

    #[test]
    fn misaligned_tensor_data_is_an_error_not_ub() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        write_corpus(&dir, records(), meta()).unwrap();
        // Re-pad shard 0's header by 2 bytes (valid safetensors, data no longer 4-byte aligned).
        let shard = dir.join("frames/shard-00000.safetensors");
        let bytes = fs::read(&shard).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut out = ((n + 2) as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&bytes[8..8 + n]);
        out.extend_from_slice(b"  ");
        out.extend_from_slice(&bytes[8 + n..]);
        fs::write(&shard, &out).unwrap();
        let info_path = dir.join(INFO_FILE);
        let mut info: serde_json::Value = serde_json::from_slice(&fs::read(&info_path).unwrap()).unwrap();
        info["shards"][0]["bytes"] = json!(out.len());
        fs::write(&info_path, serde_json::to_vec(&info).unwrap()).unwrap();
        let err = Corpus::open(&dir).unwrap_err();
        assert!(matches!(err, StoreError::Misaligned { ref tensor, .. } if tensor == "poses"), "{err}");
    }

    #[test]
    fn bad_records_are_rejected_with_their_id() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        let mut dup = records();
        dup.push(dup[3].clone());
        assert!(matches!(write_corpus(&dir, dup, meta()), Err(StoreError::DuplicateId { id }) if id == "a/002"));
        let mut r = record("x", "a", "c", 20, 1.0, 0);
        r.motion.fps = 120.0;
        assert!(matches!(write_corpus(&dir, vec![r], meta()), Err(StoreError::WrongFps { .. })));
        let mut r = record("x", "a", "c", 20, 1.0, 0);
        r.motion.poses[70] = f32::NAN;
        assert!(matches!(write_corpus(&dir, vec![r], meta()), Err(StoreError::NonFinite { index: 70, .. })));
        let mut r = record("x", "a", "c", 20, 1.0, 0);
        r.motion.trans.pop();
        assert!(matches!(write_corpus(&dir, vec![r], meta()), Err(StoreError::BadShape { array: "trans", .. })));
        let r = record("x", "a", "c", 20, -1.0, 0);
        assert!(matches!(write_corpus(&dir, vec![r], meta()), Err(StoreError::BadWeight { .. })));
        assert!(matches!(
            write_corpus(&dir, vec![record("x", "a", "c", 0, 1.0, 0)], meta()),
            Err(StoreError::EmptySequence { .. })
        ));
        assert!(!dir.exists(), "nothing written on error");
    }
}
