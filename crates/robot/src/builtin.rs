//! Robots built into the binary, so `--robot g1` works on a fresh machine without `../shared`.
//!
//! The files under `assets/robots/` are byte copies of the upstream files (Unitree's BSD-3-Clause
//! models and GMR's MIT IK configs; licenses beside them), except `gmr/smplx_to_g1.hip-yaw.json`, ours:
//! GMR's `smplx_to_g1.json` with its four hip tasks on `hip_yaw_link`. Meshes are not shipped:
//! kinematics needs only the bodies and joints.

use std::path::Path;

use crate::gmr::IkConfig;
use crate::model::{ModelError, RobotModel};
use crate::{mjcf, urdf};

/// Where the soles of a robot's feet are: points on a foot body, in its frame, metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Foot {
    /// The body the points are fixed to.
    pub body: String,
    /// Sole points in the body frame.
    pub sole: Vec<[f64; 3]>,
}

/// Everything retargeting needs to know about one robot.
#[derive(Clone, Debug)]
pub struct RobotSpec {
    /// Short name (`g1`).
    pub name: String,
    /// The model IK runs on.
    pub model: RobotModel,
    /// The canonical path's IK configuration (GMR's format, SMPL-X body names of the canonical
    /// skeleton). For the G1 `smplx_to_g1.hip-yaw.json`: GMR's `smplx_to_g1.json` (still shipped,
    /// selectable with `--ik-config`) with the four hip tasks on `hip_yaw_link`.
    pub smplx_config: IkConfig,
    /// GMR's LAFAN1 BVH configuration, when the robot has one.
    pub lafan1_config: Option<IkConfig>,
    /// Hardware joint limits (the URDF's), model order, radians: what counts as a violation.
    pub hardware_limits: Vec<[f64; 2]>,
    /// The feet, for ground contact.
    pub feet: Vec<Foot>,
}

/// A problem building a built-in robot.
#[derive(Debug, thiserror::Error)]
pub enum BuiltinError {
    /// No robot of that name.
    #[error("unknown robot `{0}` (built in: g1)")]
    Unknown(String),
    /// A model file failed to load.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// An IK configuration failed to load.
    #[error(transparent)]
    Config(#[from] crate::gmr::IkConfigError),
    /// The hardware model and the IK model disagree.
    #[error("{0}")]
    Mismatch(String),
}

const G1_IK_MODEL: &str = include_str!("../../../assets/robots/unitree_g1/g1_mocap_29dof.gmr.xml");
const G1_URDF: &str = include_str!("../../../assets/robots/unitree_g1/g1_29dof_rev_1_0.urdf");
const G1_HW_MJCF: &str = include_str!("../../../assets/robots/unitree_g1/g1_29dof_rev_1_0.xml");
/// The G1's default SMPL-X config: GMR's `smplx_to_g1.json` with the thighs tracked on `hip_yaw_link`
/// (below the hip yaw joint, as GMR's LAFAN1 config tracks them), not `hip_roll_link`.
const G1_SMPLX: &str = include_str!("../../../assets/robots/gmr/smplx_to_g1.hip-yaw.json");
const G1_LAFAN1: &str = include_str!("../../../assets/robots/gmr/bvh_lafan1_to_g1.json");

/// The names `model_by_name` knows, with what each is.
pub const MODEL_NAMES: [(&str, &str); 3] = [
    ("g1", "Unitree G1 29-DoF, GMR's IK model (g1_mocap_29dof.gmr.xml)"),
    ("g1-hw", "Unitree G1 29-DoF rev 1.0 MJCF, hardware limits (g1_29dof_rev_1_0.xml)"),
    ("g1-urdf", "Unitree G1 29-DoF rev 1.0 URDF (g1_29dof_rev_1_0.urdf)"),
];

/// A built-in model by name (`g1`, `g1-hw`, `g1-urdf`), or `None`.
pub fn model_by_name(name: &str) -> Option<Result<RobotModel, ModelError>> {
    Some(match name {
        "g1" => mjcf::parse_str(G1_IK_MODEL, Path::new("assets/robots/unitree_g1/g1_mocap_29dof.gmr.xml")),
        "g1-hw" => mjcf::parse_str(G1_HW_MJCF, Path::new("assets/robots/unitree_g1/g1_29dof_rev_1_0.xml")),
        "g1-urdf" => urdf::parse_str(G1_URDF, Path::new("assets/robots/unitree_g1/g1_29dof_rev_1_0.urdf")),
        _ => return None,
    })
}

impl RobotSpec {
    /// A built-in robot by name.
    pub fn builtin(name: &str) -> Result<RobotSpec, BuiltinError> {
        match name {
            "g1" => RobotSpec::g1(),
            _ => Err(BuiltinError::Unknown(name.to_string())),
        }
    }

    /// The Unitree G1 29-DoF on GMR's IK model, with GMR's LAFAN1 config and our hip-yaw variant of
    /// GMR's SMPL-X config.
    pub fn g1() -> Result<RobotSpec, BuiltinError> {
        let model = model_by_name("g1").expect("g1 is built in")?;
        let hw = model_by_name("g1-urdf").expect("g1-urdf is built in")?;
        let hardware_limits = hardware_limits(&model, &hw)?;
        // The four contact spheres of Unitree's MJCF (radius 5 mm at z = -0.03), lowered by the radius.
        let sole = vec![[-0.05, 0.025, -0.035], [-0.05, -0.025, -0.035], [0.12, 0.03, -0.035], [0.12, -0.03, -0.035]];
        Ok(RobotSpec {
            name: "g1".into(),
            model,
            smplx_config: IkConfig::parse(G1_SMPLX, Path::new("assets/robots/gmr/smplx_to_g1.hip-yaw.json"))?,
            lafan1_config: Some(IkConfig::parse(G1_LAFAN1, Path::new("assets/robots/gmr/bvh_lafan1_to_g1.json"))?),
            hardware_limits,
            feet: vec![
                Foot { body: "left_ankle_roll_link".into(), sole: sole.clone() },
                Foot { body: "right_ankle_roll_link".into(), sole },
            ],
        })
    }

    /// The IK model's own joint ranges (GMR's), model order.
    pub fn ik_model_limits(&self) -> Vec<[f64; 2]> {
        self.model.joints.iter().zip(&self.hardware_limits).map(|(j, hw)| j.range.unwrap_or(*hw)).collect()
    }
}

/// The hardware model's limits in the IK model's joint order, matched by name.
fn hardware_limits(model: &RobotModel, hw: &RobotModel) -> Result<Vec<[f64; 2]>, BuiltinError> {
    model
        .joints
        .iter()
        .map(|j| {
            let k = hw
                .joint_index(&j.name)
                .ok_or_else(|| BuiltinError::Mismatch(format!("joint `{}` is not in the hardware model", j.name)))?;
            hw.joints[k].range.ok_or_else(|| BuiltinError::Mismatch(format!("hardware joint `{}` has no limit", j.name)))
        })
        .collect()
}
