//! Scene builder: Unitree's G1 29-DoF MJCF turned into a self-contained MuJoCo scene.
//!
//! Unitree's `g1_29dof_rev_1_0.xml` (hardware limits, vendored in `assets/robots/unitree_g1`) draws
//! and collides with STL meshes that are not shipped. The builder keeps its bodies, inertials, joints,
//! IMU sites and the four contact spheres under each foot, drops every mesh geom, and fits collision
//! capsules to each link: one capsule along every bone (body origin to child body origin, the link's
//! kinematic extent), radii from [`link_radius`] (chosen to match the G1's published silhouette:
//! thigh 5.5 cm, shin 4.5 cm, upper arm 3.5 cm, forearm 3 cm), plus a pelvis sphere, a torso box, a
//! head sphere and a hand capsule. It adds:
//!
//! - PD position actuators on all 29 joints ([`Gains`]), armature 0.01 kg m^2 on every joint;
//! - the egocentric camera `ego` where the real head camera is (the URDF's `d435_joint` on
//!   `torso_link`: position 0.0576 0.0175 0.4299 m, pitch 0.8308 rad down), fovy 60 degrees;
//! - hand sites `left_grasp` / `right_grasp` (palm centre) for grasp distances;
//! - the task's furniture and free objects, and one inactive weld per (hand, object) pair that the
//!   environment switches on to grasp.
//!
//! Conventions: world Z up, the robot starts at the origin facing +X. `qpos[0..7]` is the pelvis
//! free joint (position, quaternion w x y z), `qpos[7..36]` the 29 joints in model order, then 7 per
//! object. Timestep 1/600 s (20 substeps per 30 Hz control frame). Collision classes: robot geoms
//! have contype 2 / conaffinity 1 and world geoms 1 / 3, so the robot touches the world and objects
//! but never itself.

use std::fmt::Write as _;

use thiserror::Error;

/// Unitree's G1 29-DoF model (hardware limits).
pub const G1_XML: &str = include_str!("../../../assets/robots/unitree_g1/g1_29dof_rev_1_0.xml");

/// Physics timestep, seconds.
pub const TIMESTEP: f64 = 1.0 / 600.0;
/// Control rate, Hz (also the frame rate of every video and dataset).
pub const CONTROL_FPS: u32 = 30;
/// Control rate, Hz, as a float.
pub const CONTROL_HZ: f64 = CONTROL_FPS as f64;
/// Physics steps per control frame.
pub const SUBSTEPS: usize = 20;
const _: () = assert!(SUBSTEPS as u32 * CONTROL_FPS == 600, "20 steps of 1/600 s make one 30 Hz frame");
/// Number of robot joints.
pub const NJ: usize = 29;
/// `qpos` entries of the robot (free joint 7 + joints).
pub const ROBOT_NQ: usize = 7 + NJ;
/// `qvel` entries of the robot (free joint 6 + joints).
pub const ROBOT_NV: usize = 6 + NJ;

/// A scene could not be built.
#[derive(Debug, Error)]
pub enum SceneError {
    /// The robot MJCF did not parse.
    #[error("robot MJCF: {0}")]
    Xml(#[from] roxmltree::Error),
    /// The robot MJCF lacks something the builder needs.
    #[error("robot MJCF: {0}")]
    Model(String),
}

/// PD gains of one joint group: `tau = kp (q_target - q) - kd qdot`, clipped at the joint's
/// hardware torque limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// Stiffness, N m / rad.
    pub kp: f64,
    /// Damping, N m s / rad.
    pub kd: f64,
}

/// Gains per joint group. Legs and waist are stiff (kp 600 / kd 12 stands the G1 without help in
/// the sim spike; kp 40 fell in 1 s), arms softer (their motors give 25 N m), wrists softest (5 N m).
pub fn gains_for(joint: &str) -> Gains {
    if joint.contains("wrist") {
        Gains { kp: 20.0, kd: 0.5 }
    } else if joint.contains("shoulder") || joint.contains("elbow") {
        Gains { kp: 100.0, kd: 2.0 }
    } else {
        Gains { kp: 600.0, kd: 12.0 }
    }
}

