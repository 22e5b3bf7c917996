//! Small synthetic corpora for the tests of this crate.
use super::{CorpusMeta, SequenceRecord, WriteOptions};
use serde_json::json;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::{CanonicalMotion, CANONICAL_FPS};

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

/// Metadata of two sources with a rejection.
pub fn meta() -> CorpusMeta {
    CorpusMeta {
        sources: json!({"a": {"files": 40, "kept": 40, "root": "/data/a"}, "b": {"files": 25, "kept": 20, "root": "/data/b"}}),
        rejections: json!([{"file": "b/x.bvh", "reason": "too_short", "value": 3}]),
        build: json!({"config": "configs/corpus.toml"}),
    }
}

/// Options giving shards of about 300 frames.
pub fn small_shards() -> WriteOptions {
    WriteOptions { shard_target_bytes: 300 * (POSE_DIM * 4) as u64, ..WriteOptions::default() }
}

/// Every file of a corpus directory (top level, `meta`, `frames`) by relative path, with its bytes.
pub fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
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
