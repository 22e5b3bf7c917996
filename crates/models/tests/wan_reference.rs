//! The Video Expert against Wan2.2's own `WanModel` (wheel `wan22==2.2.11`): weights, inputs,
//! output, the input gradient and every parameter gradient exported by
//! `scripts/reference/export_wan_fixture.py` for a tiny TI2V config (2 blocks, D 48, 2 x 24
//! heads, per-token timesteps with the first latent frame at t = 0, one text zero-padded).

use std::path::Path;

use wbwam_engine::params::{read_f32_into, ParamStore};
use wbwam_models::video_expert::{LatentGrid, VideoActs, VideoExpert, VideoExpertConfig, VideoInputs, VideoScratch};

const FIXTURE: &str = "tests/fixtures/wan_tiny.safetensors";

fn tensor(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f32> {
    let t = st.tensor(name).unwrap_or_else(|_| panic!("fixture lacks {name}"));
    let mut out = vec![0.0; t.data().len() / 4];
    read_f32_into(t.data(), &mut out);
    out
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn forward_and_gradients_match_wan() {
    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE)).expect("fixture is in the repo");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let c: serde_json::Value = serde_json::from_str(&meta.metadata().as_ref().unwrap()["config"]).unwrap();
    let u = |k: &str| c[k].as_u64().unwrap() as usize;
    let patch: Vec<usize> = c["patch_size"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let config = VideoExpertConfig {
        in_channels: u("in_dim"),
        out_channels: u("out_dim"),
        patch: [patch[0], patch[1], patch[2]],
        dim: u("dim"),
        depth: u("num_layers"),
        heads: u("num_heads"),
        head_dim: u("dim") / u("num_heads"),
        ffn_dim: u("ffn_dim"),
        text_dim: u("text_dim"),
        text_len: u("text_len"),
        freq_dim: u("freq_dim"),
        rope_theta: 10000.0,
        eps: c["eps"].as_f64().unwrap() as f32,
    };
    let mut store = ParamStore::new();
    let model = VideoExpert::new(config.clone(), &mut store).unwrap();
    store.load_prefixed(&bytes, Path::new(FIXTURE), "param.").unwrap();
    assert_eq!(store.len(), config.param_count());

    let x = tensor(&st, "input.x");
    let t = tensor(&st, "input.t");
    let grid = LatentGrid { frames: 3, height: 4, width: 4 };
    let batch = 2;
    let per_frame = 4;
    // Per-token t (times 1000) -> one flow time per latent frame.
    let sigma: Vec<f32> = (0..batch * grid.frames).map(|i| t[(i / 3) * 12 + (i % 3) * per_frame] / 1000.0).collect();
    assert_eq!(&sigma[..3], &[0.0, 0.9, 0.9]);
    let inputs = VideoInputs { batch, grid, latents: &x, sigma: &sigma, first_frame: 0 };
    let mut acts = VideoActs::default();
    model.encode_text(store.values(), &tensor(&st, "input.context"), batch, &mut acts);
    model.forward(store.values(), &inputs, &mut acts);
    let want = tensor(&st, "output.out");
    let d_out = max_abs_diff(&acts.out, &want);
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    println!("output: max |diff| {d_out:.2e} (max |out| {scale:.2})");
    assert!(d_out < 1e-4, "output differs by {d_out}");

    let w = tensor(&st, "input.w");
    store.zero_grad();
    let mut scratch = VideoScratch::default();
    let (p, mut g) = store.split();
    model.backward(p, &mut g, &inputs, &acts, &w, &mut scratch);
    let dx = max_abs_diff(&scratch.d_latents, &tensor(&st, "grad.x"));
    println!("d(latents): max |diff| {dx:.2e}");
    assert!(dx < 1e-4, "input gradient differs by {dx}");
    let mut worst = (0.0f32, String::new());
    for e in store.entries() {
        let want = tensor(&st, &format!("grad.{}", e.name));
        let got = store.grad(store.id(&e.name).unwrap());
        let m = max_abs_diff(got, &want) / (1.0 + want.iter().fold(0.0f32, |m, v| m.max(v.abs())));
        if m > worst.0 {
            worst = (m, e.name.clone());
        }
    }
    println!("parameter gradients: worst relative max |diff| {:.2e} ({})", worst.0, worst.1);
    assert!(worst.0 < 1e-4, "{} gradient differs by {}", worst.1, worst.0);
}

#[test]
fn the_5b_preset_has_the_real_models_parameter_count() {
    // WanModel(ti2v 5B) built on torch's meta device: 4,999,787,712 (WAN_SEMANTICS.md, 10).
    assert_eq!(VideoExpertConfig::preset("wan2.2-ti2v-5b").unwrap().param_count(), 4_999_787_712);
    let cpu = VideoExpertConfig::preset("cpu").unwrap();
    let mut store = ParamStore::new();
    VideoExpert::new(cpu.clone(), &mut store).unwrap();
    assert_eq!(store.len(), cpu.param_count());
}

#[test]
fn a_dim_that_is_not_heads_times_head_dim_is_an_error_naming_the_field() {
    let bad = VideoExpertConfig { dim: 100, ..VideoExpertConfig::preset("cpu").unwrap() };
    let err = VideoExpert::new(bad, &mut ParamStore::new()).unwrap_err().to_string();
    assert!(err.starts_with("video.dim:"), "{err}");
}
