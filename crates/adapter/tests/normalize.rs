//! Normalization: statistics, the standard-deviation floor and the round trip.

mod common;

use common::{captures, joint_names, sequences, SmoothMap, D_E};
use wbwam_adapter::normalize::{Normalizer, MIN_STD};
use wbwam_adapter::pairs::{write_pairs, PairSet};
use wbwam_corpus::split::Split;
use wbwam_motion::skeleton::POSE_DIM;

#[test]
fn normalize_then_denormalize_is_the_identity_and_stats_are_right() {
    let seqs = sequences(&captures(6, 1), 40, &SmoothMap::new(7), 8);
    let mut dof: Vec<f32> = seqs.iter().flat_map(|s| s.dof.iter().copied()).collect();
    let poses: Vec<f32> = seqs.iter().flat_map(|s| s.poses.iter().copied()).collect();
    // Joint 5 never moves: its std is floored, not zero.
    for r in dof.chunks_exact_mut(D_E) {
        r[5] = 0.25;
    }
    let n = dof.len() / D_E;
    let norm = Normalizer::from_rows(&dof, D_E, &poses);
    assert_eq!(norm.frames, n as u64);
    assert_eq!(norm.input.std[5], MIN_STD);
    assert!((norm.input.mean[5] - 0.25).abs() < 1e-7);
    let mut x = dof.clone();
    norm.normalize_input(&mut x);
    // Normalized moving columns have mean 0 and std 1.
    for j in [0, 13, 28] {
        let col: Vec<f64> = x.chunks_exact(D_E).map(|r| r[j] as f64).collect();
        let mean = col.iter().sum::<f64>() / n as f64;
        let var = col.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 1e-5 && (var.sqrt() - 1.0).abs() < 1e-4, "column {j}: mean {mean} std {}", var.sqrt());
    }
    assert!(x.chunks_exact(D_E).all(|r| r[5].abs() < 1e-5), "the constant column maps to 0");
    let mut y = poses.clone();
    norm.normalize_output(&mut y);
    norm.denormalize_output(&mut y);
    let err = y.iter().zip(&poses).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(err < 1e-6, "round trip error {err}");
    let mut back = x.clone();
    norm.input.denormalize(&mut back);
    let err = back.iter().zip(&dof).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(err < 1e-6, "input round trip error {err}");
    // Serialized and read back, it normalizes identically.
    let json = serde_json::to_string(&norm).unwrap();
    assert_eq!(serde_json::from_str::<Normalizer>(&json).unwrap(), norm);
}

#[test]
fn fit_on_a_store_uses_only_training_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pairs");
    let seqs = sequences(&captures(5, 2), 30, &SmoothMap::new(9), 10);
    write_pairs(&dir, "g1", &joint_names(), seqs).unwrap();
    let set = PairSet::open(&dir).unwrap();
    let train = set.frames(Split::Train);
    let fitted = Normalizer::fit(&set, &train);
    let dof: Vec<f32> = train.sequences().iter().flat_map(|&i| set.dof(i).iter().copied()).collect();
    let poses: Vec<f32> = train.sequences().iter().flat_map(|&i| set.poses(i).iter().copied()).collect();
    let direct = Normalizer::from_rows(&dof, D_E, &poses);
    assert_eq!(fitted.frames, train.len() as u64);
    for (a, b) in fitted.input.mean.iter().chain(&fitted.input.std).chain(&fitted.output.mean).chain(&fitted.output.std).zip(
        direct.input.mean.iter().chain(&direct.input.std).chain(&direct.output.mean).chain(&direct.output.std),
    ) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    assert_eq!(fitted.output.dim(), POSE_DIM);
}
