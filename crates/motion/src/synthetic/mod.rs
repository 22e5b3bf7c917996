//! Built-in procedural motion source: a rig of its own ("wbwam-synth") and seeded cycles of walking,
//! reaching, squatting and waving, written as BVH, so that a machine with no data can run the whole
//! pipeline.
//!
//! The rig is deliberately unlike the canonical skeleton, so that the pipeline's rig handling is
//! exercised rather than bypassed: joint names of its own, centimeters, a ground-level `Root` with the
//! `Pelvis` above it, joints the canonical skeleton lacks (`Spine_03`, `ForearmTwist_L/R`), a root
//! channel order (`Yrotation Xrotation Zrotation`) unlike the other joints' (`Zrotation Xrotation
//! Yrotation`), and an A-pose zero: at zero rotation the arms hang 70 degrees below horizontal.
//! World frame: Y up, the body faces +Z, its left is +X; joint frames at zero are world-aligned.
//!
//! Motions are authored as anatomical angles (flexion, abduction, axial rotation, in degrees) of a
//! body standing with its arms hanging straight down, then expressed in the rig's own joint frames:
//! the arm chain carries the fixed correction from the rig's A-pose zero ([`a_pose_fix`]), so an arm
//! held horizontal is a 70 degree shoulder rotation away from zero. The root height keeps the lowest
//! foot point on the ground and standing motions keep the feet planted, so root motion follows from
//! the legs instead of being authored separately.

mod anatomy;
mod bvh_writer;
mod plan;
mod reach;
mod rig;
mod squat;
#[cfg(test)]
mod tests;
mod walk;
mod wave;

use std::fs;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wbwam_atomic::AtomicError;

use crate::rotation::Quat;
use bvh_writer::render;
use plan::Plan;
use rig::{forward, rig, N_JOINTS};

/// Rig name of the synthetic BVH files (the key the rig registry knows them by).
pub const SYNTH_RIG: &str = "wbwam-synth";
/// The synthetic rig's length unit (centimeters) in meters.
pub const UNITS_TO_METERS: f64 = 0.01;
/// Frame rate the synthetic source is written at unless asked otherwise, frames per second: the
/// canonical rate, so the default output needs no resampling.
pub const DEFAULT_FPS: f64 = crate::motion::CANONICAL_FPS;

/// The four kinds of synthetic motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SyntheticKind {
    /// Walking forward, sometimes on a slow turn.
    Walk,
    /// Reaching forward or up with one or both arms and back, the torso leaning with it.
    Reach,
    /// Squatting down and standing up, arms forward for balance.
    Squat,
    /// Raising one arm to the side and waving the forearm about the elbow.
    Wave,
}

impl SyntheticKind {
    /// Every kind, in the order [`generate`] emits them.
    pub const ALL: [SyntheticKind; 4] =
        [SyntheticKind::Walk, SyntheticKind::Reach, SyntheticKind::Squat, SyntheticKind::Wave];

    /// Lower-case name used in clip names (`synthetic_<name>_<index>`).
    pub fn name(self) -> &'static str {
        match self {
            SyntheticKind::Walk => "walk",
            SyntheticKind::Reach => "reach",
            SyntheticKind::Squat => "squat",
            SyntheticKind::Wave => "wave",
        }
    }
}

/// One generated clip: a complete BVH text on the `wbwam-synth` rig and its description.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticClip {
    /// Clip name, `synthetic_<kind>_<index>` with a three-digit index, e.g. `synthetic_walk_003`.
    pub name: String,
    /// What the clip shows.
    pub kind: SyntheticKind,
    /// Description; every text starts with `synthetic:` so synthetic data is never mistaken for capture.
    pub text: String,
    /// Complete BVH text (centimeters, degrees).
    pub bvh: String,
}

