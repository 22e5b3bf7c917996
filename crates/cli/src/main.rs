//! `wbwam`: the WholeBodyWAM command-line tool. It parses arguments and calls the libraries.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use wbwam_corpus::build::{build_with_adapters, ShardSpec};
use wbwam_corpus::config::CorpusConfig;
use wbwam_corpus::report::StatsTable;
use wbwam_corpus::store::{merge_corpora, Corpus};
use wbwam_motion::bvh::Bvh;
use wbwam_motion::rig::{resolve, RigProfile};
use wbwam_motion::source::{load_motion, Loaded};
use wbwam_viz::preview::{corpus_preview, motion_preview};
use wbwam_engine::simd::cpu_model;
use wbwam_viz::save_png;

mod adapter_cmd;
mod retarget_cmd;
#[cfg(feature = "sim")]
mod sim_cmd;
mod robot_cmd;
mod stage1_cmd;
mod stage2_cmd;
mod text_cmd;

#[derive(Parser)]
#[command(name = "wbwam", version, about = "WholeBodyWAM: a humanoid world-action model, in Rust.\n\nMotion of any source (BVH of any rig, SMPL-family npz) becomes the unified 63-D motion space\n(21 SMPL-X body joints as local axis-angle, root motion beside it), built into a versioned corpus.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job on built-in data: synthetic source -> corpus -> text embeddings -> pretrain `tiny` -> MPJRE table.
    Demo {
        /// Pretraining steps of the tiny Motion Expert.
        #[arg(long, default_value_t = 3000)]
        steps: u64,
        /// Output folder.
        #[arg(long, default_value = "wbwam-demo")]
        out: PathBuf,
        /// Clips per motion kind (walk, reach, squat, wave).
        #[arg(long, default_value_t = 32)]
        clips: usize,
        /// Seed of the procedural source.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// One motion file: convert to the 63-D space, preview, list rigs.
    #[command(subcommand)]
    Motion(MotionCmd),
    /// Build, merge and look at corpora.
    #[command(subcommand)]
    Corpus(CorpusCmd),
    /// The frozen text encoder: fetch it, embed a corpus's texts, compare sentences.
    #[command(subcommand)]
    Text(text_cmd::TextCommand),
    /// Stage I: pretrain the Motion Expert on a corpus (flow matching, AdamW, checkpoints, --resume).
    Pretrain(stage1_cmd::PretrainArgs),
    /// Evaluate checkpoints.
    #[command(subcommand)]
    Eval(stage1_cmd::EvalCmd),
    /// Studies that train several runs.
    #[command(subcommand)]
    Study(stage1_cmd::StudyCmd),
    /// The linear video codec of Stage II (Wan2.2-TI2V's latent geometry).
    #[command(subcommand)]
    Video(stage2_cmd::VideoCmd),
    /// Stage II: post-train the Video, Motion and Action experts on the simulated demonstrations.
    Posttrain(stage2_cmd::PosttrainArgs),
    /// Stage II checkpoints as policies: query latency.
    #[command(subcommand)]
    Policy(stage2_cmd::PolicyCmd),
    /// Serve a Stage II checkpoint with openpi's websocket protocol (any openpi client, `sim eval --policy
    /// ws://...`), with GET /healthz on the same port.
    Serve(stage2_cmd::ServeArgs),
    /// Robot models: joint table and body tree.
    #[command(subcommand)]
    Robot(robot_cmd::RobotCmd),
    /// Retarget human motion onto a robot (GMR-style whole-body IK).
    Retarget(retarget_cmd::RetargetArgs),
    /// The per-robot adapter G_e: robot joint state -> the 63-D motion space.
    #[command(subcommand)]
    Adapter(adapter_cmd::AdapterCmd),
    /// The simulated G1 task suite (MuJoCo): scenes, pictures, expert demonstrations as a LeRobot
    /// dataset, milestone evaluation of policies.
    #[cfg(feature = "sim")]
    #[command(subcommand)]
    Sim(sim_cmd::SimCmd),
    /// The simulated G1 task suite: this binary was built without it (`scripts/setup-mujoco.sh`,
    /// then `cargo build --release --features sim`).
    #[cfg(not(feature = "sim"))]
    Sim {
        /// Ignored.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Write the built-in procedural (synthetic) motion source as BVH files.
    Synthetic {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Clips per kind.
        #[arg(long, default_value_t = 8)]
        clips: usize,
        /// Seconds per clip.
        #[arg(long, default_value_t = 6.0)]
        seconds: f64,
        /// Frame rate of the written BVH.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Benchmarks: the Motion Expert engine (train step, 4-step sampling), canonicalization against the parse floor, the window sampler.
    Bench {
        /// Motion data folder (default: ../shared/data, else the synthetic source).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Corpus for the sampler benchmark (default: built from the synthetic source in a temp folder).
        #[arg(long)]
        corpus: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Which benchmarks: the corpus pipeline (one core), the Motion Expert engine (all cores), or both.
        #[arg(long, value_enum, default_value_t = BenchSet::All)]
        only: BenchSet,
    },
}

/// Benchmark groups of `wbwam bench`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BenchSet {
    /// Canonicalization and the window sampler.
    Corpus,
    /// Train step and 4-step sampling of the Motion Expert, on the PyTorch reference's protocol.
    Engine,
    /// Retargeting human motion onto the G1 (one core).
    Retarget,
    /// All three.
    All,
}

#[derive(Args, Clone)]
pub(crate) struct RigArgs {
    /// Built-in rig profile (see `wbwam motion rigs`); auto-detected when neither this nor --mapping is given.
    #[arg(long, conflicts_with = "mapping")]
    rig: Option<String>,
    /// A TOML mapping file (format: see the README).
    #[arg(long)]
    mapping: Option<PathBuf>,
}

impl RigArgs {
    /// The profile the flags name, or `None` to detect it per file.
    fn profile(&self) -> Result<Option<RigProfile>> {
        Ok(RigProfile::chosen(self.rig.as_deref(), self.mapping.as_deref())?)
    }
}

#[derive(Subcommand)]
enum MotionCmd {
    /// Convert a BVH (.bvh, .bvh.gz) or SMPL-family .npz into the 63-D space, written as .npz.
    Convert {
        /// Input file.
        input: PathBuf,
        #[command(flatten)]
        rig: RigArgs,
        /// Output frame rate.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Output .npz (poses, root_orient, trans, fps, joint_names, parents, rest_offsets, source_rig).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a filmstrip PNG: the source skeleton beside the canonical one.
    Preview {
        /// Input BVH, or a canonical .npz (`motion convert`, `adapter apply`).
        input: PathBuf,
        #[command(flatten)]
        rig: RigArgs,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Frames shown.
        #[arg(long, default_value_t = 8)]
        columns: usize,
    },
    /// List the built-in rig profiles.
    Rigs,
    /// Write the mapping a BVH converts with (profile, name heuristic or skeleton alone) as a
    /// mapping file to edit and pass back with --mapping.
    Map {
        /// Input BVH (.bvh, .bvh.gz).
        input: PathBuf,
        #[command(flatten)]
        rig: RigArgs,
        /// Output mapping file (TOML).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum CorpusCmd {
    /// Build a corpus from a TOML config (uses all cores; a corrupt file is reported, not fatal).
    Build {
        /// Config file (see configs/shared-data.toml).
        #[arg(long)]
        config: PathBuf,
        /// Output folder (written atomically).
        #[arg(long)]
        out: PathBuf,
        /// Build only part I of N (0-based), for cluster schedulers; join parts with `corpus merge`.
        #[arg(long)]
        shard: Option<ShardSpec>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Merge parts built with --shard into one corpus equal to a single-process build.
    Merge {
        /// Part folders.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// The stats table: per source sequences, frames, hours and rejections by reason.
    Stats {
        /// Corpus folder.
        dir: PathBuf,
        /// Print JSON (with every rejection) instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Format, shards, split, subsets and the first sequences of a corpus.
    Inspect {
        /// Corpus folder.
        dir: PathBuf,
        /// Also write a filmstrip of a few sequences to this PNG.
        #[arg(long)]
        preview: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by ": ", leaving out a cause its parent's message already ends
/// with (library errors such as `{path}: {source}` print their source themselves).
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    let mut last = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !last.ends_with(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
        last = text;
    }
    out
}

fn run(cli: Cli) -> Result<()> {
    // A WBWAM_SIMD typo or a level the CPU lacks is an error, not a silent fallback.
    wbwam_engine::simd::requested_level()?;
    match cli.command {
        Command::Demo { out, clips, seed, steps } => demo(&out, clips, seed, steps),
        Command::Motion(MotionCmd::Convert { input, rig, fps, out }) => convert(&input, &rig, fps, &out),
        Command::Motion(MotionCmd::Preview { input, rig, out, columns }) => preview(&input, &rig, &out, columns),
        Command::Motion(MotionCmd::Map { input, rig, out }) => map(&input, &rig, &out),
        Command::Motion(MotionCmd::Rigs) => {
            for p in RigProfile::builtin() {
                println!("{}", p.summary());
            }
            Ok(())
        }
        Command::Corpus(CorpusCmd::Build { config, out, shard, threads }) => {
            if let Some(t) = threads {
                rayon::ThreadPoolBuilder::new().num_threads(t).build_global()?;
            }
            let cfg = CorpusConfig::from_file(&config)?;
            build_corpus(&cfg, &config, &out, shard)
        }
        Command::Corpus(CorpusCmd::Merge { parts, out }) => {
            let s = merge_corpora(&parts, &out)?;
            println!("merged {} parts: {} sequences, {} frames, {:.3} h -> {}", parts.len(), s.sequences, s.frames, s.hours, out.display());
            Ok(())
        }
        Command::Corpus(CorpusCmd::Stats { dir, json }) => {
            let c = Corpus::open(&dir)?;
            let t = StatsTable::of(&c);
            if json {
                println!("{}", serde_json::to_string_pretty(&t)?);
            } else {
                print!("{}", t.render());
            }
            Ok(())
        }
        Command::Corpus(CorpusCmd::Inspect { dir, preview }) => inspect(&dir, preview.as_deref()),
        Command::Synthetic { out, clips, seconds, fps, seed } => {
            let files = wbwam_motion::synthetic::write_dataset(&out, seed, clips, seconds, fps)?;
            println!("wrote {} synthetic BVH clips (rig wbwam-synth) and texts.tsv to {}", files.len(), out.display());
            Ok(())
        }
        Command::Bench { data, corpus, json, only } => {
            // The engine benchmarks use every core; the corpus ones pin one, so they run last.
            if matches!(only, BenchSet::All | BenchSet::Engine) {
                bench_engine(json)?;
            }
            if matches!(only, BenchSet::All | BenchSet::Corpus) {
                bench(data.clone(), corpus, json)?;
            }
            if matches!(only, BenchSet::All | BenchSet::Retarget) {
                retarget_cmd::bench(data, json)?;
            }
            Ok(())
        }
        Command::Text(cmd) => text_cmd::run(cmd),
        Command::Pretrain(args) => stage1_cmd::pretrain_cmd(&args),
        Command::Eval(cmd) => stage1_cmd::eval_cmd(&cmd),
        Command::Study(cmd) => stage1_cmd::study_cmd(&cmd),
        Command::Video(cmd) => stage2_cmd::video_cmd(cmd),
        Command::Posttrain(args) => stage2_cmd::posttrain_cmd(&args),
        Command::Policy(cmd) => stage2_cmd::policy_cmd(cmd),
        Command::Serve(args) => stage2_cmd::serve_cmd(&args),
        Command::Robot(cmd) => robot_cmd::run(cmd),
        Command::Retarget(args) => retarget_cmd::run(&args),
        Command::Adapter(cmd) => adapter_cmd::run(cmd),
        #[cfg(feature = "sim")]
        Command::Sim(cmd) => sim_cmd::run(cmd),
        #[cfg(not(feature = "sim"))]
        Command::Sim { .. } => anyhow::bail!("this wbwam was built without the simulator: run scripts/setup-mujoco.sh, then cargo build --release --features sim"),
    }
}

/// A progress bar over `len` items drawn with `template` (indicatif's template syntax).
pub(crate) fn bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    bar
}

fn build_corpus(cfg: &CorpusConfig, config_path: &Path, out: &Path, shard: Option<ShardSpec>) -> Result<()> {
    let bar = bar(0, "canonicalizing [{bar:40}] {pos}/{len} files ({per_sec}, eta {eta})");
    let summary = build_with_adapters(cfg, config_path, out, shard, Some(&wbwam_adapter::robot_motion::load_adapter), &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("building {}", out.display()))?;
    bar.finish_and_clear();
    println!("{}", summary.summary(out));
    let c = Corpus::open(out)?;
    print!("{}", StatsTable::of(&c).render());
    Ok(())
}

fn demo(out: &Path, clips: usize, seed: u64, steps: u64) -> Result<()> {
    let bvh_dir = out.join("synthetic-bvh");
    let files = wbwam_motion::synthetic::write_dataset(&bvh_dir, seed, clips, 6.0, 60.0)?;
    println!("synthetic source: {} procedural BVH clips (walk, reach, squat, wave; rig wbwam-synth, 60 fps) in {}", files.len(), bvh_dir.display());
    let corpus_dir = out.join("corpus");
    build_corpus(&CorpusConfig::synthetic_folder(&bvh_dir), Path::new("<built-in synthetic>"), &corpus_dir, None)?;
    let png = out.join("preview.png");
    save_png(&corpus_preview(&Corpus::open(&corpus_dir)?, "synthetic corpus (procedural, not capture), 30 fps")?, &png)?;
    println!("preview picture: {}", png.display());
    stage1_cmd::demo_stage1(&corpus_dir, out, "tiny", steps)
}

/// Reads any human motion file (BVH of any rig, SMPL-family npz) into the 63-D at `fps`.
pub(crate) fn load_any(input: &Path, rig: &RigArgs, fps: f64) -> Result<Loaded> {
    load_motion(input, rig.profile()?, fps).with_context(|| format!("reading {}", input.display()))
}

/// Whether `input` is a canonical or SMPL-family `.npz` rather than a BVH.
fn is_npz(input: &Path) -> bool {
    input.extension().is_some_and(|e| e.eq_ignore_ascii_case("npz"))
}

/// The mapping `input` (a BVH) converts with, and which rule found it.
fn mapping_of(input: &Path, rig: &RigArgs) -> Result<(Bvh, wbwam_motion::rig::Detection)> {
    let bvh = Bvh::read(input)?;
    let detection = resolve(&bvh, rig.profile()?).with_context(|| format!("mapping {}", input.display()))?;
    Ok((bvh, detection))
}

fn convert(input: &Path, rig: &RigArgs, fps: f64, out: &Path) -> Result<()> {
    let loaded = if is_npz(input) {
        load_any(input, rig, fps)?
    } else {
        // Say which profile or rule maps the file (and, for a mapping the user has not seen, the
        // mapping), then convert with exactly that profile.
        let (bvh, detection) = mapping_of(input, rig)?;
        println!("{}: {}", input.display(), detection.report());
        let source = wbwam_motion::source::BvhSource { profile: Some(detection.profile), fps_override: None };
        source.load_parsed(bvh, input, fps).with_context(|| format!("reading {}", input.display()))?
    };
    wbwam_motion::npz::write_canonical_npz(out, &loaded.motion, &loaded.rig)?;
    println!("{}", loaded.summary(input, out));
    Ok(())
}

fn map(input: &Path, rig: &RigArgs, out: &Path) -> Result<()> {
    let (_, detection) = mapping_of(input, rig)?;
    let text = detection
        .mapping_file(input)
        .with_context(|| format!("the mapping of {} has a rest frame the mapping-file notation cannot write", input.display()))?;
    wbwam_atomic::write(out, text.as_bytes())?;
    println!("{}: {}", input.display(), detection.report());
    println!("wrote {}: edit it and convert with --mapping {}", out.display(), out.display());
    Ok(())
}

fn preview(input: &Path, rig: &RigArgs, out: &Path, columns: usize) -> Result<()> {
    if is_npz(input) {
        // A canonical file (`motion convert`, `adapter apply`): the 63-D motion on the canonical skeleton.
        let (motion, source) = wbwam_motion::npz::read_canonical_npz(input)?;
        let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let track = wbwam_viz::canonical_track(&name, &motion, wbwam_viz::preview::CANONICAL_RGB);
        let opts = wbwam_viz::FilmstripOptions { columns, view: wbwam_viz::View::Both, caption: format!("{name} (canonical, from {source})"), ..Default::default() };
        save_png(&wbwam_viz::render_filmstrip(&[track], &opts)?, out)?;
        println!("{} -> {} (canonical motion from {source})", input.display(), out.display());
        return Ok(());
    }
    let (bvh, detection) = mapping_of(input, rig)?;
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let p = motion_preview(&bvh, detection.profile, columns, &name).with_context(|| format!("previewing {}", input.display()))?;
    save_png(&p.pixmap, out)?;
    println!("{} -> {} (rig {})", input.display(), out.display(), p.rig);
    for (canon, src) in p.mapping {
        println!("  {canon:<15} <- {src}");
    }
    Ok(())
}

fn inspect(dir: &Path, preview: Option<&Path>) -> Result<()> {
    let c = Corpus::open(dir)?;
    print!("{}", wbwam_corpus::report::overview(&c, dir));
    if let Some(png) = preview {
        save_png(&corpus_preview(&c, &format!("{}", dir.display()))?, png)?;
        println!("preview picture: {}", png.display());
    }
    Ok(())
}

/// The Motion Expert benchmarks of the reference protocol (`../shared/reference/README.md`):
/// train ms/step for `small` and the reference TRAIN config, 4-step sampling for INFER and `paper`.
fn bench_engine(json: bool) -> Result<()> {
    let (threads, levels) = (rayon::current_num_threads(), wbwam_engine::simd::levels());
    println!("Motion Expert engine, fp32 (then bf16 weights where the CPU has AVX-512 BF16), {threads} threads of {} (reference protocol: medians after warm-ups):\n  levels: {levels}", cpu_model());
    let b = wbwam_models::bench::EngineBench::run(threads, &mut |line| println!("  {line}"))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({"engine": b, "cpu": cpu_model(), "simd": levels}))?);
    }
    Ok(())
}

/// The corpus benchmarks, on one core (a one-thread pool, whatever ran before).
fn bench(data: Option<PathBuf>, corpus: Option<PathBuf>, json: bool) -> Result<()> {
    rayon::ThreadPoolBuilder::new().num_threads(1).build()?.install(|| bench_corpus(data, corpus, json))
}

fn bench_corpus(data: Option<PathBuf>, corpus: Option<PathBuf>, json: bool) -> Result<()> {
    let data = data.or_else(|| Some(PathBuf::from("../shared/data")).filter(|d| d.join("MANIFEST.tsv").is_file()));
    let b = wbwam_corpus::bench::corpus_bench(Path::new("configs/shared-data.toml"), data.as_deref(), corpus.as_deref())
        .context("the corpus benchmark (configs/shared-data.toml: run from the repo root)")?;
    if json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({"corpus": b, "cpu": cpu_model()}))?);
    } else {
        println!("corpus pipeline on one core of {} (level: scalar, plain Rust for baseline x86-64):", cpu_model());
        print!("{}", b.table());
    }
    Ok(())
}
