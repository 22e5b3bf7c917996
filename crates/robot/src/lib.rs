//! Humanoid embodiments: robot models (MJCF and URDF into one kinematic tree), forward kinematics and
//! Jacobians, GMR-style whole-body IK retargeting of canonical human motion onto a robot, and readers
//! and writers of robot joint-state motion. No numeric-engine dependency.
//!
//! Conventions, stated once here: the robot world is Z up, metres and radians; quaternions are the
//! motion library's `Quat` (scalar first) in memory, while the Unitree CSV and the `.npz` output store
//! them x, y, z, w (scalar last) as Unitree does.

pub mod agreement;
pub mod builtin;
pub mod describe;
pub mod gmr;
pub mod humanoid;
pub mod ik;
pub mod kinematics;
pub mod lerobot_motion;
pub mod mjcf;
pub mod model;
pub mod pipeline;
pub mod retarget;
pub mod urdf;
mod xml;

pub use kinematics::{Pose, RobotState};
pub use model::{Body, BodyKind, Joint, ModelError, RobotModel};
pub use humanoid::{HumanoidError, JointStateMotion};