/// The canonical-to-synth joint mapping: (canonical SMPL joint name as in
/// [`crate::skeleton::JOINT_NAMES`], `wbwam-synth` joint name) for the pelvis and all 21 joints of the
/// 63-D, in canonical order. Each synth joint is the one whose rotation moves the canonical joint's
/// segment (`left_hip` = `Thigh_L`). `Root`, `Spine_03` and the `ForearmTwist` joints are unmapped and
/// must be folded into their neighbours.
pub fn rig_mapping() -> Vec<(&'static str, &'static str)> {
    vec![
        ("pelvis", "Pelvis"),
        ("left_hip", "Thigh_L"),
        ("right_hip", "Thigh_R"),
        ("spine1", "Spine_01"),
        ("left_knee", "Calf_L"),
        ("right_knee", "Calf_R"),
        ("spine2", "Spine_02"),
        ("left_ankle", "Foot_L"),
        ("right_ankle", "Foot_R"),
        ("spine3", "Chest"),
        ("left_foot", "Toe_L"),
        ("right_foot", "Toe_R"),
        ("neck", "Neck"),
        ("left_collar", "Clavicle_L"),
        ("right_collar", "Clavicle_R"),
        ("head", "Head"),
        ("left_shoulder", "UpperArm_L"),
        ("right_shoulder", "UpperArm_R"),
        ("left_elbow", "Forearm_L"),
        ("right_elbow", "Forearm_R"),
        ("left_wrist", "Hand_L"),
        ("right_wrist", "Hand_R"),
    ]
}

/// World positions (cm) of every rig joint at zero rotation with the root at the origin, in BVH
/// order. At zero the body stands upright on the ground (y = 0 under the feet), about 1.75 m tall,
/// arms in an A-pose 70 degrees below horizontal.
pub fn zero_pose_positions() -> Vec<(String, [f64; 3])> {
    let rig = rig();
    let (_, pos) = forward(&rig, &[Quat::IDENTITY; N_JOINTS], [0.0; 3]);
    rig.iter().zip(pos).map(|(j, p)| (j.name.to_string(), p)).collect()
}

/// Generate `clips_per_kind` clips of each kind, `seconds` long at `fps` frames per second, all
/// determined by `seed`. Clip `i` of a kind does not depend on `clips_per_kind`, and a clip's motion
/// does not depend on `fps` (the same motion sampled at another rate), so other rates exercise
/// resampling.
///
/// # Panics
/// If `seconds` or `fps` is not a positive finite number.
pub fn generate(seed: u64, clips_per_kind: usize, seconds: f64, fps: f64) -> Vec<SyntheticClip> {
    assert!(fps.is_finite() && fps > 0.0, "synthetic fps must be positive, got {fps}");
    assert!(seconds.is_finite() && seconds > 0.0, "synthetic seconds must be positive, got {seconds}");
    let rig = rig();
    let mut clips = Vec::with_capacity(SyntheticKind::ALL.len() * clips_per_kind);
    for (k, &kind) in SyntheticKind::ALL.iter().enumerate() {
        for i in 0..clips_per_kind {
            // One ChaCha stream per (kind, index): clips stay the same when more are asked for.
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(k as u64 + SyntheticKind::ALL.len() as u64 * i as u64);
            let plan = Plan::sample(kind, &mut rng, seconds);
            clips.push(SyntheticClip {
                name: format!("synthetic_{}_{:03}", kind.name(), i),
                kind,
                text: plan.text().to_string(),
                bvh: render(&rig, &plan, seconds, fps),
            });
        }
    }
    clips
}

/// Generate as [`generate`] and write `<name>.bvh` per clip plus `texts.tsv` (`name<TAB>text` per
/// line) into `dir` (created if missing). Each file is written atomically ([`wbwam_atomic::write`]),
/// so a reader never sees a half-written file. Returns the BVH paths in generation order.
///
/// # Panics
/// As [`generate`].
pub fn write_dataset(dir: &Path, seed: u64, clips_per_kind: usize, seconds: f64, fps: f64) -> Result<Vec<PathBuf>, AtomicError> {
    fs::create_dir_all(dir).map_err(|source| AtomicError { path: dir.to_path_buf(), source })?;
    let clips = generate(seed, clips_per_kind, seconds, fps);
    let mut paths = Vec::with_capacity(clips.len());
    let mut tsv = String::new();
    for clip in &clips {
        let path = dir.join(format!("{}.bvh", clip.name));
        wbwam_atomic::write(&path, clip.bvh.as_bytes())?;
        paths.push(path);
        tsv.push_str(&format!("{}\t{}\n", clip.name, clip.text));
    }
    wbwam_atomic::write(&dir.join("texts.tsv"), tsv.as_bytes())?;
    Ok(paths)
}
