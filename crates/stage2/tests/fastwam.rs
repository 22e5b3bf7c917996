//! The FastWAM-like baseline (`variant = "fastwam"`) on the fixtures of [`common`]: no motion
//! stream and no motion parameters; the current joint positions, z-scored, as a state token that
//! reaches the action (the root pose and the history do not); an exact resume; held-out metrics
//! without a motion MPJRE; and the checkpoint as a policy answering a 32 x 34 chunk.

mod common;

use std::path::Path;

use common::{assert_resume_is_exact, fixtures, HashEncoder};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_models::init::InitRng;
use wbwam_models::wam::WamActs;
use wbwam_policy::{Observation, Policy, RgbImage, StateHistory};
use wbwam_stage2::batch::Batch;
use wbwam_stage2::config::{Stage2Config, Variant};
use wbwam_stage2::data::{Demos, Split};
use wbwam_stage2::policy::Stage2Policy;
use wbwam_stage2::train::PostTrainer;
use wbwam_train::Trainer as _;
use wbwam_video::codec::PcaCodec;

/// The fixtures with the config's variant set to `variant`.
fn fixtures_of(dir: &Path, variant: Variant) -> (Demos, Stage2Config, PcaCodec) {
    let (demos, mut config, codec) = fixtures(dir);
    config.model.variant = variant;
    (demos, config, codec)
}

fn trainer<'d>(dir: &Path, demos: &'d Demos, config: &Stage2Config, codec: &PcaCodec) -> PostTrainer<'d> {
    PostTrainer::new(config, demos, codec.clone(), AdapterCheckpoint::load(&dir.join("adapter")).unwrap(), None).unwrap()
}

/// The action velocity of the trainer's model on `x`.
fn action_velocity(t: &PostTrainer<'_>, x: &Batch) -> Vec<f32> {
    let mut a = WamActs::default();
    t.model.encode_text(t.store.values(), &x.text_inputs(), Some(&x.state), x.batch, &mut a);
    t.model.forward(t.store.values(), &x.inputs(), &mut a);
    a.action.velocity().to_vec()
}

#[test]
fn the_fastwam_model_has_no_motion_parameters_and_trains() {
    let tmp = tempfile::tempdir().unwrap();
    let (demos, config, codec) = fixtures_of(tmp.path(), Variant::Fastwam);
    let mut t = trainer(tmp.path(), &demos, &config, &codec);
    assert!(t.model.motion.is_none() && t.model.config.motion.is_none());
    assert!(t.store.entries().iter().all(|e| !e.name.starts_with("motion.")));
    let token: Vec<(&str, &[usize])> = t.store.entries().iter().filter(|e| e.name.starts_with("state_token.")).map(|e| (e.name.as_str(), &e.shape[..])).collect();
    assert_eq!(token, [("state_token.weight", &[8, 29][..]), ("state_token.bias", &[8][..])], "Linear(29, text_dim 8)");
    assert_eq!(t.store.len(), t.model.config.param_count());

    for _ in 0..2 {
        let f = t.train_step().unwrap();
        assert!(f.loss.is_finite() && (f.loss as f64 - f.extra["loss/video"] - f.extra["loss/action"]).abs() < 1e-5, "the loss is video + action");
        assert!(!f.extra.contains_key("loss/motion") && !f.extra.contains_key("grad_norm/motion"));
        assert!(f.extra["grad_norm/state_token"] > 0.0, "the state token is trained");
    }
}

