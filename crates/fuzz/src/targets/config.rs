//! Config readers (TOML): the corpus build config and the Stage I and Stage II training configs.
//! The repository's `configs/*.toml` are the seeds (they are the project's own files), plus the
//! minimal configs the code builds itself.

use std::path::Path;

use wbwam_corpus::config::CorpusConfig;
use wbwam_stage1::config::Stage1Config;
use wbwam_stage2::config::Stage2Config;

use super::{scratch, utf8, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;

/// The config targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef { name: "corpus-config", entry: "wbwam_corpus::config::CorpusConfig::from_toml", make: corpus_config },
        TargetDef { name: "stage1-config", entry: "wbwam_stage1::config::Stage1Config::parse, then model_config", make: stage1 },
        TargetDef { name: "stage2-config", entry: "wbwam_stage2::config::Stage2Config::parse", make: stage2 },
    ]
}

/// The repository's configs whose names start with `prefix`, as seeds.
fn repo_configs(prefix: &str) -> Vec<Seed> {
    crate::seeds::files(&crate::repo_root().join("configs"), ".toml")
        .into_iter()
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(prefix)))
        .filter_map(|p| Some(Seed::one(format!("configs/{}", p.file_name()?.to_string_lossy()), std::fs::read(&p).ok()?, Enc::Plain)))
        .collect()
}

fn corpus_config(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("corpus-config")?;
    let mut seeds = repo_configs("shared-data");
    seeds.push(Seed::one(
        "built-in minimal config",
        b"[filters]\nmin_frames = 15\nmax_abs_axis_angle = 5.0\n\n[[source]]\nname = \"s\"\npaths = [\"*.bvh\"]\nformat = \"bvh\"\nweight = 1.0\nfps = 120\n"
            .to_vec(),
        Enc::Plain,
    ));
    let run = move |input: &[u8]| {
        let text = match utf8(input) {
            Ok(t) => t,
            Err(v) => return v,
        };
        Verdict::of(CorpusConfig::from_toml(text, Path::new("fuzz.toml"), dir.path()), |c| finite::config("corpus", c))
    };
    let words = [
        "root", "filters", "source", "name", "paths", "format", "rig", "mapping", "fps", "text", "text_path", "capture", "weight", "robot",
        "layout", "adapter", "min_frames", "max_abs_axis_angle", "max_joint_step_deg", "max_root_step_m", "on_discontinuity", "bvh", "smpl",
        "humanoid", "unitree-csv", "npz", "lerobot", "cmu", "bandai", "lafan1", "humanml3d", "tsv", "none", "cmu-trial", "file", "stem", "drop",
        "split", "g1",
    ];
    Ok(Box::new(Simple::new(seeds, Kind::Toml, &words, Box::new(run))))
}

fn stage1(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let mut seeds = repo_configs("stage1");
    seeds.push(Seed::one(
        "built-in demo-like config",
        b"[model]\npreset = \"tiny\"\ndepth = 3\n[data]\ncorpus = \"c\"\n[train]\nsteps = 10\nbatch = 32\nlr = 1e-3\nwarmup = 0.05\n".to_vec(),
        Enc::Plain,
    ));
    let run = |input: &[u8]| {
        let text = match utf8(input) {
            Ok(t) => t,
            Err(v) => return v,
        };
        Verdict::of(Stage1Config::parse(text, Path::new("fuzz.toml")), |c| {
            finite::config("stage1", c)?;
            let m = c.model_config().map_err(|e| format!("model_config fails after parse accepted: {e}"))?;
            finite::config("model", &m)
        })
    };
    let words = [
        "model", "data", "train", "preset", "tiny", "small", "base", "depth", "dim", "heads", "corpus", "subset", "future", "delta", "absolute",
        "steps", "batch", "lr", "warmup", "restart_period", "eval_every", "eval_windows", "checkpoint_every", "seed", "out", "betas",
        "weight_decay", "clip",
    ];
    Ok(Box::new(Simple::new(seeds, Kind::Toml, &words, Box::new(run))))
}

fn stage2(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let mut seeds = repo_configs("stage2");
    seeds.push(Seed::one(
        "built-in minimal config",
        b"[data]\ndemos = [\"d\"]\ncodec = \"c\"\nadapter = \"a\"\n[model]\nstage1 = \"s\"\n[train]\nsteps = 10\nout = \"o\"\n".to_vec(),
        Enc::Plain,
    ));
    let run = |input: &[u8]| {
        let text = match utf8(input) {
            Ok(t) => t,
            Err(v) => return v,
        };
        Verdict::of(Stage2Config::parse(text, Path::new("fuzz.toml")), |c| finite::config("stage2", c))
    };
    let words = [
        "data", "model", "train", "demos", "codec", "adapter", "fraction", "heldout", "stride", "variant", "full", "no-motion-to-action",
        "fastwam", "stage1", "pretrained_motion", "video", "action", "cpu", "steps", "batch", "lr", "lr_motion", "warmup", "betas",
        "weight_decay", "shifts", "seed", "eval_every", "eval_samples", "checkpoint_every", "out",
    ];
    Ok(Box::new(Simple::new(seeds, Kind::Toml, &words, Box::new(run))))
}
