//! The joint model on a tiny config: the attention pattern holds (no leak from the future
//! video into motion and action, forward or backward), the deployment path (V0 once, cached)
//! equals the training pass, gradients match finite differences, configs that cannot be
//! joined are errors naming the field; the FastWAM-like model (no motion, a state token) reads
//! the state through every expert's text.

use wbwam_engine::params::ParamStore;
use wbwam_models::action_expert::{ActionExpertConfig, ActionInputs};
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionExpertConfig, MotionInputs, TextInputs};
use wbwam_models::video_expert::VideoExpertConfig;
use wbwam_models::wam::{AttentionPattern, LatentShape, StateTokenConfig, WamActs, WamConfig, WamInputs, WamOutputGrads, WamScratch, WorldActionModel};

const B: usize = 2;
const L: usize = 4;

fn config() -> WamConfig {
    let text_dim = 12;
    WamConfig {
        video: VideoExpertConfig { in_channels: 6, out_channels: 6, dim: 32, depth: 2, heads: 2, head_dim: 16, ffn_dim: 48, text_dim, text_len: 6, ..VideoExpertConfig::preset("cpu").unwrap() },
        motion: Some(MotionExpertConfig { dim: 24, depth: 2, heads: 2, head_dim: 16, ffn_dim: 40, text_dim, ..MotionExpertConfig::preset("tiny").unwrap() }),
        action: ActionExpertConfig { dim: 20, depth: 2, heads: 2, head_dim: 16, ffn_dim: 40, text_dim, ..ActionExpertConfig::preset("cpu").unwrap() },
        latent: LatentShape { height: 4, width: 4, future_frames: 3 },
        attention: AttentionPattern::paper(),
        state_token: None,
    }
}

/// Floats of the FastWAM-like test model's state.
const STATE: usize = 7;

/// The FastWAM-like model of [`config`]'s sizes: video and action, the state as a text token.
fn fastwam_config() -> WamConfig {
    WamConfig { motion: None, attention: AttentionPattern::without_motion(), state_token: Some(StateTokenConfig { state_dim: STATE }), ..config() }
}

fn random(n: usize, seed: u64, std: f32) -> Vec<f32> {
    let mut v = vec![0.0; n];
    InitRng::new(seed).normal(&mut v, std);
    v
}

/// One batch of inputs, every tensor random.
struct Batch {
    current: Vec<f32>,
    future: Vec<f32>,
    sigma_video: Vec<f32>,
    history: Vec<f32>,
    noisy_motion: Vec<f32>,
    sigma_motion: Vec<f32>,
    actions: Vec<f32>,
    sigma_action: Vec<f32>,
    text: Vec<f32>,
    mask: Vec<bool>,
}

impl Batch {
    fn new(c: &WamConfig, seed: u64) -> Batch {
        let cells = c.latent.height * c.latent.width * c.video.in_channels;
        let m = c.motion.as_ref().unwrap();
        Batch {
            current: random(B * cells, seed, 1.0),
            future: random(B * c.latent.future_frames * cells, seed + 1, 1.0),
            sigma_video: vec![0.7, 0.2],
            history: random(B * m.history * m.motion_dim, seed + 2, 1.0),
            noisy_motion: random(B * m.future * m.motion_dim, seed + 3, 1.0),
            sigma_motion: vec![0.4, 0.9],
            actions: random(B * c.action.steps * c.action.action_dim, seed + 4, 1.0),
            sigma_action: vec![0.6, 0.1],
            text: random(B * L * c.action.text_dim, seed + 5, 1.0),
            mask: vec![true, true, true, true, true, true, false, false],
        }
    }

    fn text(&self) -> TextInputs<'_> {
        TextInputs { tokens: &self.text, mask: &self.mask, len: L }
    }

    fn motion(&self) -> MotionInputs<'_> {
        MotionInputs { batch: B, history: &self.history, noisy_future: &self.noisy_motion, sigma: &self.sigma_motion }
    }

    fn action(&self) -> ActionInputs<'_> {
        ActionInputs { batch: B, noisy_actions: &self.actions, sigma: &self.sigma_action }
    }

    fn inputs(&self) -> WamInputs<'_> {
        WamInputs { batch: B, current: &self.current, future: &self.future, sigma_video: &self.sigma_video, motion: Some(self.motion()), action: self.action() }
    }
}

fn model(c: WamConfig) -> (WorldActionModel, ParamStore) {
    let mut store = ParamStore::new();
    let m = WorldActionModel::new(c, &mut store).unwrap();
    m.init(&mut store, 3);
    // Wan zero-initializes its output head; make every tensor matter.
    let noise = random(store.data.len(), 17, 0.02);
    store.data.iter_mut().zip(noise).for_each(|(v, n)| *v += n);
    (m, store)
}

