//! The unified 63-D motion space of WholeBodyWAM.
//!
//! Every source (BVH of any rig, SMPL-family parameter files, later humanoid joint states) becomes a
//! [`CanonicalMotion`]: frames of 21 local joint rotations as axis-angle (63 floats, root-free) on the
//! canonical SMPL-X body skeleton of [`skeleton`], with root orientation and translation beside it.
//! This crate has no numeric-engine dependency.

pub mod bvh;
pub mod canonicalize;
pub mod motion;
pub mod npz;
pub mod rig;
pub mod rotation;
pub mod skeleton;
pub mod smpl;
pub mod source;
pub mod synthetic;

pub use motion::{mpjre_degrees, CanonicalMotion, CANONICAL_FPS};
pub use rotation::{Axis, EulerOrder, Quat, Vec3};
