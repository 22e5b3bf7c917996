//! Training on synthetic pairs, evaluation against the baselines, checkpoints and apply.

mod common;

use common::{captures, joint_names, sequences, SmoothMap, D_E};
use wbwam_adapter::apply::wrap_axis_angle;
use wbwam_adapter::checkpoint::{AdapterCheckpoint, CheckpointConfig, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
use wbwam_adapter::eval::{evaluate, EvalOptions, ADAPTER, MEAN_POSE, NEAREST};
use wbwam_adapter::normalize::Normalizer;
use wbwam_adapter::pairs::{write_pairs, PairSet};
use wbwam_adapter::train::{train, TrainConfig};
use wbwam_adapter::AdapterError;
use wbwam_corpus::split::Split;
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterConfig};
use wbwam_motion::mpjre_degrees;
use wbwam_motion::skeleton::POSE_DIM;

#[test]
fn training_beats_the_mean_pose_on_held_out_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    let pairs_dir = tmp.path().join("pairs");
    let seqs = sequences(&captures(80, 10), 240, &SmoothMap::new(21), 22);
    write_pairs(&pairs_dir, "g1", &joint_names(), seqs).unwrap();
    let pairs = PairSet::open(&pairs_dir).unwrap();
    let out = tmp.path().join("run");
    let config = TrainConfig { eval_every: 500, ..TrainConfig::default() };
    let mut checks = vec![];
    let summary = train(&pairs, "G1", &config, &out, &mut |e| {
        if let wbwam_adapter::train::Event::Heldout(h) = e {
            checks.push(h.clone());
        }
    })
    .unwrap();
    assert_eq!(checks.len(), 6);
    println!("held-out checks: {:?}", checks.iter().map(|h| (h.step, h.heldout_loss, h.heldout_mpjre_deg)).collect::<Vec<_>>());
    assert!(checks[5].heldout_mpjre_deg < checks[0].heldout_mpjre_deg, "held-out MPJRE falls");
    let metrics = std::fs::read_to_string(&summary.metrics).unwrap();
    assert_eq!(metrics.lines().count(), 3000 + 6, "one line per step and per check");

    let ck = AdapterCheckpoint::load(&summary.checkpoint).unwrap();
    assert_eq!(ck.config.joint_names, joint_names());
    assert_eq!(ck.config.step, 3000);
    // The loaded checkpoint reproduces the in-memory model's last held-out MPJRE exactly.
    let frames = pairs.frames(Split::Heldout).evenly(config.eval_frames);
    let dof: Vec<f32> = frames.iter().flat_map(|&r| pairs.dof_frame(r).iter().copied()).collect();
    let truth: Vec<f32> = frames.iter().flat_map(|&r| pairs.pose_frame(r).iter().copied()).collect();
    assert_eq!(mpjre_degrees(&ck.apply(&dof).unwrap(), &truth), summary.heldout.heldout_mpjre_deg);

    let report = evaluate(&ck, &pairs, &EvalOptions::default()).unwrap();
    println!("{}", report.table());
    println!("{}", report.joint_table());
    let (g, nn, mean) = (report.row(ADAPTER).unwrap(), report.row(NEAREST).unwrap(), report.row(MEAN_POSE).unwrap());
    assert_eq!(report.heldout_frames, pairs.frames(Split::Heldout).len());
    assert!(g.mpjre_all_deg < 0.5 * mean.mpjre_all_deg, "G_e {} vs mean pose {}", g.mpjre_all_deg, mean.mpjre_all_deg);
    assert!(g.mpjre_all_deg < nn.mpjre_all_deg, "G_e {} vs nearest neighbour {}", g.mpjre_all_deg, nn.mpjre_all_deg);
    assert!(nn.mpjre_all_deg < mean.mpjre_all_deg, "nearest neighbour {} vs mean pose {}", nn.mpjre_all_deg, mean.mpjre_all_deg);
    assert!((g.mpjre_all_deg - summary.heldout.heldout_mpjre_deg).abs() < 1e-9, "eval and training agree on all frames");
    // Groups: 15 expressed + 6 lacking joints for the G1, each joint in one body part.
    let joints_in = |name: &str| g.groups.iter().find(|x| x.group == name).unwrap().joints.len();
    assert_eq!((joints_in("expressed"), joints_in("lacking")), (15, 6));
    assert_eq!(joints_in("legs") + joints_in("spine") + joints_in("head") + joints_in("arms"), 21);
    let all_from_parts = (g.mpjre_expressed_deg * 15.0 + g.mpjre_lacking_deg.unwrap() * 6.0) / 21.0;
    assert!((all_from_parts - g.mpjre_all_deg).abs() < 1e-9);
    assert!(serde_json::to_string(&report).unwrap().contains("per_joint"));

    assert!(matches!(train(&pairs, "h1", &config, &out, &mut |_| {}), Err(AdapterError::RobotMismatch { .. })));
}