#[test]
fn the_joint_positions_reach_the_action_only_in_the_fastwam_model() {
    let tmp = tempfile::tempdir().unwrap();
    let (demos, config, codec) = fixtures_of(tmp.path(), Variant::Fastwam);
    let fastwam = trainer(tmp.path(), &demos, &config, &codec);
    let samples: Vec<(usize, usize)> = demos.samples(Split::Train).into_iter().step_by(7).take(3).collect();
    let x = Batch::build(&demos, &fastwam.normalizer, &samples, config.train.shifts, &mut InitRng::new(1));
    // The batch's state is the start frame's 29 joint positions (no root pose), z-scored.
    let (e, t) = samples[1];
    let joints = &demos.episodes[e].states[t * 36..t * 36 + 29];
    let want: Vec<f32> = joints.iter().map(|j| (j - 0.1) / 0.9).collect();
    assert_eq!(&x.state[29..58], &want[..]);

    let mut moved = x.clone();
    moved.state.iter_mut().step_by(5).for_each(|v| *v += 1.0);
    let (a, b) = (action_velocity(&fastwam, &x), action_velocity(&fastwam, &moved));
    let diff = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max);
    assert!(diff > 1e-4, "the state token reaches the action: {diff}");

    // The full model has no state input: the same joint positions change nothing.
    let mut full_config = config.clone();
    full_config.model.variant = Variant::Full;
    let full = trainer(tmp.path(), &demos, &full_config, &codec);
    assert!(full.model.state_token.is_none() && full.store.entries().iter().all(|e| !e.name.starts_with("state_token.")));
    assert_eq!(action_velocity(&full, &x), action_velocity(&full, &moved));
}

#[test]
fn a_fastwam_run_resumes_exactly_and_its_checkpoint_is_a_policy_of_the_current_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let (demos, config, codec) = fixtures_of(tmp.path(), Variant::Fastwam);
    let ck = assert_resume_is_exact(tmp.path(), &demos, &config, &codec);
    assert!(ck.join("joints.json").is_file() && ck.join("optimizer.state_token.safetensors").is_file() && !ck.join("optimizer.motion.safetensors").exists());
    let loaded = wbwam_stage2::checkpoint::load(&ck).unwrap();
    assert_eq!(loaded.joints.as_ref(), Some(&demos.joints));

    // Held out: no motion loss, no motion MPJRE (absent, not zero); Static is the data's.
    let mut check = PostTrainer::new(&config, &demos, codec.clone(), AdapterCheckpoint::load(&tmp.path().join("adapter")).unwrap(), Some(&ck)).unwrap();
    let (h, line) = check.heldout().unwrap();
    assert!(h.losses.motion.is_none() && h.offline.mpjre_h16.is_none() && h.offline.mpjre_h32.is_none(), "{}", h.summary());
    assert!(h.losses.total().is_finite() && h.offline.static_h32.is_finite() && h.offline.latent_psnr_db > 0.0, "{}", h.summary());
    assert!(h.summary().contains("MPJRE absent"), "{}", h.summary());
    assert!(line.get("heldout/mpjre_h16").is_none() && line.get("heldout/motion").is_none() && line["heldout/action"].is_number(), "{line}");

    // The policy: a 32 x 34 chunk from the current state's joints; neither the root pose nor the
    // older states move it, the joints do.
    let query = |obs: &Observation| Stage2Policy::load(&ck, Box::new(HashEncoder), 4, 0).unwrap().infer(obs).unwrap();
    let image = RgbImage::new(224, 224, vec![100; 224 * 224 * 3]).unwrap();
    let states = &demos.episodes[0].states;
    let state = states[10 * 36..11 * 36].to_vec();
    let chunk = query(&Observation::new(Some(image.clone()), state.clone(), "pick up the red cube"));
    assert_eq!((chunk.horizon(), chunk.dim()), (32, 34));
    assert!(chunk.values().iter().all(|v| v.is_finite()));

    let mut history = StateHistory::new(&states[..36]);
    for k in 1..=10 {
        history.push(&states[k * 36..(k + 1) * 36]);
    }
    let moved_root: Vec<f32> = state.iter().enumerate().map(|(j, v)| if j >= 29 { v + 0.5 } else { *v }).collect();
    let moved_joints: Vec<f32> = state.iter().enumerate().map(|(j, v)| if j < 29 { v + 0.5 } else { *v }).collect();
    assert_eq!(query(&Observation::from_history(Some(image.clone()), &history, "pick up the red cube")).values(), chunk.values(), "the history");
    assert_eq!(query(&Observation::new(Some(image.clone()), moved_root, "pick up the red cube")).values(), chunk.values(), "the root pose");
    assert_ne!(query(&Observation::new(Some(image), moved_joints, "pick up the red cube")).values(), chunk.values(), "the joints");
}
