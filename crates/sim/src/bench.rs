//! `wbwam sim bench`: what the simulator costs on one core.
//!
//! Each figure runs in this thread (rendering: Mesa's llvmpipe rasterizes with `LP_NUM_THREADS`
//! threads, which `wbwam sim` sets to 1 unless given): control frames per second of the
//! environment without and with the egocentric camera (each frame is 20 physics steps, the
//! controller's leg IK and the support), H.264 encoding of 224 x 224 frames, and the closed-loop
//! real-time factor of the scripted expert (simulated seconds per wall second).

use std::time::Instant;

use wbwam_video::{Mp4Writer, VideoConfig};

use crate::action::Command;
use crate::env::{Env, ObsMode, IMAGE_SIZE};
use crate::env::SimError;
use crate::eval::{rollout, EvalError, ExpertAgent};
use crate::expert::Expert;
use crate::scene::{CONTROL_FPS, SUBSTEPS};
use crate::task::{InitState, TaskKind};

/// One measured figure.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Figure {
    /// What was measured.
    pub name: String,
    /// The value.
    pub value: f64,
    /// Its unit.
    pub unit: &'static str,
}

fn frames_per_second(mode: ObsMode, frames: usize) -> Result<f64, EvalError> {
    let mut env = Env::new(TaskKind::BoxTransfer, mode)?;
    env.reset(0)?;
    let hold = Command::default().to_vector();
    let t = Instant::now();
    for _ in 0..frames {
        env.step(&hold)?;
    }
    Ok(frames as f64 / t.elapsed().as_secs_f64())
}

/// The figures as a text table with the machine's core count.
pub fn table(figures: &[Figure]) -> String {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut s = format!("wbwam sim bench (one thread, LP_NUM_THREADS=1; {cores} cores on this machine)\n");
    for f in figures {
        s += &format!("{:<48} {:>10.1} {}\n", f.name, f.value, f.unit);
    }
    s
}

/// Runs the benchmark; `frames` control frames per environment figure.
pub fn run(frames: usize) -> Result<Vec<Figure>, EvalError> {
    let mut out = Vec::new();
    let state = frames_per_second(ObsMode::State, frames)?;
    out.push(Figure { name: "environment, state mode (no rendering)".into(), value: state, unit: "frames/s" });
    out.push(Figure { name: "  physics steps inside it".into(), value: state * SUBSTEPS as f64, unit: "steps/s" });
    let rgb = frames_per_second(ObsMode::Rgb, frames)?;
    out.push(Figure { name: "environment, rgb mode (224 x 224 camera)".into(), value: rgb, unit: "frames/s" });
    let tmp = std::env::temp_dir().join(format!("wbwam-sim-bench-{}.mp4", std::process::id()));
    let cfg = VideoConfig { width: IMAGE_SIZE as u32, height: IMAGE_SIZE as u32, fps: CONTROL_FPS };
    let mut env = Env::new(TaskKind::BoxTransfer, ObsMode::Rgb)?;
    let mut images = Vec::new();
    let mut obs = env.reset(0)?;
    for _ in 0..frames.min(300) {
        images.push(obs.image.take().unwrap_or_default());
        obs = env.step(&Command::default().to_vector())?.observation;
    }
    let mut w = Mp4Writer::create(&tmp, cfg)?;
    let t = Instant::now();
    for img in &images {
        w.push_rgb(img)?;
    }
    w.finish()?;
    out.push(Figure { name: "H.264 encoding of those frames".into(), value: images.len() as f64 / t.elapsed().as_secs_f64(), unit: "frames/s" });
    let _ = std::fs::remove_file(&tmp);
    for (mode, label) in [(ObsMode::State, "state"), (ObsMode::Rgb, "rgb")] {
        let mut env = Env::new(TaskKind::ToyTransfer, mode)?;
        let model = wbwam_robot::builtin::model_by_name("g1-hw").expect("built in").map_err(SimError::Robot)?;
        let mut agent = ExpertAgent(Expert::new(model));
        let r = rollout(&mut env, &mut agent, InitState::from_seed(TaskKind::ToyTransfer, 0), 0, 1, None)?;
        out.push(Figure { name: format!("closed-loop expert, toy-transfer, {label} mode"), value: r.sim_seconds / r.wall_seconds, unit: "x real time" });
    }
    Ok(out)
}
