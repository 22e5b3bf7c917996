//! The corpus reader ([`Corpus::open`]): a shard (safetensors), `meta/info.json` and `index.jsonl`,
//! each mutated in a copy of a small corpus written by the project's writer.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use wbwam_corpus::store::{write_corpus_with, Corpus, CorpusMeta, SequenceRecord, WriteOptions, INDEX_FILE, INFO_FILE};
use wbwam_motion::CanonicalMotion;

use super::motion::check_motion;
use super::{scratch, write_input, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;

/// The corpus targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef {
            name: "corpus-shard",
            entry: "wbwam_corpus::store::Corpus::open, verify, poses/root_orient/trans/record of every sequence (frames/shard-00000.safetensors; info.json's bytes and sha256 follow the mutant)",
            make: |s| corpus(s, Which::Shard),
        },
        TargetDef {
            name: "corpus-info",
            entry: "wbwam_corpus::store::Corpus::open, verify, every sequence (meta/info.json)",
            make: |s| corpus(s, Which::Info),
        },
        TargetDef {
            name: "corpus-index",
            entry: "wbwam_corpus::store::Corpus::open, verify, every sequence (index.jsonl)",
            make: |s| corpus(s, Which::Index),
        },
    ]
}

/// The shard the shard target mutates.
const SHARD0: &str = "frames/shard-00000.safetensors";

#[derive(Clone, Copy, PartialEq, Eq)]
enum Which {
    Shard,
    Info,
    Index,
}

/// A smooth motion of `frames` frames.
fn motion(frames: usize, seed: usize) -> CanonicalMotion {
    let wave = |w: usize, s: f32| -> Vec<f32> { (0..frames * w).map(|i| s * ((i % w) as f32 * 0.41 + (i / w) as f32 * 0.13 + seed as f32).sin()).collect() };
    CanonicalMotion { fps: 30.0, poses: wave(63, 0.5), root_orient: wave(3, 0.3), trans: wave(3, 1.0) }
}

/// Four sequences over two shards (written by `write_corpus_with`).
fn write_fixture(dir: &Path) -> anyhow::Result<()> {
    let records: Vec<SequenceRecord> = (0..4)
        .map(|i| SequenceRecord {
            id: format!("synthetic/{i:03}"),
            source: "synthetic".into(),
            file: format!("synthetic/{i:03}.bvh"),
            capture: format!("cap{i}"),
            texts: vec![format!("a synthetic motion {i}")],
            weight: 1.0,
            motion: motion(8 + 3 * i, i),
        })
        .collect();
    let meta = CorpusMeta {
        sources: serde_json::json!({"synthetic": {"files": 4, "kept": 4}}),
        rejections: serde_json::json!([]),
        build: serde_json::json!({"config": "fuzz"}),
    };
    let options = WriteOptions { shard_target_bytes: 20 * 63 * 4, ..WriteOptions::default() };
    write_corpus_with(dir, records, meta, &options)?;
    Ok(())
}

/// Opens the corpus at `dir` and verifies its checksums (either failing is a rejection: a user
/// who verifies gets an error), then checks every sequence's frames and records.
fn open_and_check(dir: &Path) -> Verdict {
    let c = match Corpus::open(dir) {
        Ok(c) => c,
        Err(e) => return Verdict::Rejected(e.to_string()),
    };
    Verdict::of(c.verify(), |_| check_corpus(&c))
}

