//! `wbwam video fit`, `wbwam posttrain`, `wbwam policy`, `wbwam serve`: Stage II commands.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_policy::{ActionChunk, Observation, Policy, PolicyError, PolicyMetadata, ServeOptions, Shutdown};
use wbwam_stage2::config::Stage2Config;
use wbwam_stage2::data::Demos;
use wbwam_stage2::train::{posttrain, Event};
use wbwam_text::bert::BertEncoder;
use wbwam_video::codec::{PcaCodec, PcaCodecConfig};

/// `wbwam video ...`
#[derive(Subcommand)]
pub enum VideoCmd {
    /// Fit the linear video codec (Wan2.2-TI2V's latent geometry, a patch PCA) on demonstration videos.
    Fit {
        /// LeRobot datasets written by `wbwam sim demos`.
        #[arg(required = true)]
        demos: Vec<PathBuf>,
        /// Output codec file.
        #[arg(long)]
        out: PathBuf,
        /// Side of the square frames the codec takes (the demos' 224 x 224 are resized).
        #[arg(long, default_value_t = 128)]
        image_size: usize,
        /// Seed of the patch sampling.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

/// `wbwam policy ...`
#[derive(Subcommand)]
pub enum PolicyCmd {
    /// Time one query of a Stage II checkpoint on a demonstration frame, part by part, with its FLOPs
    /// and those of the full-size model.
    Latency {
        /// Checkpoint directory (RUN/checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Queries timed (after one warm-up).
        #[arg(long, default_value_t = 20)]
        queries: usize,
    },
    /// One held-out sample's future latents, sampled with every stream (4 Euler steps) and decoded,
    /// beside the real frames' (PNG).
    Latents(LatentsArgs),
}

/// Arguments of `wbwam serve`.
#[derive(Args)]
pub struct ServeArgs {
    /// Checkpoint directory (RUN/checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// TCP port of the websocket server and its health check (openpi's default is 8000).
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
    /// Address to listen on (0.0.0.0: every IPv4 interface; 127.0.0.1: this machine only).
    #[arg(long, default_value = "0.0.0.0")]
    pub host: String,
    /// Euler steps per query (the paper's 4).
    #[arg(long, default_value_t = 4)]
    pub steps: usize,
    /// Seed of the starting noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The largest request accepted, MiB (a larger one is answered with an error).
    #[arg(long, default_value_t = 64)]
    pub max_message_mib: usize,
}

/// Arguments of `wbwam policy latents`.
#[derive(Args)]
pub struct LatentsArgs {
    /// Checkpoint directory (RUN/checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Output PNG: the 8 predicted future latents decoded (row 1) above the real ones (row 2).
    #[arg(long)]
    pub out: PathBuf,
    /// The sample's frame in the first held-out episode of the checkpoint's first dataset.
    #[arg(long, default_value_t = 60)]
    pub frame: usize,
}

/// Arguments of `wbwam posttrain`.
#[derive(Args)]
pub struct PosttrainArgs {
    /// The run's stage2.toml (demonstrations, codec, G_e, Stage I checkpoint, variant, optimization; see configs/).
    #[arg(long)]
    pub config: PathBuf,
    /// Continue from the run's checkpoint (exactly: same losses as an uninterrupted run).
    #[arg(long)]
    pub resume: bool,
}

/// Runs `wbwam video ...`.
pub fn video_cmd(cmd: VideoCmd) -> Result<()> {
    match cmd {
        VideoCmd::Fit { demos, out, image_size, seed } => {
            // The output's folder first: a bad --out fails now, not after minutes of fitting.
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            }
            let config = PcaCodecConfig { image_size, ..PcaCodecConfig::default() };
            println!("fitting the video codec ({image_size} x {image_size}, 48 latent channels) on {} datasets", demos.len());
            let (codec, report) = wbwam_video::fit_from_demos(&demos, &config, seed).context("fitting the video codec")?;
            codec.save(&out).with_context(|| format!("writing {}", out.display()))?;
            let r = &report;
            println!(
                "fitted on {} episodes ({} frames) of {} datasets in {:.0} s (read {:.0} s); held out {} episodes ({} frames): PSNR current {:.2} dB (worst frame {:.2}), 4-frame groups {:.2} dB (worst {:.2})",
                r.train_episodes, r.train_frames, r.datasets, r.fit_seconds, r.read_seconds, r.heldout_episodes, r.heldout_frames, r.psnr_current_db, r.psnr_current_min_db, r.psnr_group_db, r.psnr_group_min_db
            );
            println!("explained variance: current {:.4}, groups {:.4}", codec.current_explained_variance(), codec.group_explained_variance());
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}

/// Runs `wbwam posttrain`.
pub fn posttrain_cmd(args: &PosttrainArgs) -> Result<()> {
    let config = Stage2Config::load(&args.config)?;
    let codec = PcaCodec::load(&config.data.codec).context("loading the video codec (`wbwam video fit`)")?;
    let adapter = AdapterCheckpoint::load(&config.data.adapter).context("loading G_e (`wbwam adapter train`)")?;
    let encoder = BertEncoder::load_or_fetch(None).context("loading the text encoder (`wbwam text fetch`)")?;
    let bar = crate::bar(0, "loading demonstrations [{bar:30}] {pos}/{len} episodes (eta {eta})");
    let demos = Demos::load(&config.data.demos, &codec, &adapter, &encoder, config.data.fraction, config.data.heldout, config.data.stride, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let frames: usize = demos.episodes.iter().map(|e| e.frames).sum();
    println!("demonstrations: {} episodes ({} frames) of {} tasks, {} instructions", demos.episodes.len(), frames, demos.tasks.len(), demos.instructions.len());
    let t = &config.train;
    let bar = crate::bar(t.steps, "posttrain [{bar:30}] {pos}/{len} steps {msg} (eta {eta})");
    let summary = posttrain(&config, &demos, codec, adapter, args.resume, &mut |e| match e {
        Event::Step(r) => {
            bar.set_position(r.step);
            // The streams the model has (the FastWAM-like model has no motion).
            let parts: Vec<String> = [("v", "loss/video"), ("m", "loss/motion"), ("a", "loss/action")].iter().filter_map(|(s, k)| r.extra.get(*k).map(|l| format!("{s} {l:.3}"))).collect();
            bar.set_message(format!("loss {:.3} ({}) {:.2} steps/s", r.loss, parts.join(" "), r.steps_per_s));
        }
        Event::Heldout(h) => bar.suspend(|| println!("  {}", h.summary())),
        Event::Checkpoint(_) => {}
    })?;
    bar.finish_and_clear();
    println!("posttrain: {} steps in {:.0} s, final loss {:.4}, checkpoint {}", summary.steps, summary.seconds, summary.final_loss, summary.checkpoint.display());
    Ok(())
}

/// Runs `wbwam policy ...`.
pub fn policy_cmd(cmd: PolicyCmd) -> Result<()> {
    match cmd {
        PolicyCmd::Latents(args) => latents(&args),
        PolicyCmd::Latency { checkpoint, queries } => {
            let config = wbwam_stage2::checkpoint::load_config(&checkpoint)?;
            let encoder = BertEncoder::load_or_fetch(None).context("loading the text encoder (`wbwam text fetch`)")?;
            let mut policy = wbwam_stage2::policy::Stage2Policy::load(&checkpoint, Box::new(encoder), 4, 0)?;
            let obs = wbwam_stage2::policy::demo_observation(&config.data.demos[0], 0, 60)?;
            let r = policy.latency(&obs, queries)?;
            let m = &r.mean;
            let steps: Vec<String> = m.steps_ms.iter().map(|s| format!("{s:.1}")).collect();
            println!(
                "one query ({} queries, {} V0 tokens): {:.1} ms = prompt {:.2} (cached) + image {:.2} + G_e {:.2} + V0 prefill {:.1} + Euler steps [{}] ms",
                r.queries, r.current_tokens, m.total_ms, m.prompt_ms, m.image_ms, m.adapter_ms, m.prefill_ms, steps.join(", ")
            );
            println!("{:.2} GFLOP per query at this size ({} parameters); CPU: {}", r.flops / 1e9, policy.model_config().param_count(), wbwam_engine::simd::cpu_model());
            let full = wbwam_models::wam::WamConfig::full_size();
            for (label, tokens) in [("224 x 224 camera (49 V0 tokens)", 49), ("704 x 1280 (880 V0 tokens)", 880)] {
                println!("full size ({} parameters), {label}: {:.1} TFLOP per query", full.param_count(), full.query_flops(tokens, 32, 4) / 1e12);
            }
            Ok(())
        }
    }
}

/// A Stage II policy that reports its last query's parts as `policy_timing`.
struct Served(wbwam_stage2::policy::Stage2Policy);

impl Policy for Served {
    fn metadata(&self) -> &PolicyMetadata {
        self.0.metadata()
    }

    fn infer(&mut self, obs: &Observation) -> std::result::Result<ActionChunk, PolicyError> {
        self.0.infer(obs)
    }

    fn last_timing(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        match serde_json::to_value(&self.0.timing) {
            Ok(serde_json::Value::Object(parts)) => Some(parts),
            _ => None,
        }
    }
}

/// Runs `wbwam serve`: the checkpoint behind openpi's websocket protocol until the process is stopped.
pub fn serve_cmd(args: &ServeArgs) -> Result<()> {
    let encoder = BertEncoder::load_or_fetch(None).context("loading the text encoder (`wbwam text fetch`)")?;
    let policy = wbwam_stage2::policy::Stage2Policy::load(&args.checkpoint, Box::new(encoder), args.steps, args.seed)
        .with_context(|| format!("loading the Stage II checkpoint {}", args.checkpoint.display()))?;
    let listener = std::net::TcpListener::bind((args.host.as_str(), args.port)).with_context(|| format!("listening on {}:{}", args.host, args.port))?;
    let addr = listener.local_addr()?;
    let options = ServeOptions { max_message_bytes: args.max_message_mib.saturating_mul(1 << 20), log: true, ..ServeOptions::default() };
    println!("serving {} on ws://{addr} (openpi's websocket protocol; health check: http://{addr}/healthz)", args.checkpoint.display());
    if addr.ip().is_unspecified() {
        println!("listening on every interface: clients use ws://<this host's address>:{}", addr.port());
    }
    println!("one query at a time (connections queue for the policy); Ctrl-C stops");
    wbwam_policy::serve(listener, &mut Served(policy), &options, &Shutdown::new()).context("serving")?;
    Ok(())
}

fn latents(args: &LatentsArgs) -> Result<()> {
    use wbwam_stage2::data::Split;
    use wbwam_video::codec::VideoCodec;
    let ck = wbwam_stage2::checkpoint::load(&args.checkpoint)?;
    let c = &ck.config;
    let encoder = BertEncoder::load_or_fetch(None).context("loading the text encoder (`wbwam text fetch`)")?;
    // The held-out episodes and one training episode of the first dataset are enough.
    let demos = Demos::load(&c.data.demos[..1], &ck.codec, &ck.adapter, &encoder, 1e-3, c.data.heldout, c.data.stride, &|_, _| {})?;
    let e = demos.episodes.iter().position(|e| e.split == Split::Heldout).context("no held-out episode")?;
    let t = (args.frame / demos.stride * demos.stride).min(demos.episodes[e].frames - 1) / demos.stride * demos.stride;
    let m = wbwam_stage2::eval::EvalModel { model: &ck.model, store: &ck.store, normalizer: &ck.normalizer, codec: &ck.codec, shifts: c.train.shifts, steps: 4 };
    let frames = wbwam_stage2::eval::future_frames(&m, &demos, (e, t));
    let side = ck.codec.image_size() as u32;
    let tiles: Vec<wbwam_viz::grid::Tile<'_>> = frames.iter().map(|(rgb, label)| wbwam_viz::grid::Tile { rgb, width: side, height: side, label: label.clone() }).collect();
    wbwam_viz::save_png(&wbwam_viz::grid::image_grid(&tiles, 8)?, &args.out)?;
    println!("held-out episode {} of {}, frame {t}: {} -> {}", demos.episodes[e].index, c.data.demos[0].display(), demos.instructions[demos.episodes[e].instruction], args.out.display());
    Ok(())
}
