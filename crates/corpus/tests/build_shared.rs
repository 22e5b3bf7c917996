//! Corpus builds end to end: a synthetic build with corrupt files (single build vs. two parts
//! merged, byte for byte), and the full `configs/shared-data.toml` build on `../shared/data`.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use wbwam_corpus::build::{build, ShardSpec};
use wbwam_corpus::config::CorpusConfig;
use wbwam_corpus::report::StatsTable;
use wbwam_corpus::split::Split;
use wbwam_corpus::store::{merge_corpora, Corpus};

fn synth_config(dir: &Path) -> CorpusConfig {
    CorpusConfig::synthetic_folder(dir)
}

/// Every file under `dir`, relative path -> bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn info_without_build(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("meta/info.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.as_object_mut().unwrap().remove("build");
    v
}

#[test]
fn synthetic_build_rejects_corrupt_files_and_parts_merge_to_the_same_corpus() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let written = wbwam_motion::synthetic::write_dataset(&data, 0, 2, 3.0, 60.0).unwrap();
    assert_eq!(written.len(), 8, "4 kinds x 2 clips");
    // A truncated text BVH and a `.gz` that is not gzip.
    let good = std::fs::read_to_string(&written[0]).unwrap();
    std::fs::write(data.join("broken.bvh"), &good[..good.len() / 2]).unwrap();
    std::fs::write(data.join("bad.bvh.gz"), &good).unwrap();

    let cfg = synth_config(&data);
    let cfg_path = Path::new("<test synthetic>");
    let single = tmp.path().join("single");
    let summary = build(&cfg, cfg_path, &single, None, &|_, _| {}).expect("build succeeds despite corrupt files");
    let corpus = Corpus::open(&single).unwrap();
    print!("{}", StatsTable::of(&corpus).render());
    assert_eq!(summary.sequences, 8, "every good clip is kept");
    assert_eq!(corpus.sequences().len(), 8);
    for s in corpus.sequences() {
        assert!(!s.texts.is_empty(), "{} has its texts.tsv text", s.id);
        assert!(s.texts[0].starts_with("synthetic:"), "{}: {:?}", s.id, s.texts);
    }
    let rejections = corpus.info().rejections.as_array().expect("rejections array").clone();
    assert_eq!(rejections.len(), 2, "{rejections:#?}");
    for name in ["broken.bvh", "bad.bvh.gz"] {
        let r = rejections
            .iter()
            .find(|r| r["file"].as_str().is_some_and(|f| f.ends_with(name)))
            .unwrap_or_else(|| panic!("no rejection for {name}: {rejections:#?}"));
        assert_eq!(r["reason"], "unreadable", "{r}");
        assert_eq!(r["source"], "synthetic", "{r}");
        let err = r["error"].as_str().unwrap_or("");
        assert!(err.contains(name), "the error names the file: {err}");
    }
    assert_eq!(corpus.info().sources["synthetic"]["files"], 10);

    // Two parts, merged.
    let parts: Vec<PathBuf> = (0..2).map(|i| tmp.path().join(format!("part{i}"))).collect();
    for (i, p) in parts.iter().enumerate() {
        build(&cfg, cfg_path, p, Some(ShardSpec { index: i, count: 2 }), &|_, _| {}).unwrap();
    }
    let merged = tmp.path().join("merged");
    let msum = merge_corpora(&parts, &merged).unwrap();
    assert_eq!(msum.sequences, summary.sequences);
    let (a, b) = (tree(&single), tree(&merged));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "same files");
    for (rel, bytes) in &a {
        if rel == Path::new("meta/info.json") {
            continue;
        }
        assert!(bytes == &b[rel], "{} differs between the single build and the merge", rel.display());
    }
    let (ia, ib) = (info_without_build(&single), info_without_build(&merged));
    if ia != ib {
        for k in ia.as_object().unwrap().keys() {
            if ia[k] != ib[k] {
                println!("info.json field `{k}` differs:\n single: {}\n merged: {}", ia[k], ib[k]);
            }
        }
    }
    assert!(ia == ib, "meta/info.json (without `build`) differs between the single build and the merge");
}

#[test]
fn shared_data_corpus() {
    let Some(_) = common::shared_data() else { return };
    let cfg_path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/shared-data.toml");
    let cfg = CorpusConfig::from_file(&cfg_path).expect("config");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("shared");
    let t0 = std::time::Instant::now();
    build(&cfg, &cfg_path, &out, None, &|_, _| {}).expect("build");
    println!("built in {:.1} s", t0.elapsed().as_secs_f64());
    let corpus = Corpus::open(&out).unwrap();
    print!("{}", StatsTable::of(&corpus).render());

    for r in corpus.info().rejections.as_array().expect("rejections array") {
        for key in ["source", "file", "reason"] {
            assert!(r[key].as_str().is_some_and(|s| !s.is_empty()), "rejection without {key}: {r}");
        }
    }
    let bandai = corpus.sequences().iter().filter(|s| s.source == "bandai").count();
    assert!(bandai > 2000, "bandai keeps {bandai} sequences");

    let mut side: BTreeMap<&str, BTreeSet<Split>> = BTreeMap::new();
    for s in corpus.sequences() {
        side.entry(s.capture.as_str()).or_default().insert(s.split);
    }
    let held = side.values().filter(|v| v.contains(&Split::Heldout)).count();
    let frac = held as f64 / side.len() as f64;
    println!("captures {}, held out {held} ({:.1} %)", side.len(), 100.0 * frac);
    assert!((0.05..=0.15).contains(&frac), "held-out fraction of captures {frac}");
    let both: Vec<&&str> = side.iter().filter(|(_, v)| v.len() > 1).map(|(k, _)| k).collect();
    assert!(both.is_empty(), "captures on both split sides: {both:?}");
    let cmu_multi_rig = corpus
        .sequences()
        .iter()
        .filter(|s| s.capture.starts_with("cmu:"))
        .fold(BTreeMap::<&str, BTreeSet<&str>>::new(), |mut m, s| {
            m.entry(s.capture.as_str()).or_default().insert(s.source.as_str());
            m
        })
        .values()
        .filter(|rigs| rigs.len() > 1)
        .count();
    println!("CMU captures present in more than one rig: {cmu_multi_rig}");
    assert!(cmu_multi_rig > 0, "the CMU rigs should share captures");

    let sub = |p| corpus.subset(p).into_iter().collect::<BTreeSet<usize>>();
    let (s25, s50, s100) = (sub(25), sub(50), sub(100));
    println!("subsets: 25 % {} / 50 % {} / 100 % {} sequences", s25.len(), s50.len(), s100.len());
    assert!(!s25.is_empty() && s25.len() < s50.len() && s50.len() < s100.len());
    assert!(s25.is_subset(&s50) && s50.is_subset(&s100));
    let train: BTreeSet<usize> = corpus.split_indices(Split::Train).into_iter().collect();
    assert_eq!(s100, train, "the 100 % subset is the training set");
}