/// A randomly initialized checkpoint (no training needed for save/load and apply checks).
fn random_checkpoint(seed: u64) -> AdapterCheckpoint {
    let seqs = sequences(&captures(3, 0), 50, &SmoothMap::new(seed), seed + 1);
    let dof: Vec<f32> = seqs.iter().flat_map(|s| s.dof.iter().copied()).collect();
    let poses: Vec<f32> = seqs.iter().flat_map(|s| s.poses.iter().copied()).collect();
    let mut store = ParamStore::new();
    let model = Adapter::new(AdapterConfig::paper(D_E), &mut store);
    model.init(&mut store, seed);
    AdapterCheckpoint {
        config: CheckpointConfig {
            format: CHECKPOINT_FORMAT.into(),
            format_version: CHECKPOINT_VERSION,
            robot: "g1".into(),
            joint_names: joint_names(),
            model: model.config,
            train: TrainConfig::default(),
            step: 0,
            pairs: "none".into(),
        },
        model,
        store,
        normalizer: Normalizer::from_rows(&dof, D_E, &poses),
    }
}

#[test]
fn checkpoint_save_load_gives_identical_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ck");
    let ck = random_checkpoint(31);
    let seqs = sequences(&captures(2, 0), 64, &SmoothMap::new(1), 2);
    let dof: Vec<f32> = seqs.iter().flat_map(|s| s.dof.iter().copied()).collect();
    let before = ck.apply(&dof).unwrap();
    ck.save(&dir).unwrap();
    let loaded = AdapterCheckpoint::load(&dir).unwrap();
    assert_eq!(loaded.config, ck.config);
    assert_eq!(loaded.normalizer, ck.normalizer);
    assert_eq!(loaded.store.data, ck.store.data);
    assert_eq!(loaded.apply(&dof).unwrap(), before, "bit-identical outputs");
    // Saving over an existing checkpoint replaces it.
    let other = random_checkpoint(32);
    other.save(&dir).unwrap();
    assert_eq!(AdapterCheckpoint::load(&dir).unwrap().store.data, other.store.data);
    let names: Vec<String> = std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, vec!["ck".to_string()], "no temporary directory left");
    assert!(AdapterCheckpoint::load(tmp.path()).is_err(), "a directory without config.json");
}

#[test]
fn apply_reorders_rejects_and_wraps() {
    let ck = random_checkpoint(41);
    let seqs = sequences(&captures(1, 0), 10, &SmoothMap::new(1), 2);
    let dof = seqs[0].dof.clone();
    let poses = ck.apply(&dof).unwrap();
    assert_eq!(poses.len(), 10 * POSE_DIM);
    // Columns in another order, plus one the adapter does not use, give the same poses.
    let mut names: Vec<String> = joint_names().into_iter().rev().collect();
    names.push("extra_joint".into());
    let shuffled: Vec<f32> = dof.chunks_exact(D_E).flat_map(|r| r.iter().rev().copied().chain([9.0])).collect();
    assert_eq!(ck.apply_named(&names, &shuffled).unwrap(), poses);
    // A joint the adapter needs is missing: the error names it.
    let short: Vec<String> = joint_names()[1..].to_vec();
    let partial: Vec<f32> = dof.chunks_exact(D_E).flat_map(|r| r[1..].to_vec()).collect();
    match ck.apply_named(&short, &partial) {
        Err(AdapterError::MissingJoints { missing, .. }) => assert_eq!(missing, vec!["j00".to_string()]),
        other => panic!("expected MissingJoints, got {:?}", other.err()),
    }
    assert!(matches!(ck.apply(&dof[1..]), Err(AdapterError::BadInput { .. })));
    let mut nan = dof.clone();
    nan[7] = f32::INFINITY;
    assert!(matches!(ck.apply(&nan), Err(AdapterError::BadInput { .. })));
    // Far outside the training range the raw regression leaves the pi-ball; apply re-wraps it.
    let far: Vec<f32> = dof.iter().map(|v| v * 400.0).collect();
    let wrapped = ck.apply(&far).unwrap();
    for aa in wrapped.chunks_exact(3) {
        let n = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
        assert!(n <= std::f32::consts::PI + 1e-5, "|aa| = {n}");
    }
    // Wrapping keeps the rotation: 3 pi / 2 about x is -pi / 2 about x.
    let mut aa = [1.5 * std::f32::consts::PI, 0.0, 0.0];
    wrap_axis_angle(&mut aa);
    assert!((aa[0] + 0.5 * std::f32::consts::PI).abs() < 1e-6 && aa[1] == 0.0 && aa[2] == 0.0, "{aa:?}");
}
