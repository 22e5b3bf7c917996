//! The Motion Expert against the PyTorch reference: weights, inputs, velocity, loss, every
//! gradient and a 4-step sample exported by `scripts/reference/export_fixture.py` for a tiny
//! config (inner width 24 != D 32, padded text filled with 1e3, perturbed norm weights).

use std::path::Path;

use wbwam_engine::params::{read_f32_into, ParamStore};
use wbwam_models::flow;
use wbwam_models::motion_expert::{MotionActs, MotionExpert, MotionExpertConfig, MotionInputs, MotionScratch, TextInputs};

const FIXTURE: &str = "tests/fixtures/motion_expert_tiny.safetensors";

struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    fn load() -> Fixture {
        Fixture { bytes: std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE)).expect("fixture is in the repo") }
    }

    fn st(&self) -> safetensors::SafeTensors<'_> {
        safetensors::SafeTensors::deserialize(&self.bytes).unwrap()
    }

    fn tensor(&self, name: &str) -> Vec<f32> {
        let st = self.st();
        let t = st.tensor(name).unwrap_or_else(|_| panic!("fixture lacks {name}"));
        let mut out = vec![0.0; t.data().len() / 4];
        read_f32_into(t.data(), &mut out);
        out
    }

    fn config(&self) -> MotionExpertConfig {
        let (_, meta) = safetensors::SafeTensors::read_metadata(&self.bytes).unwrap();
        let meta = meta.metadata().as_ref().unwrap();
        let c: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
        let u = |k: &str| c[k].as_u64().unwrap() as usize;
        MotionExpertConfig {
            motion_dim: u("motion_dim"),
            history: u("hist_len"),
            future: u("fut_len"),
            dim: u("dim"),
            depth: u("depth"),
            heads: u("num_heads"),
            head_dim: u("head_dim"),
            ffn_dim: u("ffn_dim"),
            text_dim: u("text_dim"),
            freq_dim: u("freq_dim"),
            rope_theta: c["rope_theta"].as_f64().unwrap(),
            time_scale: c["time_scale"].as_f64().unwrap() as f32,
            eps: c["eps"].as_f64().unwrap() as f32,
        }
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

struct Setup {
    model: MotionExpert,
    store: ParamStore,
    fx: Fixture,
    batch: usize,
    text_len: usize,
}

fn setup() -> Setup {
    let fx = Fixture::load();
    let cfg = fx.config();
    let mut store = ParamStore::new();
    let model = MotionExpert::new(cfg.clone(), &mut store);
    store.load_prefixed(&fx.bytes, Path::new(FIXTURE), "param.").unwrap();
    let n_fixture_params = fx.st().names().iter().filter(|n| n.starts_with("param.")).count();
    assert_eq!(store.entries().len(), n_fixture_params, "every reference parameter has a Rust counterpart");
    assert_eq!(store.len(), cfg.param_count());
    let batch = fx.tensor("input.sigma").len();
    let text_len = fx.tensor("input.mask").len() / batch;
    Setup { model, store, fx, batch, text_len }
}

#[test]
fn velocity_loss_and_gradients_match_the_reference() {
    let Setup { model, mut store, fx, batch, text_len } = setup();
    let (hist, fut, eps, sigma) = (fx.tensor("input.hist"), fx.tensor("input.fut"), fx.tensor("input.eps"), fx.tensor("input.sigma"));
    let text = fx.tensor("input.text");
    let mask: Vec<bool> = fx.tensor("input.mask").iter().map(|&m| m > 0.5).collect();
    let per = fut.len() / batch;
    let mut x_sigma = vec![0.0; fut.len()];
    let mut target = vec![0.0; fut.len()];
    for b in 0..batch {
        let r = b * per..(b + 1) * per;
        flow::interpolate(&fut[r.clone()], &eps[r.clone()], sigma[b], &mut x_sigma[r.clone()]);
        flow::target(&fut[r.clone()], &eps[r.clone()], &mut target[r]);
    }
    let mut acts = MotionActs::default();
    let text_in = TextInputs { tokens: &text, mask: &mask, len: text_len };
    model.encode_text(store.values(), &text_in, batch, &mut acts);
    model.forward(store.values(), &MotionInputs { batch, history: &hist, noisy_future: &x_sigma, sigma: &sigma }, &mut acts);
    let dv = max_abs_diff(acts.velocity(), &fx.tensor("output.velocity"));
    println!("velocity max |diff| = {dv:.2e}");
    assert!(dv < 1e-4, "velocity differs by {dv}");

    let mut d_vel = vec![0.0; fut.len()];
    let loss = flow::mse_with_grad(acts.velocity(), &target, &mut d_vel);
    let want_loss = fx.tensor("output.loss")[0];
    println!("loss {loss} vs reference {want_loss}");
    assert!((loss - want_loss).abs() < 1e-4);

    store.zero_grad();
    let mut scratch = MotionScratch::default();
    let (p, mut g) = store.split();
    model.backward(p, &mut g, &acts, &d_vel, &mut scratch);
    let mut worst = (0.0f32, String::new());
    for e in store.entries() {
        let want = fx.tensor(&format!("grad.{}", e.name));
        let got = &store.grad[e.offset..e.offset + e.len];
        let diff = max_abs_diff(got, &want);
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(diff < 1e-4, "grad of {} differs by {diff} (max |grad| {scale})", e.name);
        if diff > worst.0 {
            worst = (diff, e.name.clone());
        }
    }
    println!("worst gradient max |diff| = {:.2e} ({})", worst.0, worst.1);
}

#[test]
fn four_step_sample_matches_the_reference() {
    let Setup { model, store, fx, batch, text_len } = setup();
    let hist = fx.tensor("input.hist");
    let text = fx.tensor("input.text");
    let mask: Vec<bool> = fx.tensor("input.mask").iter().map(|&m| m > 0.5).collect();
    let mut x = fx.tensor("sample.noise");
    let mut acts = MotionActs::default();
    model.encode_text(store.values(), &TextInputs { tokens: &text, mask: &mask, len: text_len }, batch, &mut acts);
    flow::sample_euler(&mut x, 4, |x_sigma, sigma_i, v| {
        let sigma = vec![sigma_i; batch];
        model.forward(store.values(), &MotionInputs { batch, history: &hist, noisy_future: x_sigma, sigma: &sigma }, &mut acts);
        v.copy_from_slice(acts.velocity());
    });
    let d = max_abs_diff(&x, &fx.tensor("output.sample"));
    println!("sample max |diff| = {d:.2e}");
    assert!(d < 1e-4);
}

#[test]
fn parameter_counts_equal_the_reference() {
    let count = |n: &str| MotionExpertConfig::preset(n).unwrap().param_count();
    assert_eq!(count("reference-train"), 7_132_223);
    assert_eq!(count("reference-infer"), 128_997_439);
    assert_eq!(count("paper"), 446_238_783);
    // The analytic count equals what registration allocates.
    let mut store = ParamStore::new();
    MotionExpert::new(MotionExpertConfig::preset("reference-train").unwrap(), &mut store);
    assert_eq!(store.len(), 7_132_223);
}