/// Capsule radius for the bone from `body` to its child, metres.
fn link_radius(body: &str) -> f64 {
    if body.contains("hip") {
        0.055
    } else if body.contains("knee") {
        0.045
    } else if body.contains("shoulder") {
        0.035
    } else if body.contains("elbow") || body.contains("wrist") {
        0.03
    } else {
        0.04
    }
}

/// Shape of a free object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shape {
    /// A box.
    Cube,
    /// An upright cylinder.
    Cylinder,
    /// A sphere.
    Sphere,
}

/// A free object of the scene (a body with a free joint).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSpec {
    /// Body name.
    pub name: String,
    /// Shape.
    pub shape: Shape,
    /// Half extents for a cube; (radius, half height, -) for a cylinder; (radius, -, -) for a sphere; metres.
    pub size: [f64; 3],
    /// Mass, kg.
    pub mass: f64,
    /// RGBA colour.
    pub rgba: [f64; 4],
    /// Initial position of its centre, metres.
    pub pos: [f64; 3],
    /// Hands that may weld to it: `left`, `right` or both.
    pub hands: Vec<Hand>,
}

/// A static box of the furniture (table top, leg, container wall).
#[derive(Clone, Debug, PartialEq)]
pub struct StaticBox {
    /// Geom name.
    pub name: String,
    /// Centre, metres.
    pub pos: [f64; 3],
    /// Half extents, metres.
    pub half: [f64; 3],
    /// RGBA colour.
    pub rgba: [f64; 4],
}

/// A hand of the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Hand {
    /// Left hand.
    Left,
    /// Right hand.
    Right,
}

impl Hand {
    /// Both hands, left first (the order of the grip dimensions).
    pub const BOTH: [Hand; 2] = [Hand::Left, Hand::Right];

    /// `left` or `right`.
    pub fn side(self) -> &'static str {
        match self {
            Hand::Left => "left",
            Hand::Right => "right",
        }
    }

    /// The body the hand's weld attaches to.
    pub fn body(self) -> String {
        format!("{}_wrist_yaw_link", self.side())
    }

    /// The palm-centre site used for grasp distances.
    pub fn site(self) -> String {
        format!("{}_grasp", self.side())
    }
}

/// Name of the weld between a hand and an object.
pub fn weld_name(hand: Hand, object: &str) -> String {
    format!("grasp_{}_{}", hand.side(), object)
}

/// Palm centre in the wrist-yaw link's frame, metres (the rubber hand extends along +X).
pub const PALM: [f64; 3] = [0.09, 0.0, 0.0];

/// Everything a task puts into the scene.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneSpec {
    /// Furniture.
    pub statics: Vec<StaticBox>,
    /// Free objects, in `qpos` order after the robot.
    pub objects: Vec<ObjectSpec>,
}

