//! Merging corpora written from disjoint sets of records into one, equal to a single write.

use super::error::StoreError;
use super::layout::{CorpusMeta, CorpusSummary, SequenceRecord};
use super::read::Corpus;
use super::write::{write_corpus_with, WriteOptions};
use std::path::{Path, PathBuf};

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
mod tests {
    use super::*;
    use crate::store::test_support::*;
    use crate::store::write_corpus;
    use serde_json::json;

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
}