/// (video, motion, action) velocities of the training pass.
fn train_pass(m: &WorldActionModel, store: &ParamStore, x: &Batch) -> (Vec<f32>, Vec<f32>, Vec<f32>, WamActs) {
    let mut a = WamActs::default();
    m.encode_text(store.values(), &x.text(), None, B, &mut a);
    m.forward(store.values(), &x.inputs(), &mut a);
    (a.video_future.out.clone(), a.motion.velocity().to_vec(), a.action.velocity().to_vec(), a)
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn future_video_never_reaches_motion_or_action() {
    let c = config();
    let (m, mut store) = model(c.clone());
    let mut x = Batch::new(&c, 1);
    let (video, motion, action, a) = train_pass(&m, &store, &x);

    // Replaced by noise: motion and action do not move; the video prediction does.
    let original = x.future.clone();
    x.future = random(x.future.len(), 99, 3.0);
    let (video2, motion2, action2, _) = train_pass(&m, &store, &x);
    assert!(max_diff(&motion, &motion2) <= 1e-6 && max_diff(&action, &action2) <= 1e-6);
    assert!(max_diff(&video, &video2) > 1e-2);
    x.future = original;

    // Absent: the deployment path (V0 once, then motion and action over its cached keys).
    let mut d = WamActs::default();
    m.encode_text(store.values(), &x.text(), None, B, &mut d);
    m.prefill(store.values(), B, &x.current, &mut d);
    m.denoise(store.values(), Some(&x.motion()), &x.action(), &mut d);
    let (dm, da) = (max_diff(&motion, d.motion.velocity()), max_diff(&action, d.action.velocity()));
    println!("deployment vs training: motion {dm:.1e}, action {da:.1e}");
    assert!(dm <= 1e-6 && da <= 1e-6, "motion {dm}, action {da}");

    // Backward: with no loss on the video, the future latents get exactly zero gradient.
    let mut s = WamScratch::default();
    store.zero_grad();
    let (p, mut g) = store.split();
    let (wm, wa) = (random(motion.len(), 5, 1.0), random(action.len(), 6, 1.0));
    let zero_video = vec![0.0; video.len()];
    m.backward(p, &mut g, &a, &WamOutputGrads { video: &zero_video, motion: Some(&wm), action: &wa }, &mut s);
    assert!(s.d_future_latents().iter().all(|&v| v == 0.0));
    // ... and with a video loss they get some (the check above is not vacuous).
    store.zero_grad();
    let (p, mut g) = store.split();
    m.backward(p, &mut g, &a, &WamOutputGrads { video: &random(video.len(), 7, 1.0), motion: Some(&wm), action: &wa }, &mut s);
    assert!(s.d_future_latents().iter().any(|&v| v != 0.0));
}

#[test]
fn without_motion_to_action_the_action_ignores_the_motion() {
    let mut c = config();
    c.attention = AttentionPattern::without_motion_to_action();
    let (m, store) = model(c.clone());
    let mut x = Batch::new(&c, 2);
    let (_, motion, action, _) = train_pass(&m, &store, &x);
    x.noisy_motion = random(x.noisy_motion.len(), 50, 1.0);
    x.history = random(x.history.len(), 51, 1.0);
    let (_, motion2, action2, _) = train_pass(&m, &store, &x);
    assert!(max_diff(&action, &action2) <= 1e-6);
    assert!(max_diff(&motion, &motion2) > 1e-2);
    // With the paper's pattern the action does depend on the motion.
    let (m, store) = model(config());
    let x = Batch::new(&c, 2);
    let (_, _, a1, _) = train_pass(&m, &store, &x);
    let x2 = Batch { noisy_motion: random(x.noisy_motion.len(), 50, 1.0), ..Batch::new(&c, 2) };
    let (_, _, a2, _) = train_pass(&m, &store, &x2);
    assert!(max_diff(&a1, &a2) > 1e-4);
}

#[test]
fn gradients_match_finite_differences() {
    let c = config();
    let (m, mut store) = model(c.clone());
    let x = Batch::new(&c, 3);
    let (video, motion, action, a) = train_pass(&m, &store, &x);
    let (wv, wm, wa) = (random(video.len(), 8, 1.0), random(motion.len(), 9, 1.0), random(action.len(), 10, 1.0));
    let loss = |store: &ParamStore| -> f64 {
        let (v, mo, ac, _) = train_pass(&m, store, &x);
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum::<f64>();
        dot(&v, &wv) + dot(&mo, &wm) + dot(&ac, &wa)
    };
    store.zero_grad();
    let mut s = WamScratch::default();
    let (p, mut g) = store.split();
    m.backward(p, &mut g, &a, &WamOutputGrads { video: &wv, motion: Some(&wm), action: &wa }, &mut s);
    let grad = store.grad.clone();
    let h = 1e-2f32;
    let mut checked = [0usize; 3];
    for (k, prefix) in ["video.", "motion.", "action."].iter().enumerate() {
        let entries: Vec<_> = store.entries().iter().filter(|e| e.name.starts_with(prefix)).cloned().collect();
        for e in entries.iter().step_by(3) {
            let i = e.offset + (e.len * 7 / 13);
            store.data[i] += h;
            let up = loss(&store);
            store.data[i] -= 2.0 * h;
            let dn = loss(&store);
            store.data[i] += h;
            let fd = (up - dn) / (2.0 * h as f64);
            assert!((fd - grad[i] as f64).abs() < 2e-2 * (1.0 + fd.abs()), "{} [{i}]: {} vs {fd}", e.name, grad[i]);
            checked[k] += 1;
        }
    }
    println!("checked parameters per expert: {checked:?}");
}

#[test]
fn configs_that_cannot_be_joined_are_errors_naming_the_field() {
    let err = |c: WamConfig| WorldActionModel::new(c, &mut ParamStore::new()).unwrap_err().to_string();
    let mut c = config();
    c.motion.as_mut().unwrap().depth = 3;
    let e = err(c);
    assert!(e.starts_with("motion.depth:") && e.contains("video") && e.contains("motion"), "{e}");
    let mut c = config();
    c.action.heads = 4;
    c.action.head_dim = 8;
    assert!(err(c).starts_with("action.heads:"));
    let mut c = config();
    c.attention.0.insert("motion".into(), vec!["motion".into(), "gripper".into()]);
    let e = err(c);
    assert!(e.starts_with("attention.motion:") && e.contains("gripper"), "{e}");
    let mut c = config();
    c.attention.0.get_mut("action").unwrap().push("video_future".into());
    assert!(err(c).starts_with("attention.action:"));
    let mut c = config();
    c.attention.0.remove("action");
    assert!(err(c).starts_with("attention.action:"));
    let mut c = config();
    c.motion = None;
    let e = err(c);
    assert!(e.starts_with("attention.") && e.contains("\"motion\" is not a stream of this model"), "the paper's pattern names a motion stream: {e}");
}

#[test]
fn parameter_counts() {
    let c = WamConfig::cpu();
    let mut store = ParamStore::new();
    WorldActionModel::new(c.clone(), &mut store).unwrap();
    assert_eq!(store.len(), c.param_count());
    println!("cpu preset: {} parameters", c.param_count());
}

#[test]
fn query_flops_count_the_products_of_one_block_by_hand() {
    // One block per expert, no motion: V0 of 4 tokens, 8 action steps; widths 2, inner 2, FFN 4.
    let mut c = config();
    c.motion = None;
    c.attention = AttentionPattern::without_motion();
    c.video = VideoExpertConfig { in_channels: 1, out_channels: 1, patch: [1, 1, 1], dim: 2, depth: 1, heads: 1, head_dim: 2, ffn_dim: 4, text_len: 3, ..c.video };
    c.action = ActionExpertConfig { steps: 8, action_dim: 1, dim: 2, depth: 1, heads: 1, head_dim: 2, ffn_dim: 4, ..c.action };
    // video: patch 4*1*2 = 8 MACs; block: qkvo 4*4*2*2 = 64, scores+PV 2*4*4*2 = 64, cross q,o 2*4*2*2 = 32,
    // cross scores+PV 2*4*3*2 = 48, text k,v 2*3*2*2 = 24, FFN 2*4*2*4 = 64: 296 MACs.
    // action (8 rows, 12 keys): qkvo 128, attention 2*8*12*2 = 384, cross q,o 64, cross attention 96,
    // text k,v 24, FFN 128, in and out 2*8*2 = 32: 856 MACs per step.
    let want = 2.0 * (8.0 + 296.0 + 2.0 * 856.0);
    assert_eq!(c.query_flops(4, 3, 2), want);
}

/// (video, action) velocities of the FastWAM-like model's training pass with `state (B, STATE)`.
fn fastwam_pass(m: &WorldActionModel, store: &ParamStore, x: &Batch, state: &[f32]) -> (Vec<f32>, Vec<f32>, WamActs) {
    let mut a = WamActs::default();
    m.encode_text(store.values(), &x.text(), Some(state), B, &mut a);
    m.forward(store.values(), &WamInputs { motion: None, ..x.inputs() }, &mut a);
    (a.video_future.out.clone(), a.action.velocity().to_vec(), a)
}

#[test]
fn the_fastwam_model_has_no_motion_and_reads_the_state_token() {
    let c = fastwam_config();
    let (m, mut store) = model(c.clone());
    assert!(m.motion.is_none() && store.entries().iter().all(|e| !e.name.starts_with("motion.")));
    let names: Vec<&str> = m.parts().iter().map(|(n, _)| *n).collect();
    assert_eq!(names, ["video", "action", "state_token"]);
    assert_eq!(store.entries().iter().filter(|e| e.name.starts_with("state_token.")).map(|e| e.len).sum::<usize>(), (STATE + 1) * 12);
    assert_eq!(store.len(), c.param_count());

    // The state reaches the video and the action.
    let x = Batch::new(&config(), 4);
    let state = random(B * STATE, 40, 1.0);
    let (video, action, a) = fastwam_pass(&m, &store, &x, &state);
    let (video2, action2, _) = fastwam_pass(&m, &store, &x, &random(B * STATE, 41, 1.0));
    assert!(max_diff(&action, &action2) > 1e-4 && max_diff(&video, &video2) > 1e-4);

    // Deployment (V0 once, then the action over its cache) equals the training pass.
    let mut d = WamActs::default();
    m.encode_text(store.values(), &x.text(), Some(&state), B, &mut d);
    m.prefill(store.values(), B, &x.current, &mut d);
    m.denoise(store.values(), None, &x.action(), &mut d);
    assert!(max_diff(&action, d.action.velocity()) <= 1e-6);

    // The state token's gradient against finite differences, the video's loss apart from the
    // action's (the video's reaches the token through V0's and V1:H's text, the action's through
    // its own and V0's), each within 2 % of its largest component.
    let entries: Vec<_> = store.entries().iter().filter(|e| e.name.starts_with("state_token.")).cloned().collect();
    let h = 1e-2f32;
    for (wv, wa) in [(random(video.len(), 42, 1.0), vec![0.0; action.len()]), (vec![0.0; video.len()], random(action.len(), 43, 1.0))] {
        let loss = |store: &ParamStore| -> f64 {
            let (v, ac, _) = fastwam_pass(&m, store, &x, &state);
            v.iter().zip(&wv).chain(ac.iter().zip(&wa)).map(|(x, y)| *x as f64 * *y as f64).sum()
        };
        store.zero_grad();
        let (p, mut g) = store.split();
        m.backward(p, &mut g, &a, &WamOutputGrads { video: &wv, motion: None, action: &wa }, &mut WamScratch::default());
        let grad = store.grad.clone();
        let mut pairs = vec![];
        for e in &entries {
            for i in (e.offset..e.offset + e.len).step_by(5) {
                store.data[i] += h;
                let up = loss(&store);
                store.data[i] -= 2.0 * h;
                let dn = loss(&store);
                store.data[i] += h;
                pairs.push((e.name.clone(), i, grad[i] as f64, (up - dn) / (2.0 * h as f64)));
            }
        }
        let scale = pairs.iter().map(|p| p.3.abs()).fold(0.0, f64::max);
        assert!(scale > 1e-4, "the loss reaches the state token: {scale}");
        for (name, i, an, fd) in &pairs {
            assert!((an - fd).abs() < 2e-2 * scale, "{name} [{i}]: {an} vs {fd} (largest {scale})");
        }
    }
}

#[test]
fn the_paper_model_has_no_state_input() {
    let (m, store) = model(config());
    assert!(m.state_token.is_none() && store.entries().iter().all(|e| !e.name.starts_with("state_token.")));
    let x = Batch::new(&config(), 5);
    let (_, _, action, _) = train_pass(&m, &store, &x);
    let mut a = WamActs::default();
    m.encode_text(store.values(), &x.text(), Some(&random(B * STATE, 44, 1.0)), B, &mut a);
    m.forward(store.values(), &x.inputs(), &mut a);
    assert_eq!(action, a.action.velocity());
    // A config with both the motion stream and the state token is refused, by the field.
    let c = WamConfig { state_token: Some(StateTokenConfig { state_dim: STATE }), ..config() };
    let e = WorldActionModel::new(c, &mut ParamStore::new()).unwrap_err().to_string();
    assert!(e.starts_with("state_token:"), "{e}");
}