/// Builds the scene MJCF for a task's furniture and objects.
pub fn build_scene(spec: &SceneSpec) -> Result<String, SceneError> {
    let doc = roxmltree::Document::parse(G1_XML)?;
    let pelvis = doc
        .descendants()
        .find(|n| n.has_tag_name("body") && n.attribute("name") == Some("pelvis"))
        .ok_or_else(|| SceneError::Model("no pelvis body".into()))?;
    let mut joints = Vec::new();
    let mut robot = String::new();
    write_body(pelvis, 2, &mut robot, &mut joints)?;
    if joints.len() != NJ {
        return Err(SceneError::Model(format!("expected {NJ} hinge joints, found {}", joints.len())));
    }

    let mut x = String::new();
    let _ = writeln!(x, "<mujoco model=\"wbwam_g1_scene\">");
    let _ = writeln!(x, "  <compiler angle=\"radian\" autolimits=\"true\"/>");
    let _ = writeln!(x, "  <option timestep=\"{TIMESTEP}\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"10\"/>");
    // Shadows, reflections and multisampling off: 224x224 renders at ~200 fps on llvmpipe instead of ~15.
    let _ = writeln!(x, "  <visual><global offwidth=\"640\" offheight=\"480\"/><quality shadowsize=\"0\" offsamples=\"0\"/><headlight ambient=\"0.45 0.45 0.45\" diffuse=\"0.5 0.5 0.5\" specular=\"0.1 0.1 0.1\"/></visual>");
    let _ = writeln!(x, "  <default>");
    let _ = writeln!(x, "    <joint armature=\"0.01\" damping=\"0.1\"/>");
    let _ = writeln!(x, "    <geom contype=\"2\" conaffinity=\"1\" friction=\"1 0.02 0.001\" condim=\"3\"/>");
    let _ = writeln!(x, "    <default class=\"world\"><geom contype=\"1\" conaffinity=\"3\" condim=\"4\" friction=\"1 0.02 0.001\"/></default>");
    let _ = writeln!(x, "    <default class=\"visual\"><geom contype=\"0\" conaffinity=\"0\" group=\"1\" density=\"0\"/></default>");
    let _ = writeln!(x, "  </default>");
    let _ = writeln!(x, "  <asset>");
    let _ = writeln!(x, "    <texture type=\"2d\" name=\"floor\" builtin=\"checker\" rgb1=\"0.55 0.55 0.5\" rgb2=\"0.45 0.45 0.42\" width=\"256\" height=\"256\"/>");
    let _ = writeln!(x, "    <material name=\"floor\" texture=\"floor\" texrepeat=\"8 8\" texuniform=\"true\" reflectance=\"0\"/>");
    let _ = writeln!(x, "    <texture type=\"skybox\" builtin=\"gradient\" rgb1=\"0.75 0.8 0.86\" rgb2=\"0.35 0.4 0.48\" width=\"64\" height=\"64\"/>");
    let _ = writeln!(x, "  </asset>");
    let _ = writeln!(x, "  <worldbody>");
    let _ = writeln!(x, "    <light pos=\"0 0 4\" dir=\"0 0 -1\" directional=\"true\" castshadow=\"false\" diffuse=\"0.6 0.6 0.6\"/>");
    let _ = writeln!(x, "    <geom name=\"floor\" class=\"world\" type=\"plane\" size=\"0 0 0.05\" material=\"floor\"/>");
    let _ = writeln!(x, "    <camera name=\"overview\" pos=\"1.9 -1.6 1.6\" xyaxes=\"0.814 0.581 0 -0.21 0.294 0.932\" fovy=\"55\"/>");
    let _ = writeln!(x, "    <camera name=\"overview_left\" pos=\"1.9 1.6 1.6\" xyaxes=\"-0.707 0.707 0 -0.309 -0.309 0.899\" fovy=\"55\"/>");
    for s in &spec.statics {
        let _ = writeln!(
            x,
            "    <geom name=\"{}\" class=\"world\" type=\"box\" pos=\"{}\" size=\"{}\" rgba=\"{}\"/>",
            s.name,
            fmt3(s.pos),
            fmt3(s.half),
            fmt4(s.rgba)
        );
    }
    x.push_str(&robot);
    for o in &spec.objects {
        let (kind, size) = match o.shape {
            Shape::Cube => ("box", fmt3(o.size)),
            Shape::Cylinder => ("cylinder", format!("{} {}", o.size[0], o.size[1])),
            Shape::Sphere => ("sphere", format!("{}", o.size[0])),
        };
        let _ = writeln!(x, "    <body name=\"{}\" pos=\"{}\">", o.name, fmt3(o.pos));
        let _ = writeln!(x, "      <freejoint name=\"{}_free\"/>", o.name);
        let _ = writeln!(
            x,
            "      <geom name=\"{}_geom\" class=\"world\" type=\"{kind}\" size=\"{size}\" mass=\"{}\" rgba=\"{}\"/>",
            o.name,
            o.mass,
            fmt4(o.rgba)
        );
        let _ = writeln!(x, "    </body>");
    }
    let _ = writeln!(x, "  </worldbody>");
    let welds: Vec<(Hand, &ObjectSpec)> = spec.objects.iter().flat_map(|o| o.hands.iter().map(move |&h| (h, o))).collect();
    if !welds.is_empty() {
        let _ = writeln!(x, "  <equality>");
        for (hand, o) in welds {
            // relpose is set by the environment when the grasp closes, so the object is held where it was.
            let _ = writeln!(
                x,
                "    <weld name=\"{}\" body1=\"{}\" body2=\"{}\" active=\"false\" solref=\"0.02 1\"/>",
                weld_name(hand, &o.name),
                hand.body(),
                o.name
            );
        }
        let _ = writeln!(x, "  </equality>");
    }
    let _ = writeln!(x, "  <actuator>");
    for j in &joints {
        let g = gains_for(&j.name);
        let _ = writeln!(
            x,
            "    <position name=\"{0}\" joint=\"{0}\" kp=\"{1}\" kv=\"{2}\" ctrlrange=\"{3} {4}\" forcerange=\"{5} {6}\"/>",
            j.name, g.kp, g.kd, j.range[0], j.range[1], -j.torque, j.torque
        );
    }
    let _ = writeln!(x, "  </actuator>");
    let _ = writeln!(x, "</mujoco>");
    Ok(x)
}

