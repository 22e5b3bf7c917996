//! The fixtures of the Stage II tests: small in-memory demonstrations (random frames through a
//! fitted codec, a tiny Stage I checkpoint, an untrained G_e) and the exact-resume check.

use std::path::{Path, PathBuf};

use wbwam_adapter::checkpoint::{AdapterCheckpoint, CheckpointConfig, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
use wbwam_adapter::normalize::{Normalizer as AdapterNormalizer, ZScore};
use wbwam_engine::optim::AdamW;
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterConfig};
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::MotionExpert;
use wbwam_stage1::batch::{FutureTarget, Normalizer};
use wbwam_stage1::config::Stage1Config;
use wbwam_stage2::config::Stage2Config;
use wbwam_stage2::data::{ColumnStats, Demos, Episode, EpisodeParts, Split};
use wbwam_stage2::train::PostTrainer;
use wbwam_text::{TextEmbedding, TextEncoder, TextError};
use wbwam_train::Trainer as _;
use wbwam_video::codec::{PcaCodec, PcaCodecConfig, PcaFitter, VideoCodec};

const SIDE: usize = 32;
const TEXT_DIM: usize = 8;

/// Token `i` of a text is a hash-seeded vector: different texts differ, no model is fetched.
pub struct HashEncoder;

impl TextEncoder for HashEncoder {
    fn name(&self) -> &str {
        "hash-test"
    }
    fn dim(&self) -> usize {
        TEXT_DIM
    }
    fn encode(&self, texts: &[&str]) -> Result<Vec<TextEmbedding>, TextError> {
        Ok(texts
            .iter()
            .map(|t| {
                let words: Vec<&str> = t.split_whitespace().take(6).collect();
                let tokens = words.iter().flat_map(|w| {
                    let h = w.bytes().fold(1469598103934665603u64, |h, b| (h ^ b as u64).wrapping_mul(1099511628211));
                    (0..TEXT_DIM).map(move |k| ((h >> (k * 8)) & 0xff) as f32 / 128.0 - 1.0)
                });
                TextEmbedding { tokens: tokens.collect(), len: words.len() }
            })
            .collect())
    }
}

fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut v = vec![0.0; n];
    InitRng::new(seed).normal(&mut v, 1.0);
    v
}

/// Smooth random frames, so the codec has structure to find.
fn frames(n: usize, seed: u64) -> Vec<Vec<u8>> {
    let phase = random(4, seed);
    (0..n)
        .map(|f| (0..SIDE * SIDE * 3).map(|i| (128.0 + 90.0 * ((i % 97) as f32 * 0.07 + f as f32 * 0.05 * phase[i % 4]).sin()) as u8).collect())
        .collect()
}