/// Every check of an opened corpus: every sequence's frames and records.
fn check_corpus(c: &Corpus) -> Result<(), String> {
    let s = c.stats();
    for (name, v) in [("mean", &s.mean), ("std", &s.std), ("q01", &s.q01), ("q99", &s.q99), ("min", &s.min), ("max", &s.max)] {
        finite::all(&format!("stats.{name}"), v)?;
    }
    for (i, e) in c.sequences().iter().enumerate() {
        finite::one(&format!("sequences[{i}].weight"), e.weight)?;
        finite::one(&format!("sequences[{i}].seconds"), e.seconds)?;
        finite::all(&format!("poses({i})"), c.poses(i))?;
        finite::all(&format!("root_orient({i})"), c.root_orient(i))?;
        finite::all(&format!("trans({i})"), c.trans(i))?;
        if c.poses(i).len() != e.frames * 63 || c.trans(i).len() != e.frames * 3 {
            return Err(format!("sequence {i}: {} pose floats for {} frames", c.poses(i).len(), e.frames));
        }
        check_motion(&format!("record({i}).motion"), &c.record(i).motion)?;
    }
    for p in c.info().subset_percents.clone() {
        let _ = c.subset(p);
    }
    Ok(())
}

/// Copies every file of the corpus at `from` into `to` (created).
fn copy_corpus(from: &Path, to: &Path) -> anyhow::Result<()> {
    for sub in ["", "meta", "frames"] {
        std::fs::create_dir_all(to.join(sub))?;
        for e in std::fs::read_dir(from.join(sub))? {
            let p = e?.path();
            if p.is_file() {
                std::fs::copy(&p, to.join(sub).join(p.file_name().unwrap_or_default()))?;
            }
        }
    }
    Ok(())
}

/// `info.json` with shard 0's size and checksum set to those of `shard`, so that a mutated shard
/// gets past both to the safetensors header and the frames (the mutation comes before the checksum).
fn info_for_shard(info: &serde_json::Value, shard: &[u8]) -> Vec<u8> {
    let mut info = info.clone();
    let sha: String = Sha256::digest(shard).iter().map(|b| format!("{b:02x}")).collect();
    if let Some(s) = info.get_mut("shards").and_then(|s| s.get_mut(0)).and_then(|s| s.as_object_mut()) {
        s.insert("bytes".into(), serde_json::json!(shard.len()));
        s.insert("sha256".into(), serde_json::json!(sha));
    }
    serde_json::to_vec_pretty(&info).unwrap_or_default()
}

fn corpus(_: &Setup, which: Which) -> anyhow::Result<Box<dyn Harness>> {
    let name = match which {
        Which::Shard => "corpus-shard",
        Which::Info => "corpus-info",
        Which::Index => "corpus-index",
    };
    let dir = scratch(name)?;
    let fixture = dir.path().join("fixture");
    write_fixture(&fixture)?;
    let work: PathBuf = dir.path().join("work");
    copy_corpus(&fixture, &work)?;
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(fixture.join(INFO_FILE))?)?;
    let (rel, kind, seed_name) = match which {
        Which::Shard => (SHARD0, Kind::Safetensors, "synthetic shard 0 (write_corpus_with)"),
        Which::Info => (INFO_FILE, Kind::Json, "synthetic meta/info.json (write_corpus_with)"),
        Which::Index => (INDEX_FILE, Kind::JsonLines, "synthetic index.jsonl (write_corpus_with)"),
    };
    let seeds = vec![Seed::one(seed_name, std::fs::read(fixture.join(rel))?, Enc::Plain)];
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&work.join(rel), input) {
            return v;
        }
        if which == Which::Shard {
            if let Err(v) = write_input(&work.join(INFO_FILE), &info_for_shard(&info, input)) {
                return v;
            }
        }
        open_and_check(&work)
    };
    let words = [
        "format_version", "fps", "pose_dim", "joint_names", "dtype", "sequences", "frames", "shards", "file", "bytes", "sha256", "offset",
        "shard", "seconds", "weight", "split", "subsets", "train", "heldout", "poses", "root_orient", "trans", "data_offsets", "shape", "F32",
        "F16", "F64", "I64", "BOOL", "__metadata__", "frames/shard-00001.safetensors", "../../../etc/passwd",
    ];
    Ok(Box::new(Simple::new(seeds, kind, &words, Box::new(run))))
}