/// A hinge joint of the robot as the MJCF states it.
#[derive(Clone, Debug, PartialEq)]
pub struct JointInfo {
    /// Joint name.
    pub name: String,
    /// Hardware range, radians.
    pub range: [f64; 2],
    /// Hardware torque limit, N m.
    pub torque: f64,
}

/// The 29 joints of Unitree's G1 model in model order.
pub fn g1_joints() -> Result<Vec<JointInfo>, SceneError> {
    let doc = roxmltree::Document::parse(G1_XML)?;
    doc.descendants()
        .filter(|n| n.has_tag_name("joint") && n.attribute("type") != Some("free"))
        .map(joint_info)
        .collect()
}

fn joint_info(n: roxmltree::Node) -> Result<JointInfo, SceneError> {
    let name = n.attribute("name").ok_or_else(|| SceneError::Model("joint without a name".into()))?.to_string();
    let range = parse_vec(n.attribute("range").unwrap_or(""));
    let torque = parse_vec(n.attribute("actuatorfrcrange").unwrap_or(""));
    if range.len() != 2 || torque.len() != 2 {
        return Err(SceneError::Model(format!("joint {name}: range and actuatorfrcrange need 2 numbers")));
    }
    Ok(JointInfo { name, range: [range[0], range[1]], torque: torque[1] })
}

fn parse_vec(s: &str) -> Vec<f64> {
    s.split_whitespace().filter_map(|t| t.parse().ok()).collect()
}

fn fmt3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

fn fmt4(v: [f64; 4]) -> String {
    format!("{} {} {} {}", v[0], v[1], v[2], v[3])
}

