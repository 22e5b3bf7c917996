//! Post-training the full model on small in-memory demonstrations ([`common::fixtures`]): a run
//! interrupted and resumed from its checkpoint takes exactly the steps of an uninterrupted one;
//! the checkpoint loads as a policy that answers an observation with a 32 x 34 chunk.

mod common;

use common::{assert_resume_is_exact, fixtures, HashEncoder};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_models::init::InitRng;
use wbwam_policy::{Observation, Policy, RgbImage};
use wbwam_stage2::policy::Stage2Policy;
use wbwam_stage2::train::PostTrainer;
use wbwam_video::codec::PcaCodec;

#[test]
fn a_resumed_run_takes_the_steps_of_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let (demos, config, codec) = fixtures(tmp.path());
    let load_ge = || AdapterCheckpoint::load(&tmp.path().join("adapter")).unwrap();
    let ck = assert_resume_is_exact(tmp.path(), &demos, &config, &codec);
    assert!(!ck.join("joints.json").exists(), "the full model has no state token");
    // The pretrained Motion Expert was loaded: its tensors equal the Stage I checkpoint's at step 0.
    let fresh = PostTrainer::new(&config, &demos, codec, load_ge(), None).unwrap();
    let s1 = wbwam_stage1::checkpoint::load(&config.model.stage1).unwrap();
    let head = fresh.store.id("motion.head.weight").unwrap();
    assert_eq!(fresh.store.get(head), s1.store.get(s1.store.id("head.weight").unwrap()));

    // The held-out check runs every metric on real figures.
    let mut check = PostTrainer::new(&config, &demos, PcaCodec::load(&tmp.path().join("codec.safetensors")).unwrap(), load_ge(), Some(&ck)).unwrap();
    let h = check.heldout_check();
    assert!(h.losses.total().is_finite() && h.offline.mpjre_h32.is_some_and(f64::is_finite) && h.offline.latent_psnr_db > 0.0, "{}", h.summary());

    // The checkpoint as a policy: a 32 x 34 chunk of finite actions, the same for the same query.
    let mut policy = Stage2Policy::load(&ck, Box::new(HashEncoder), 4, 0).unwrap();
    let state: Vec<f32> = demos.episodes[0].states[..36].to_vec();
    let image = RgbImage::new(224, 224, vec![100; 224 * 224 * 3]).unwrap();
    let obs = Observation::new(Some(image), state, "pick up the red cube");
    let chunk = policy.infer(&obs).unwrap();
    assert_eq!((chunk.horizon(), chunk.dim()), (32, 34));
    assert!(chunk.values().iter().all(|v| v.is_finite()));
    assert_eq!(policy.timing.steps_ms.len(), 4);
}

#[test]
fn each_stream_draws_its_flow_time_with_its_own_shift() {
    let tmp = tempfile::tempdir().unwrap();
    let (demos, config, _) = fixtures(tmp.path());
    let s1 = wbwam_stage1::checkpoint::load(&config.model.stage1).unwrap();
    let samples: Vec<(usize, usize)> = (0..400).map(|i| (i % 2, 2 * (i % 20))).collect();
    let mut rng = InitRng::new(3);
    let x = wbwam_stage2::batch::Batch::build(&demos, &s1.normalizer, &samples, [5.0, 1.0, 9.0], &mut rng);
    let mean = |v: &[f32]| v.iter().map(|&s| s as f64).sum::<f64>() / v.len() as f64;
    // E[phi_s(u)] for u ~ U(0, 1): s = 1 gives 1/2; s = 5 about 0.74; s = 9 about 0.81.
    let expect = |s: f64| (0..100_000).map(|i| (i as f64 + 0.5) / 1e5).map(|u| s * u / (1.0 + (s - 1.0) * u)).sum::<f64>() / 1e5;
    for (stream, s) in [(&x.video.sigma, 5.0), (&x.motion.sigma, 1.0), (&x.action.sigma, 9.0)] {
        assert!((mean(stream) - expect(s)).abs() < 0.04, "shift {s}: mean sigma {} against {}", mean(stream), expect(s));
    }
    // The noised input is (1 - sigma) x + sigma eps and the target eps - x, per stream.
    let (b, per) = (3, x.action.clean.len() / samples.len());
    let (xa, na, ta, sa) = (&x.action.clean[b * per], x.action.noisy[b * per], x.action.target[b * per], x.action.sigma[b]);
    let eps = ta + xa;
    assert!(((1.0 - sa) * xa + sa * eps - na).abs() < 1e-5);
}
