//! The unified 63-D motion space of WholeBodyWAM.
//!
//! Every source (BVH of any rig, SMPL-family parameter files, later humanoid joint states) becomes a
//! [`CanonicalMotion`]: frames of 21 local joint rotations as axis-angle (63 floats, root-free) on the
//! canonical SMPL-X body skeleton of [`skeleton`], with root orientation and translation beside it.
//! This crate has no numeric-engine dependency.

pub mod bvh;
pub mod canonicalize;
pub mod gzip;
pub mod mirror;
pub mod motion;
pub mod npz;
pub mod orientation;
pub mod rig;
pub mod rig_geometry;
pub mod rotation;
pub mod skeleton;
pub mod smpl;
pub mod source;
pub mod synthetic;

pub use motion::{mpjre_degrees, CanonicalMotion, CANONICAL_FPS};
pub use rotation::{Axis, EulerOrder, Quat, Vec3};

/// The shared motion data of this checkout: `$WBWAM_SHARED_DATA`, else `shared/data` beside the
/// repository whose crate folder is `crate_dir` (`crates/NAME`), when its `MANIFEST.tsv` is there.
/// Otherwise `None`, and the reason is printed: tests that need the data call this and skip.
pub fn shared_data_or_skip(crate_dir: &str) -> Option<std::path::PathBuf> {
    let root = std::env::var_os("WBWAM_SHARED_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(crate_dir).join("../../../shared/data"));
    if root.join("MANIFEST.tsv").is_file() {
        return Some(root);
    }
    eprintln!("skipped: no shared motion data at {} (set WBWAM_SHARED_DATA)", root.display());
    None
}
