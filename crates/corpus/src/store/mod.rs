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

mod error;
mod layout;
mod merge;
mod read;
#[cfg(test)]
pub(crate) mod test_support;
mod write;

pub use error::StoreError;
pub use layout::{
    CorpusInfo, CorpusMeta, CorpusSummary, SequenceEntry, SequenceRecord, ShardInfo, SourceSummary, SubsetInfo, Totals,
    FORMAT_VERSION, FRAMES_DIR, INDEX_FILE, INFO_FILE, SHARD_TARGET_BYTES, STATS_FILE,
};
pub use merge::merge_corpora;
pub use read::Corpus;
pub use write::{write_corpus, write_corpus_with, WriteOptions};
