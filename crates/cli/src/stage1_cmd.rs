//! `wbwam pretrain`, `wbwam eval motion`, `wbwam study scaling`: Stage I commands.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use wbwam_corpus::store::Corpus;
use wbwam_stage1::config::Stage1Config;
use wbwam_stage1::curve::write_learning_curve;
use wbwam_stage1::eval::{evaluate_checkpoint, EvalOptions, EvalReport};
use wbwam_stage1::study::{scaling_study, study_table};
use wbwam_stage1::train::{pretrain, Event, TrainSummary};

/// Arguments of `wbwam pretrain`.
#[derive(Args)]
pub struct PretrainArgs {
    /// The run's stage1.toml (model preset and overrides, corpus, optimization; see configs/).
    #[arg(long)]
    pub config: PathBuf,
    /// Continue from the run's checkpoint (exactly: same losses as an uninterrupted run).
    #[arg(long)]
    pub resume: bool,
}

/// `wbwam eval ...`
#[derive(Subcommand)]
pub enum EvalCmd {
    /// MPJRE of a Motion Expert checkpoint on the held-out split, against Static and constant velocity.
    Motion {
        /// Checkpoint directory (RUN/checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Corpus (default: the one the checkpoint was trained on).
        #[arg(long)]
        corpus: Option<PathBuf>,
        /// Euler step counts, comma separated (the first is the headline; deployment uses 4).
        #[arg(long, value_delimiter = ',', default_values_t = [4usize, 10])]
        steps: Vec<usize>,
        /// Score at most this many windows (evenly spread); default all.
        #[arg(long)]
        max_windows: Option<usize>,
        /// Also write the table as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Scales of the starting noise, comma separated; each gives rows (1: a true sample of
        /// the flow; 0: the deterministic path from the noise's mean).
        #[arg(long, value_delimiter = ',', default_values_t = [1.0f32, 0.0])]
        noise_scales: Vec<f32>,
        /// Sample with the weights in bf16 (f32 sums and activations; needs a CPU with
        /// AVX-512 BF16, refused elsewhere).
        #[arg(long)]
        bf16: bool,
    },
    /// Plot a run's metrics.jsonl (loss and held-out MPJRE over steps) as a PNG.
    Curve {
        /// RUN/metrics.jsonl.
        metrics: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

/// `wbwam study ...`
#[derive(Subcommand)]
pub enum StudyCmd {
    /// Train one config on nested subsets of the training hours (same steps) and tabulate MPJRE.
    Scaling {
        /// The base stage1.toml; each run goes to OUT/subset-PPP.
        #[arg(long)]
        config: PathBuf,
        /// Subset percents (must be subsets the corpus was built with).
        #[arg(long, value_delimiter = ',', default_values_t = [25u32, 50, 100])]
        subsets: Vec<u32>,
        /// Also write the rows as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn step_bar(total: u64, label: &str) -> ProgressBar {
    let bar = crate::bar(total, "{prefix} [{bar:30}] {pos}/{len} steps {msg} (eta {eta})");
    bar.set_prefix(label.to_string());
    bar
}

/// Runs pretraining with a progress bar; prints held-out checks as they come.
pub fn run_pretrain(config: &Stage1Config, resume: bool, label: &str) -> Result<TrainSummary> {
    let corpus = Corpus::open(&config.data.corpus).with_context(|| format!("opening corpus {}", config.data.corpus.display()))?;
    corpus.verify().with_context(|| format!("verifying corpus {}", config.data.corpus.display()))?;
    let mc = config.model_config()?;
    println!("{label}: Motion Expert {} ({} parameters), batch {}, {} steps, corpus {}", config.model.preset, mc.param_count(), config.train.batch, config.train.steps, config.data.corpus.display());
    let bar = step_bar(config.train.steps, label);
    let summary = pretrain(config, &corpus, resume, &mut |e| on_event(&bar, e))?;
    bar.finish_and_clear();
    println!("{label}: {} steps in {:.0} s, final loss {:.4}, checkpoint {}", summary.steps, summary.seconds, summary.final_loss, summary.checkpoint.display());
    let png = config.train.out.join("learning-curve.png");
    write_learning_curve(&config.train.out.join("metrics.jsonl"), &png)?;
    println!("{label}: learning curve {}", png.display());
    Ok(summary)
}

fn on_event(bar: &ProgressBar, e: Event<'_>) {
    match e {
        Event::Step(r) => {
            bar.set_position(r.step);
            bar.set_message(format!("loss {:.4} lr {:.2e} {:.1} steps/s", r.loss, r.lr, r.steps_per_s));
        }
        Event::Heldout(h) => {
            if let Some(line) = h.summary() {
                bar.suspend(|| println!("  {line}"));
            }
        }
        Event::Checkpoint(_) => {}
    }
}

/// Evaluates a checkpoint with a progress bar and prints the table.
pub fn run_eval(ck_dir: &Path, corpus: Option<&Path>, opts: &EvalOptions, json: Option<&Path>) -> Result<EvalReport> {
    let bar = crate::bar(0, "sampling [{bar:30}] {pos}/{len} windows (eta {eta})");
    let e = evaluate_checkpoint(ck_dir, corpus, opts, &mut |total, done| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("evaluating checkpoint {}", ck_dir.display()))?;
    bar.finish_and_clear();
    let weights = if opts.bf16 { "bf16 weights" } else { "f32" };
    print!("checkpoint {} (step {}, {weights}), corpus {}\n{}", ck_dir.display(), e.step, e.corpus.display(), e.report.table());
    if let Some(p) = json {
        wbwam_atomic::write(p, serde_json::to_string_pretty(&e.report)?.as_bytes())?;
        println!("wrote {}", p.display());
    }
    Ok(e.report)
}

/// `wbwam pretrain`.
pub fn pretrain_cmd(args: &PretrainArgs) -> Result<()> {
    let config = Stage1Config::load(&args.config)?;
    run_pretrain(&config, args.resume, "pretrain")?;
    Ok(())
}

/// `wbwam eval ...`.
pub fn eval_cmd(cmd: &EvalCmd) -> Result<()> {
    match cmd {
        EvalCmd::Motion { checkpoint, corpus, steps, max_windows, json, noise_scales, bf16 } => {
            let opts = EvalOptions { steps: steps.clone(), max_windows: *max_windows, noise_scales: noise_scales.clone(), bf16: *bf16, ..EvalOptions::default() };
            run_eval(checkpoint, corpus.as_deref(), &opts, json.as_deref())?;
            Ok(())
        }
        EvalCmd::Curve { metrics, out } => {
            write_learning_curve(metrics, out)?;
            println!("learning curve: {}", out.display());
            Ok(())
        }
    }
}

/// `wbwam study ...`.
pub fn study_cmd(cmd: &StudyCmd) -> Result<()> {
    match cmd {
        StudyCmd::Scaling { config, subsets, json } => {
            let base = Stage1Config::load(config)?;
            let corpus = Corpus::open(&base.data.corpus).with_context(|| format!("opening corpus {}", base.data.corpus.display()))?;
            let bar = step_bar(base.train.steps, "subset");
            let rows = scaling_study(&base, &corpus, subsets, &EvalOptions::default(), &mut |p, e| {
                bar.set_prefix(format!("subset {p} %"));
                if let Event::Step(r) = &e {
                    if r.step == 1 {
                        bar.reset();
                    }
                }
                on_event(&bar, e)
            })?;
            bar.finish_and_clear();
            print!("{}", study_table(&rows));
            if let Some(p) = json {
                wbwam_atomic::write(p, serde_json::to_string_pretty(&rows)?.as_bytes())?;
            }
            Ok(())
        }
    }
}

/// The Stage I half of the main job: fetch the text encoder, embed the corpus's texts, pretrain
/// `preset` for `steps` steps, evaluate on the held-out split and print the MPJRE table.
pub fn demo_stage1(corpus_dir: &Path, out: &Path, preset: &str, steps: u64) -> Result<()> {
    crate::text_cmd::embed(corpus_dir, None)?;
    let config = Stage1Config::demo(preset, corpus_dir, steps, &out.join("stage1"))?;
    let run = run_pretrain(&config, false, "pretrain")?;
    let report = run_eval(&run.checkpoint, Some(corpus_dir), &EvalOptions::default(), Some(&out.join("eval.json")))?;
    if let Some((m, s)) = report.headline() {
        println!("Motion Expert ({preset}) on held-out synthetic cycles: MPJRE H32 {:.2} deg vs Static {:.2} deg: {:+.1} % reduction at H32.", m.h32, s.h32, m.reduction_h32);
        println!("(Synthetic cycles prove the pipeline runs end to end, not that the motion prior is good; point `wbwam pretrain` at a corpus of real capture for that.)");
    }
    Ok(())
}
