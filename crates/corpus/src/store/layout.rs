//! The on-disk layout: its file names and format version, and the types of `meta/info.json`,
//! `index.jsonl` and `stats.json`, with the records and metadata a corpus is written from.

use crate::split::Split;
use crate::stats::NormStats;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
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
pub(super) const F32_BYTES: usize = 4;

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
    /// Counts one more sequence of `frames` frames.
    pub(super) fn add(&mut self, frames: usize) {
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

impl CorpusSummary {
    /// The totals in one line, for reports (`dir` is the corpus).
    pub fn summary(&self, dir: &std::path::Path) -> String {
        format!("corpus {}: {} sequences, {} frames, {:.3} h ({} held out)", dir.display(), self.sequences, self.frames, self.hours, self.heldout.sequences)
    }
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
pub(super) struct StatsFile {
    pub(super) over: String,
    pub(super) quantile_bins: usize,
    pub(super) quantile_range: [f64; 2],
    pub(super) quantile_resolution_rad: f64,
    #[serde(flatten)]
    pub(super) stats: NormStats,
}

/// Hours of `frames` frames at the canonical rate.
pub(super) fn hours_of(frames: usize) -> f64 {
    frames as f64 / (CANONICAL_FPS * 3600.0)
}

/// SHA-256 of `bytes`, lowercase hex (the checksum `meta/info.json` records per shard).
pub(super) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}