/// Writes one robot body with its collision shapes and recurses into its children.
fn write_body(n: roxmltree::Node, depth: usize, out: &mut String, joints: &mut Vec<JointInfo>) -> Result<(), SceneError> {
    let pad = "  ".repeat(depth);
    let name = n.attribute("name").unwrap_or("");
    let mut attrs = format!("name=\"{name}\"");
    for key in ["pos", "quat"] {
        if let Some(v) = n.attribute(key) {
            let _ = write!(attrs, " {key}=\"{v}\"");
        }
    }
    let _ = writeln!(out, "{pad}<body {attrs}>");
    let inner = "  ".repeat(depth + 1);
    for c in n.children().filter(|c| c.is_element()) {
        match c.tag_name().name() {
            "inertial" | "site" => {
                let _ = writeln!(out, "{inner}<{} {}/>", c.tag_name().name(), copy_attrs(c, &[]));
            }
            "joint" if c.attribute("type") == Some("free") => {
                let _ = writeln!(out, "{inner}<freejoint name=\"{}\"/>", c.attribute("name").unwrap_or("floating_base_joint"));
            }
            "joint" => {
                joints.push(joint_info(c)?);
                let _ = writeln!(out, "{inner}<joint {}/>", copy_attrs(c, &["actuatorfrcrange"]));
            }
            // Non-mesh geoms are the foot contact spheres and the shoulder cylinders: kept as they are.
            "geom" if c.attribute("type").unwrap_or("sphere") != "mesh" => {
                let _ = writeln!(out, "{inner}<geom {}/>", copy_attrs(c, &[]));
            }
            _ => {}
        }
    }
    for c in n.children().filter(|c| c.has_tag_name("body")) {
        let p = parse_vec(c.attribute("pos").unwrap_or("0 0 0"));
        let len = (p.iter().map(|v| v * v).sum::<f64>()).sqrt();
        if p.len() == 3 && len > 0.04 && !name.starts_with("waist") && name != "pelvis" && name != "torso_link" {
            let _ = writeln!(
                out,
                "{inner}<geom type=\"capsule\" fromto=\"0 0 0 {} {} {}\" size=\"{}\" rgba=\"0.62 0.64 0.68 1\"/>",
                p[0],
                p[1],
                p[2],
                link_radius(name)
            );
        }
    }
    match name {
        "pelvis" => {
            let _ = writeln!(out, "{inner}<geom type=\"sphere\" pos=\"0 0 -0.06\" size=\"0.09\" rgba=\"0.25 0.25 0.28 1\"/>");
        }
        "torso_link" => {
            let _ = writeln!(out, "{inner}<geom type=\"box\" pos=\"0 0 0.19\" size=\"0.07 0.1 0.12\" rgba=\"0.62 0.64 0.68 1\"/>");
            let _ = writeln!(out, "{inner}<geom class=\"visual\" type=\"sphere\" pos=\"-0.005 0 0.44\" size=\"0.05\" rgba=\"0.15 0.15 0.17 1\"/>");
            // The camera looks along its -Z with +Y up: -Z is the d435 frame's X, +Y its Z.
            let (s, c) = 0.8308_f64.sin_cos();
            let _ = writeln!(
                out,
                "{inner}<camera name=\"ego\" pos=\"0.0576235 0.01753 0.42987\" xyaxes=\"0 -1 0 {s:.6} 0 {c:.6}\" fovy=\"60\"/>"
            );
        }
        n if n.ends_with("ankle_roll_link") => {
            let _ = writeln!(out, "{inner}<geom class=\"visual\" type=\"box\" pos=\"0.035 0 -0.017\" size=\"0.085 0.035 0.013\" rgba=\"0.2 0.2 0.22 1\"/>");
        }
        n if n.ends_with("wrist_yaw_link") => {
            let side = if n.starts_with("left") { "left" } else { "right" };
            let _ = writeln!(out, "{inner}<geom type=\"capsule\" fromto=\"0.01 0 0 0.12 0 0\" size=\"0.025\" rgba=\"0.3 0.3 0.32 1\"/>");
            let _ = writeln!(out, "{inner}<site name=\"{side}_grasp\" pos=\"{}\" size=\"0.01\"/>", fmt3(PALM));
        }
        _ => {}
    }
    for c in n.children().filter(|c| c.has_tag_name("body")) {
        write_body(c, depth + 1, out, joints)?;
    }
    let _ = writeln!(out, "{pad}</body>");
    Ok(())
}

