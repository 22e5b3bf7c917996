//! The write path: records checked, sorted, split, sharded and written as a corpus, atomically.

use super::error::{io_err, StoreError};
use super::layout::{
    hours_of, sha256_hex, CorpusInfo, CorpusMeta, CorpusSummary, SequenceEntry, SequenceRecord, ShardInfo, StatsFile,
    SubsetInfo, Totals, F32_BYTES, FORMAT_VERSION, FRAMES_DIR, INDEX_FILE, INFO_FILE, SHARD_TARGET_BYTES, STATS_FILE,
};
use crate::split::{assign_subsets, split_of, Split, HELDOUT_FRACTION, SUBSET_PERCENTS};
use crate::stats::{RunningStats, QUANTILE_BINS, QUANTILE_HI, QUANTILE_LO, QUANTILE_RESOLUTION};
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use std::collections::BTreeSet;
use std::fs;
use std::path::Path;
use wbwam_atomic::PartialDir;
use wbwam_motion::skeleton::{JOINT_NAMES, POSE_DIM};
use wbwam_motion::{CanonicalMotion, CANONICAL_FPS};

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
/// Everything is written into the sibling `<dir>.partial` (a stale one is removed first), fsynced,
/// `meta/info.json` last; then an existing `dir` is renamed to `<dir>.old-<pid>`, the new one
/// renamed into place and the old one deleted ([`PartialDir`]). A reader therefore sees the old corpus,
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
    if dir.file_name().and_then(|n| n.to_str()).is_none() {
        return Err(StoreError::BadDir { path: dir.to_path_buf() });
    }
    check_replaceable(dir)?;

    let entries = plan_entries(&records, options);
    let summary = summarize(&entries);
    let subsets = subset_infos(&entries, options, summary.train.hours);

    // A failed write leaves nothing behind (`build_dir` discards its partial folder).
    wbwam_atomic::build_dir(dir, |partial: &PartialDir| -> Result<CorpusSummary, StoreError> {
        let tmp = partial.path();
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
            || write_shards(&partial, &records, &entries),
        );
        let shards = shards?;

        let mut index = String::new();
        for e in &entries {
            let line =
                serde_json::to_string(e).map_err(|source| StoreError::Json { path: tmp.join(INDEX_FILE), source })?;
            index.push_str(&line);
            index.push('\n');
        }
        partial.write(INDEX_FILE, index.as_bytes())?;

        let stats_file = StatsFile {
            over: "train frames of poses (63-D), population std; add an eps before dividing by std".into(),
            quantile_bins: QUANTILE_BINS,
            quantile_range: [QUANTILE_LO, QUANTILE_HI],
            quantile_resolution_rad: QUANTILE_RESOLUTION,
            stats,
        };
        write_json(&partial, STATS_FILE, &stats_file)?;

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
        write_json(partial, INFO_FILE, &info)?;
        Ok(summary)
    })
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
    partial: &PartialDir,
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
            let path = partial.path().join(&file);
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
            partial.write(&file, &bytes)?;
            Ok(ShardInfo { file, sequences: recs.len(), frames, bytes: bytes.len() as u64, sha256: sha256_hex(&bytes) })
        })
        .collect()
}

/// Pretty JSON with a final newline, fsynced.
fn write_json<T: Serialize>(partial: &PartialDir, rel: &str, value: &T) -> Result<(), StoreError> {
    let mut text = serde_json::to_vec_pretty(value)
        .map_err(|source| StoreError::Json { path: partial.path().join(rel), source })?;
    text.push(b'\n');
    Ok(partial.write(rel, &text)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::test_support::*;
    use crate::store::Corpus;
    use serde_json::json;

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
        let stale = tmp.path().join("corpus.partial");
        fs::create_dir_all(stale.join("frames")).unwrap();
        fs::write(stale.join("frames/stale"), "left by a crashed write").unwrap();
        write_corpus(&dir, records()[..5].to_vec(), meta()).unwrap();
        assert!(!stale.exists());
        assert!(!dir.join("frames/stale").exists(), "the stale partial's files are not carried over");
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