/// Writes the codec, a tiny Stage I checkpoint and G_e into `dir`; returns the demos, the config
/// (the full model, 6 steps of batch 4) and the codec.
pub fn fixtures(dir: &Path) -> (Demos, Stage2Config, PcaCodec) {
    let mut fitter = PcaFitter::new(&PcaCodecConfig { image_size: SIDE, max_current_patches: 2048, max_group_patches: 1024, ..PcaCodecConfig::default() }, 0).unwrap();
    for s in 0..3 {
        fitter.add_episode(&frames(40, s)).unwrap();
    }
    let (codec, _) = fitter.finish().unwrap();
    codec.save(&dir.join("codec.safetensors")).unwrap();

    let s1 = Stage1Config::parse(&format!("[model]\npreset = \"tiny\"\nheads = 2\nhead_dim = 16\ntext_dim = {TEXT_DIM}\n[data]\ncorpus = \"c\"\nencoder = \"hash-test\"\n[train]\nsteps = 1\nout = \"o\"\n"), &dir.join("s1.toml")).unwrap();
    let mut store = ParamStore::new();
    let motion = MotionExpert::new(s1.model_config().unwrap(), &mut store);
    motion.init(&mut store, 5);
    let normalizer = Normalizer { mean: vec![0.0; 63], std: vec![0.5; 63], target: FutureTarget::Delta, future_scale: vec![0.1; 63] };
    let state = wbwam_stage1::checkpoint::TrainState { step: 1, seed: 0, windows_drawn: 0, encoder: "hash-test".into(), corpus: "c".into() };
    wbwam_stage1::checkpoint::save(&dir.join("stage1"), &s1, &motion, &store, &AdamW::new(store.len(), 0.9, 0.95, 0.0), &normalizer, &state).unwrap();

    let names: Vec<String> = (0..29).map(|j| format!("joint_{j}")).collect();
    let mut astore = ParamStore::new();
    let adapter = Adapter::new(AdapterConfig::paper(29), &mut astore);
    adapter.init(&mut astore, 1);
    let g_e = AdapterCheckpoint {
        config: CheckpointConfig { format: CHECKPOINT_FORMAT.into(), format_version: CHECKPOINT_VERSION, robot: "g1".into(), joint_names: names, model: adapter.config, train: Default::default(), step: 0, pairs: "p".into() },
        model: adapter,
        store: astore,
        normalizer: AdapterNormalizer { min_std: 1e-3, frames: 1, input: ZScore { mean: vec![0.0; 29], std: vec![1.0; 29] }, output: ZScore { mean: vec![0.0; 63], std: vec![0.3; 63] } },
    };
    g_e.save(&dir.join("adapter")).unwrap();

    let instructions = vec!["pick up the red cube".to_string(), "kneel and store the blue toy".to_string()];
    let embeddings = HashEncoder.encode(&[&instructions[0], &instructions[1]]).unwrap();
    let episodes = (0..3)
        .map(|e| {
            let n = 50 + 7 * e;
            let states = random(n * 36, 10 + e as u64);
            let joints: Vec<f32> = states.chunks_exact(36).flat_map(|r| r[..29].iter().map(|x| 0.3 * x).collect::<Vec<_>>()).collect();
            let parts = EpisodeParts { task: 0, index: e, instruction: e % 2, split: if e == 2 { Split::Heldout } else { Split::Train }, states, motion: g_e.apply(&joints).unwrap(), actions: random(n * 34, 20 + e as u64) };
            Episode::new(parts, &frames(n, 30 + e as u64), &codec, 2).unwrap()
        })
        .collect();
    let action_names = (0..34).map(|j| if j == 14 { "grip_left".into() } else if j == 33 { "mode".into() } else { format!("a{j}") }).collect();
    let joints = ColumnStats { names: (0..29).map(|j| format!("joint_{j}")).collect(), mean: vec![0.1; 29], std: vec![0.9; 29] };
    let demos = Demos { tasks: vec![dir.join("demos")], episodes, instructions, embeddings, action_names, action_mean: vec![0.0; 34], action_std: vec![1.0; 34], joints, stride: 2, latent_len: codec.latent_shape().iter().product() };
    let text = "[data]\ndemos = [\"demos\"]\ncodec = \"codec.safetensors\"\nadapter = \"adapter\"\n[model]\nstage1 = \"stage1\"\n[train]\nsteps = 6\nbatch = 4\neval_samples = 8\neval_sampled = 4\nout = \"run\"\n";
    let config = Stage2Config::parse(text, &dir.join("stage2.toml")).unwrap();
    (demos, config, codec)
}

/// Trains `config` 6 steps straight and 3 + 3 around a checkpoint (G_e from `dir`): the losses
/// and the parameters after 6 steps are bit-equal. Returns the checkpoint at step 3.
pub fn assert_resume_is_exact(dir: &Path, demos: &Demos, config: &Stage2Config, codec: &PcaCodec) -> PathBuf {
    let load_ge = || AdapterCheckpoint::load(&dir.join("adapter")).unwrap();
    let mut straight = PostTrainer::new(config, demos, codec.clone(), load_ge(), None).unwrap();
    let a: Vec<f32> = (0..6).map(|_| straight.train_step().unwrap().loss).collect();

    let mut first = PostTrainer::new(config, demos, codec.clone(), load_ge(), None).unwrap();
    let mut b: Vec<f32> = (0..3).map(|_| first.train_step().unwrap().loss).collect();
    let ck = dir.join(format!("ck-{:?}", config.model.variant));
    first.save(&ck).unwrap();
    let mut resumed = PostTrainer::new(config, demos, codec.clone(), load_ge(), Some(&ck)).unwrap();
    assert_eq!(resumed.step, 3);
    b.extend((0..3).map(|_| resumed.train_step().unwrap().loss));
    assert_eq!(a, b, "losses of the resumed run");
    assert_eq!(straight.store.data, resumed.store.data, "parameters after 6 steps");
    ck
}
