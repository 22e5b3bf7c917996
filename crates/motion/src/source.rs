//! The source interface: every motion file format yields its own native vectors plus their mapping
//! into the canonical 63-D space. BVH and SMPL-family files implement it here; humanoid joint states
//! (robot CSV, npz, LeRobot parquet through a learned adapter) are meant to implement it as well.

use std::path::{Path, PathBuf};

use crate::bvh::{Bvh, BvhError};
use crate::canonicalize::{canonicalize_bvh, UnitsSource};
use crate::motion::CanonicalMotion;
use crate::npz::NpzError;
use crate::rig::{detect, RigError, RigProfile};
use crate::smpl::{read_smpl_npz, SmplError, SmplOptions};

/// Why a file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A BVH problem.
    #[error(transparent)]
    Bvh(#[from] BvhError),
    /// A rig mapping problem, for the file at `path`.
    #[error("{path}: {source}")]
    Rig { path: PathBuf, source: RigError },
    /// An SMPL-family file problem.
    #[error(transparent)]
    Smpl(#[from] SmplError),
    /// An npz problem.
    #[error(transparent)]
    Npz(#[from] NpzError),
}

/// A source's own per-frame vectors, before canonicalization.
#[derive(Clone, Debug, PartialEq)]
pub struct NativeFrames {
    /// Frames per second of the file.
    pub fps: f64,
    /// Name of each dimension (e.g. `Hips.Zrotation`, `body_pose.3`, `left_knee_joint`).
    pub names: Vec<String>,
    /// `frames x names.len()` values as stored (degrees, radians or source units).
    pub values: Vec<f32>,
}

/// A loaded file: native frames and the canonical motion they map to.
#[derive(Clone, Debug)]
pub struct Loaded {
    /// What the file stores.
    pub native: NativeFrames,
    /// The canonical motion at the requested rate.
    pub motion: CanonicalMotion,
    /// Rig profile or layout used (`cmu-mb31`, `smpl-amass`, ...).
    pub rig: String,
    /// Largest raw axis-angle component for sources that store axis-angle (SMPL), before wrapping.
    pub raw_max_abs_axis_angle: Option<f64>,
    /// Leading source frames dropped as non-motion.
    pub dropped_leading: usize,
    /// Human-readable notes (units, dropped frames).
    pub notes: Vec<String>,
}

impl Loaded {
    /// What was loaded, in one line and a line per note (`input` was read, `out` written).
    pub fn summary(&self, input: &Path, out: &Path) -> String {
        let m = &self.motion;
        let mut s = format!("{} -> {}: rig {}, {} frames at {} fps ({:.2} s)", input.display(), out.display(), self.rig, m.frames(), m.fps, m.seconds());
        for n in &self.notes {
            s += &format!("\n  {n}");
        }
        s
    }
}

/// A motion file format that maps into the canonical space.
pub trait MotionSource: Send + Sync {
    /// Load `path` and canonicalize it at `fps`.
    fn load(&self, path: &Path, fps: f64) -> Result<Loaded, SourceError>;
}

/// BVH files of any rig.
#[derive(Clone, Debug, Default)]
pub struct BvhSource {
    /// The profile to use; `None` auto-detects per file.
    pub profile: Option<RigProfile>,
    /// Frame rate override (replaces `Frame Time:`).
    pub fps_override: Option<f64>,
}

impl MotionSource for BvhSource {
    fn load(&self, path: &Path, fps: f64) -> Result<Loaded, SourceError> {
        self.load_parsed(Bvh::read(path)?, path, fps)
    }
}

impl BvhSource {
    /// [`MotionSource::load`] of a BVH already read from `path` (a caller that looked at the
    /// skeleton first does not parse the file twice).
    pub fn load_parsed(&self, mut bvh: Bvh, path: &Path, fps: f64) -> Result<Loaded, SourceError> {
        if let Some(f) = self.fps_override {
            bvh.frame_time = 1.0 / f;
        }
        let rig_err = |source| SourceError::Rig { path: path.to_owned(), source };
        let profile = match &self.profile {
            Some(p) => p.clone(),
            None => detect(&bvh).map_err(rig_err)?,
        };
        let c = canonicalize_bvh(&bvh, profile, fps).map_err(rig_err)?;
        let mut names = Vec::with_capacity(bvh.channels);
        for j in &bvh.joints {
            for ch in &j.channels {
                names.push(match ch {
                    crate::bvh::Channel::Position(a) => format!("{}.{a:?}position", j.name),
                    crate::bvh::Channel::Rotation(a) => format!("{}.{a:?}rotation", j.name),
                });
            }
        }
        let units = match c.units.1 {
            UnitsSource::Profile => format!("units {} m (from the {} profile)", c.units.0, c.rig),
            UnitsSource::Inferred => format!("units {} m (inferred from the skeleton's height)", c.units.0),
        };
        let mut notes = vec![units];
        if !c.dropped.is_empty() {
            let reasons: Vec<String> = c.dropped.iter().map(|(t, r)| format!("{t}:{r}")).collect();
            notes.push(format!("dropped {} leading non-motion frames ({})", c.dropped.len(), reasons.join(", ")));
        }
        Ok(Loaded {
            native: NativeFrames { fps: bvh.fps(), names, values: bvh.values },
            motion: c.motion,
            rig: c.rig,
            raw_max_abs_axis_angle: None,
            dropped_leading: c.dropped.len(),
            notes,
        })
    }
}

/// Loads any human motion file by its name: `.npz` is an SMPL-family parameter file (AMASS or
/// per-frame SMPL-X), anything else a BVH (`.bvh`, `.bvh.gz`) mapped with `profile` or, when `None`,
/// the profile detected from its skeleton. Canonicalized at `fps`.
pub fn load_motion(path: &Path, profile: Option<RigProfile>, fps: f64) -> Result<Loaded, SourceError> {
    if path.to_string_lossy().to_ascii_lowercase().ends_with(".npz") {
        SmplSource::default().load(path, fps)
    } else {
        BvhSource { profile, fps_override: None }.load(path, fps)
    }
}

/// SMPL, SMPL-H and SMPL-X parameter files (AMASS-style or per-frame estimator output).
#[derive(Clone, Debug, Default)]
pub struct SmplSource {
    /// Reader options (fps override, world up axis).
    pub options: SmplOptions,
}

impl MotionSource for SmplSource {
    fn load(&self, path: &Path, fps: f64) -> Result<Loaded, SourceError> {
        let s = read_smpl_npz(path, &self.options)?;
        let native = NativeFrames {
            fps: s.motion.fps,
            names: (0..21).flat_map(|j| ["x", "y", "z"].map(move |a| format!("body_pose.{j}.{a}"))).collect(),
            values: s.motion.poses.clone(),
        };
        Ok(Loaded {
            native,
            motion: s.motion.resample(fps),
            rig: format!("smpl-{:?}", s.layout).to_lowercase(),
            raw_max_abs_axis_angle: Some(s.raw_max_abs_axis_angle),
            dropped_leading: 0,
            notes: vec![],
        })
    }
}