fn copy_attrs(n: roxmltree::Node, skip: &[&str]) -> String {
    n.attributes()
        .filter(|a| !skip.contains(&a.name()))
        .map(|a| format!("{}=\"{}\"", a.name(), a.value()))
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use mujoco_rs::prelude::*;

    fn scene() -> (SceneSpec, MjModel) {
        let spec = SceneSpec {
            statics: vec![StaticBox { name: "table".into(), pos: [0.6, 0.0, 0.35], half: [0.2, 0.3, 0.35], rgba: [0.5; 4] }],
            objects: vec![ObjectSpec { name: "cube".into(), shape: Shape::Cube, size: [0.03; 3], mass: 0.2, rgba: [1.0; 4], pos: [0.5, 0.0, 0.75], hands: vec![Hand::Right] }],
        };
        let model = MjModel::from_xml_string(&build_scene(&spec).unwrap()).unwrap();
        (spec, model)
    }

    #[test]
    fn robot_touches_the_world_but_never_itself() {
        let (_, m) = scene();
        let pelvis = m.name_to_id(MjtObjBase::mjOBJ_BODY, "pelvis").unwrap() as i32;
        let (mut robot, mut world) = (0, 0);
        for g in 0..m.ngeom() as usize {
            let (t, a) = (m.geom_contype()[g], m.geom_conaffinity()[g]);
            if t == 0 && a == 0 {
                continue; // visual only
            }
            if m.body_rootid()[m.geom_bodyid()[g] as usize] == pelvis {
                robot += 1;
                assert_eq!((t, a), (2, 1), "robot geom {g}");
            } else {
                world += 1;
                assert_eq!((t, a), (1, 3), "world geom {g}");
            }
        }
        // The collision rule: (t1 & a2) | (t2 & a1).
        let collide = |x: (i32, i32), y: (i32, i32)| (x.0 & y.1) | (y.0 & x.1) != 0;
        assert!(!collide((2, 1), (2, 1)) && collide((2, 1), (1, 3)) && collide((1, 3), (1, 3)));
        assert_eq!(world, 3, "floor, table, cube");
        assert!(robot > 0);
        let colliding = |body: &str| {
            let b = m.name_to_id(MjtObjBase::mjOBJ_BODY, body).unwrap() as i32;
            (0..m.ngeom() as usize).filter(|&g| m.geom_bodyid()[g] == b && m.geom_contype()[g] != 0).count()
        };
        for side in ["left", "right"] {
            for link in ["hip_yaw_link", "knee_link", "shoulder_yaw_link", "elbow_link", "wrist_yaw_link"] {
                assert!(colliding(&format!("{side}_{link}")) >= 1, "{side}_{link} has a collision shape");
            }
            assert_eq!(colliding(&format!("{side}_ankle_roll_link")), 4, "the four contact spheres under each foot");
        }
        assert!(colliding("pelvis") >= 1 && colliding("torso_link") >= 1);
    }

    #[test]
    fn actuators_carry_the_stated_gains_and_hardware_limits() {
        let (_, m) = scene();
        let joints = g1_joints().unwrap();
        assert_eq!(m.nu() as usize, NJ);
        for (k, j) in joints.iter().enumerate() {
            let g = gains_for(&j.name);
            // A position actuator: force = kp * ctrl - kp * q - kv * qdot.
            assert_eq!(m.actuator_gainprm()[k][0], g.kp, "{}", j.name);
            assert_eq!(m.actuator_biasprm()[k][1], -g.kp, "{}", j.name);
            assert_eq!(m.actuator_biasprm()[k][2], -g.kd, "{}", j.name);
            assert_eq!(m.actuator_ctrlrange()[k], j.range, "{}", j.name);
            assert_eq!(m.actuator_forcerange()[k], [-j.torque, j.torque], "{}", j.name);
        }
        for d in 6..6 + NJ {
            assert!((m.dof_armature()[d] - 0.01).abs() < 1e-12);
        }
    }

    #[test]
    fn ego_camera_sits_where_the_d435_is_and_welds_start_open() {
        let (_, m) = scene();
        let cam = m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "ego").unwrap();
        let torso = m.name_to_id(MjtObjBase::mjOBJ_BODY, "torso_link").unwrap();
        assert_eq!(m.cam_bodyid()[cam] as usize, torso);
        let p = m.cam_pos()[cam];
        assert!((p[0] - 0.0576235).abs() < 1e-9 && (p[1] - 0.01753).abs() < 1e-9 && (p[2] - 0.42987).abs() < 1e-9);
        // Optical axis (camera -Z) in the torso frame: forward and 0.8308 rad below horizontal.
        let q = m.cam_quat()[cam];
        let r = wbwam_motion::Quat { w: q[0], x: q[1], y: q[2], z: q[3] };
        let look = r.rotate([0.0, 0.0, -1.0]);
        assert!((look[2].atan2(look[0]) + 0.8308).abs() < 1e-6, "{look:?}");
        assert!(look[1].abs() < 1e-9);
        assert_eq!(m.neq(), 1);
        let data = MjData::new(&m);
        assert!(!data.eq_active()[0], "grasp welds start inactive");
        assert!((m.opt().timestep - TIMESTEP).abs() < 1e-15);
    }
}
