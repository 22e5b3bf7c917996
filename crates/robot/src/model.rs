//! One kinematic tree for MJCF and URDF robots.
//!
//! Bodies are stored depth-first, so a body's parent always comes before it and `bodies[0]` is the
//! root (the floating base of a humanoid, `pelvis`). Every body carries its pose in its parent's
//! frame at joint zero and at most one hinge joint. Fixed frames (MJCF sites and bodies without a
//! joint, URDF fixed joints) are bodies too, of kind [`BodyKind::Site`] or a jointless
//! [`BodyKind::Link`], so toe, hand and head frames are targets like any link. Movable joints are
//! numbered in model order, which for both formats is the depth-first order of the tree (= MuJoCo
//! `qpos[7..]` for a floating-base robot).

use std::path::{Path, PathBuf};

use wbwam_motion::{Quat, Vec3};

/// A problem loading a robot model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not well-formed XML.
    #[error("{path}:{line}: malformed XML: {message}")]
    Xml { path: PathBuf, line: u32, message: String },
    /// An element or attribute is missing or has a bad value.
    #[error("{path}:{line}: {message}")]
    Invalid { path: PathBuf, line: u32, message: String },
    /// The file extension names no known format.
    #[error("{path}: unknown robot model format (expected .xml/.mjcf for MJCF or .urdf)")]
    UnknownFormat { path: PathBuf },
}

/// What a body is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    /// A rigid link (MJCF `<body>`, URDF `<link>`).
    Link,
    /// A fixed frame on a link (MJCF `<site>`), with no mass of its own.
    Site,
}

/// A body of the kinematic tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// Name, unique in the model.
    pub name: String,
    /// Parent body; `None` only for the root.
    pub parent: Option<usize>,
    /// Position in the parent frame at joint zero, metres.
    pub pos: Vec3,
    /// Orientation in the parent frame at joint zero.
    pub quat: Quat,
    /// The hinge joint that moves this body relative to its parent, if any.
    pub joint: Option<usize>,
    /// Link or site.
    pub kind: BodyKind,
}

/// A hinge (revolute) joint.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// Name, unique in the model.
    pub name: String,
    /// The body this joint moves.
    pub body: usize,
    /// Unit rotation axis in the body frame.
    pub axis: Vec3,
    /// Point on the axis in the body frame, metres (MJCF `joint pos`; zero for URDF).
    pub anchor: Vec3,
    /// Position limits `[lo, hi]` in radians, when the model states them.
    pub range: Option<[f64; 2]>,
}

/// A robot's kinematic tree.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModel {
    /// The model's name (MJCF `model`, URDF `robot name`).
    pub name: String,
    /// Bodies, depth-first; `bodies[0]` is the root.
    pub bodies: Vec<Body>,
    /// Movable joints in model order.
    pub joints: Vec<Joint>,
    /// Whether the root has a free joint (a floating base).
    pub floating_base: bool,
    /// Elements the loader ignored, one line each (unknown elements are not errors).
    pub warnings: Vec<String>,
}

impl RobotModel {
    /// Number of movable joints (the robot's joint-state dimension `d_e`).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Index of the body (link or site) named `name`.
    pub fn body_index(&self, name: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.name == name)
    }

    /// Index of the joint named `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Joint names in model order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Whether body `a` is `b` or one of its ancestors.
    pub fn is_ancestor(&self, a: usize, mut b: usize) -> bool {
        loop {
            if a == b {
                return true;
            }
            match self.bodies[b].parent {
                Some(p) => b = p,
                None => return false,
            }
        }
    }

    /// Checks the invariants every loader must establish: parents first, joints pointing at their
    /// bodies, unit axes, ordered limits, unique names.
    pub fn validate(&self) -> Result<(), InvalidModel> {
        if self.bodies.is_empty() {
            return Err(InvalidModel::NoBodies);
        }
        for (i, b) in self.bodies.iter().enumerate() {
            let body = || b.name.clone();
            match b.parent {
                None if i != 0 => return Err(InvalidModel::Orphan { body: body() }),
                Some(p) if p >= i => return Err(InvalidModel::BeforeParent { body: body() }),
                _ => {}
            }
            if let Some(j) = b.joint {
                if self.joints.get(j).map(|jt| jt.body) != Some(i) {
                    return Err(InvalidModel::BodyJoint { body: body(), joint: j });
                }
            }
            if self.bodies[..i].iter().any(|o| o.name == b.name) {
                return Err(InvalidModel::DuplicateBody { body: body() });
            }
        }
        for (j, jt) in self.joints.iter().enumerate() {
            let joint = || jt.name.clone();
            if self.bodies.get(jt.body).and_then(|b| b.joint) != Some(j) {
                return Err(InvalidModel::JointBody { joint: joint() });
            }
            let norm = wbwam_motion::rotation::norm(jt.axis);
            if (norm - 1.0).abs() > 1e-9 {
                return Err(InvalidModel::Axis { joint: joint(), norm });
            }
            if let Some([lo, hi]) = jt.range {
                if lo.is_nan() || hi.is_nan() || lo > hi {
                    return Err(InvalidModel::Range { joint: joint(), lo, hi });
                }
            }
            if self.joints[..j].iter().any(|o| o.name == jt.name) {
                return Err(InvalidModel::DuplicateJoint { joint: joint() });
            }
        }
        Ok(())
    }

    /// Loads an MJCF (`.xml`, `.mjcf`) or URDF (`.urdf`) file.
    pub fn load(path: impl AsRef<Path>) -> Result<RobotModel, ModelError> {
        let path = path.as_ref();
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        match ext.as_str() {
            "xml" | "mjcf" => crate::mjcf::load(path),
            "urdf" => crate::urdf::load(path),
            _ => Err(ModelError::UnknownFormat { path: path.to_path_buf() }),
        }
    }
}

/// A broken invariant of a [`RobotModel`] (see [`RobotModel::validate`]).
#[derive(Debug, thiserror::Error)]
pub enum InvalidModel {
    /// No bodies at all.
    #[error("the model has no bodies")]
    NoBodies,
    /// A body other than the root without a parent.
    #[error("body `{body}` has no parent but is not the root")]
    Orphan {
        /// The body.
        body: String,
    },
    /// A body listed before its parent.
    #[error("body `{body}` comes before its parent")]
    BeforeParent {
        /// The body.
        body: String,
    },
    /// A body's joint points at another body.
    #[error("body `{body}` and joint {joint} disagree")]
    BodyJoint {
        /// The body.
        body: String,
        /// Its joint's index.
        joint: usize,
    },
    /// Two bodies share a name.
    #[error("body name `{body}` is used twice")]
    DuplicateBody {
        /// The name.
        body: String,
    },
    /// A joint's body does not point back at it.
    #[error("joint `{joint}` and its body disagree")]
    JointBody {
        /// The joint.
        joint: String,
    },
    /// A joint axis that is not a unit vector.
    #[error("joint `{joint}` axis is not unit ({norm})")]
    Axis {
        /// The joint.
        joint: String,
        /// The axis's length.
        norm: f64,
    },
    /// A joint range that is empty or NaN.
    #[error("joint `{joint}` range {lo} .. {hi} is empty")]
    Range {
        /// The joint.
        joint: String,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// Two joints share a name.
    #[error("joint name `{joint}` is used twice")]
    DuplicateJoint {
        /// The name.
        joint: String,
    },
}
