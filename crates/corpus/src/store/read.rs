//! The reader: a corpus opened with its shards memory-mapped, frames viewed zero-copy.

use super::error::{io_err, StoreError};
use super::layout::{
    sha256_hex, CorpusInfo, SequenceEntry, SequenceRecord, ShardInfo, StatsFile, F32_BYTES, FORMAT_VERSION, INDEX_FILE,
    INFO_FILE, STATS_FILE,
};
use crate::split::Split;
use crate::stats::NormStats;
use memmap2::Mmap;
use safetensors::tensor::{Dtype, Metadata, SafeTensors};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::{CanonicalMotion, CANONICAL_FPS};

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
            // `checked_add`: an offset near 2^64 must not wrap past the bounds check.
            let ok = e.fps == CANONICAL_FPS
                && shards.get(e.shard).is_some_and(|s| e.offset.checked_add(e.frames).is_some_and(|end| end <= s.frames));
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

    /// Recompute every shard's SHA-256 and compare with `meta/info.json`, and check that every value
    /// is finite (reads all frames once). [`Corpus::open`] maps the shards without reading them;
    /// training calls this before its first step, so a shard edited or written by another tool
    /// cannot feed NaN to the model.
    pub fn verify(&self) -> Result<(), StoreError> {
        for (s, m) in self.info.shards.iter().zip(&self.shards) {
            let path = self.dir.join(&s.file);
            let found = sha256_hex(&m.map);
            if found != s.sha256 {
                return Err(StoreError::Checksum { path, found, expected: s.sha256.clone() });
            }
            for (tensor, loc) in [("poses", &m.poses), ("root_orient", &m.root_orient), ("trans", &m.trans)] {
                let values = m.rows(loc, 0, m.frames);
                if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                    let (row, column) = (i / loc.width, i % loc.width);
                    return Err(StoreError::ShardNonFinite { path, tensor, row, column, value: values[i] });
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::split::{split_of, HELDOUT_FRACTION};
    use crate::store::test_support::*;
    use crate::store::{write_corpus, write_corpus_with};
    use serde_json::json;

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
        c.verify().unwrap();
        // Subsets and split indices agree with the index rows.
        let train = c.split_indices(Split::Train);
        assert_eq!(c.subset(100), train);
        assert!(c.subset(25).iter().all(|i| c.subset(50).contains(i)));
        assert!(c.subset(7).is_empty());
        assert_eq!(train.len() + c.split_indices(Split::Heldout).len(), 60);
        assert!(!tmp.path().join("corpus.partial").exists());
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
        assert!(matches!(c.verify(), Err(StoreError::Checksum { .. })));
        drop(c);
        bytes.push(0);
        fs::write(&shard, &bytes).unwrap();
        assert!(matches!(Corpus::open(&dir), Err(StoreError::Invalid { .. })));
    }

    /// Issue 20 (found by wbwam-fuzz): a shard holding an infinity, its bytes and checksum updated
    /// in info.json, opens (open reads no frames) but `verify` names the tensor, row, column and
    /// value; an index offset near 2^64 is refused at open instead of wrapping past the bounds check.
    #[test]
    fn verify_finds_non_finite_values_and_open_refuses_wrapping_offsets() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        write_corpus(&dir, records(), meta()).unwrap();
        let shard = dir.join("frames/shard-00000.safetensors");
        let mut bytes = fs::read(&shard).unwrap();
        let (header_len, meta) = SafeTensors::read_metadata(&bytes).unwrap();
        let at = 8 + header_len + meta.info("trans").unwrap().data_offsets.0 + 4 * 4; // row 1, column 1
        bytes[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        fs::write(&shard, &bytes).unwrap();
        let info_path = dir.join(INFO_FILE);
        let mut info: serde_json::Value = serde_json::from_slice(&fs::read(&info_path).unwrap()).unwrap();
        info["shards"][0]["sha256"] = json!(sha256_hex(&bytes));
        fs::write(&info_path, serde_json::to_vec(&info).unwrap()).unwrap();
        let err = Corpus::open(&dir).unwrap().verify().unwrap_err();
        assert!(matches!(err, StoreError::ShardNonFinite { tensor: "trans", row: 1, column: 1, .. }), "{err}");
        assert!(err.to_string().contains("shard-00000") && err.to_string().contains("inf"), "{err}");

        let index_path = dir.join(INDEX_FILE);
        let index = fs::read_to_string(&index_path).unwrap();
        let first = index.lines().next().unwrap();
        let mut row: serde_json::Value = serde_json::from_str(first).unwrap();
        row["offset"] = json!(u64::MAX - 1);
        let edited = index.replacen(first, &serde_json::to_string(&row).unwrap(), 1);
        fs::write(&index_path, edited).unwrap();
        let err = Corpus::open(&dir).unwrap_err();
        assert!(err.to_string().contains("row 1") && err.to_string().contains("out of range"), "{err}");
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
}
