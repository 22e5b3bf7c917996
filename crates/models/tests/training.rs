//! Shapes through every block, and the loss falling when the model fits one fixed batch.

use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionActs, MotionExpert, MotionExpertConfig, MotionInputs, MotionScratch, TextInputs};

fn config() -> MotionExpertConfig {
    // inner width (3 x 8 = 24) differs from D (32) on purpose.
    MotionExpertConfig { dim: 32, depth: 2, heads: 3, head_dim: 8, ffn_dim: 48, text_dim: 12, ..MotionExpertConfig::preset("tiny").unwrap() }
}

struct Batch {
    history: Vec<f32>,
    future: Vec<f32>,
    text: Vec<f32>,
    mask: Vec<bool>,
}

fn batch(c: &MotionExpertConfig, b: usize, l: usize, seed: u64) -> Batch {
    let mut rng = InitRng::new(seed);
    let mut history = vec![0.0; b * c.history * c.motion_dim];
    let mut future = vec![0.0; b * c.future * c.motion_dim];
    let mut text = vec![0.0; b * l * c.text_dim];
    rng.normal(&mut history, 1.0);
    rng.normal(&mut future, 1.0);
    rng.normal(&mut text, 1.0);
    let mask = (0..b * l).map(|i| i % l < 1 + (i / l) % l).collect();
    Batch { history, future, text, mask }
}

#[test]
fn shapes_through_the_model_for_several_batch_and_text_sizes() {
    let c = config();
    let mut store = ParamStore::new();
    let model = MotionExpert::new(c.clone(), &mut store);
    model.init(&mut store, 1);
    assert_eq!(store.len(), c.param_count());
    let mut acts = MotionActs::default();
    let mut scratch = MotionScratch::default();
    for (b, l) in [(1, 1), (3, 5), (2, 32)] {
        let x = batch(&c, b, l, 7);
        let sigma = vec![0.5; b];
        model.encode_text(store.values(), &TextInputs { tokens: &x.text, mask: &x.mask, len: l }, b, &mut acts);
        model.forward(store.values(), &MotionInputs { batch: b, history: &x.history, noisy_future: &x.future, sigma: &sigma }, &mut acts);
        assert_eq!(acts.velocity().len(), b * c.future * c.motion_dim, "velocity is (B, 32, 63)");
        assert!(acts.velocity().iter().all(|v| v.is_finite()));
        store.zero_grad();
        let (p, mut g) = store.split();
        model.backward(p, &mut g, &acts, &vec![1e-3; acts.velocity().len()], &mut scratch);
        assert_eq!(store.grad.len(), store.data.len());
        assert!(store.grad.iter().all(|v| v.is_finite()));
        // Every block's modulation table receives gradient (each sublayer is on the path).
        for blk in &model.blocks {
            assert!(store.grad(blk.modulation).iter().any(|&v| v != 0.0));
        }
    }
}

#[test]
fn padded_text_does_not_change_the_output() {
    let c = config();
    let mut store = ParamStore::new();
    let model = MotionExpert::new(c.clone(), &mut store);
    model.init(&mut store, 2);
    let (b, l) = (2, 6);
    let mut x = batch(&c, b, l, 3);
    let sigma = vec![0.3, 0.8];
    let run = |x: &Batch| {
        let mut acts = MotionActs::default();
        model.encode_text(store.values(), &TextInputs { tokens: &x.text, mask: &x.mask, len: l }, b, &mut acts);
        model.forward(store.values(), &MotionInputs { batch: b, history: &x.history, noisy_future: &x.future, sigma: &sigma }, &mut acts);
        acts.velocity().to_vec()
    };
    let before = run(&x);
    for (i, m) in x.mask.clone().iter().enumerate() {
        if !m {
            x.text[i * c.text_dim..(i + 1) * c.text_dim].fill(1e3);
        }
    }
    assert_eq!(before, run(&x));
}

#[test]
fn loss_falls_on_a_fixed_batch() {
    let c = config();
    let mut store = ParamStore::new();
    let model = MotionExpert::new(c.clone(), &mut store);
    model.init(&mut store, 3);
    let (b, l) = (8, 4);
    let x = batch(&c, b, l, 11);
    // Fixed flow times and noise: the model can drive this one batch's loss down.
    let sigma: Vec<f32> = (0..b).map(|i| (i as f32 + 0.5) / b as f32).collect();
    let mut eps = vec![0.0; x.future.len()];
    InitRng::new(5).normal(&mut eps, 1.0);
    let per = c.future * c.motion_dim;
    let (mut x_sigma, mut target) = (vec![0.0; eps.len()], vec![0.0; eps.len()]);
    for i in 0..b {
        let r = i * per..(i + 1) * per;
        flow::interpolate(&x.future[r.clone()], &eps[r.clone()], sigma[i], &mut x_sigma[r.clone()]);
        flow::target(&x.future[r.clone()], &eps[r.clone()], &mut target[r]);
    }
    let mut opt = AdamW::new(store.len(), 0.9, 0.95, 0.0);
    let (mut acts, mut scratch) = (MotionActs::default(), MotionScratch::default());
    let mut losses = vec![];
    for _ in 0..60 {
        model.encode_text(store.values(), &TextInputs { tokens: &x.text, mask: &x.mask, len: l }, b, &mut acts);
        model.forward(store.values(), &MotionInputs { batch: b, history: &x.history, noisy_future: &x_sigma, sigma: &sigma }, &mut acts);
        let mut d = vec![0.0; target.len()];
        losses.push(flow::mse_with_grad(acts.velocity(), &target, &mut d));
        store.zero_grad();
        let (p, mut g) = store.split();
        model.backward(p, &mut g, &acts, &d, &mut scratch);
        clip_grad_norm(&mut store.grad, 1.0);
        opt.update(&mut store.data, &store.grad, 3e-3);
    }
    println!("loss {} -> {}", losses[0], losses[59]);
    assert!(losses[59] < 0.5 * losses[0], "{losses:?}");
}
