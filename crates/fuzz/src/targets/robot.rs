//! Robot readers: humanoid joint states (Unitree CSV, plain and gzip; npz) and robot models (MJCF,
//! URDF).

use wbwam_motion::Quat;
use wbwam_robot::humanoid::{read_joint_npz, read_unitree_csv, write_joint_npz, write_unitree_csv, JointStateMotion};
use wbwam_robot::kinematics::{forward, Pose, RobotState};
use wbwam_robot::{mjcf, urdf, RobotModel};

use super::{input_path, npz_seed, scratch, utf8, write_input, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;
use crate::mutate::text::Flavor;
use crate::seeds;

/// The robot targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef { name: "humanoid-csv", entry: "wbwam_robot::humanoid::read_unitree_csv (a .csv file, G1 joints)", make: |s| csv(s, false) },
        TargetDef { name: "humanoid-csv-gz", entry: "wbwam_robot::humanoid::read_unitree_csv (a .csv.gz file, G1 joints)", make: |s| csv(s, true) },
        TargetDef { name: "humanoid-npz", entry: "wbwam_robot::humanoid::read_joint_npz", make: joint_npz },
        TargetDef { name: "mjcf", entry: "wbwam_robot::mjcf::parse_str, then RobotModel::validate and kinematics::forward at zero", make: |s| model(s, false) },
        TargetDef { name: "urdf", entry: "wbwam_robot::urdf::parse_str, then RobotModel::validate and kinematics::forward at zero", make: |s| model(s, true) },
    ]
}

fn quat(q: &Quat) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// Checks of a joint-state motion: finite everything, and its own `validate`.
pub fn check_joint_motion(m: &JointStateMotion) -> Result<(), String> {
    finite::positive("fps", m.fps)?;
    finite::all("dof_pos", &m.dof_pos)?;
    if let Some(p) = &m.root_pos {
        finite::all("root_pos", &p.iter().flatten().copied().collect::<Vec<f64>>())?;
    }
    if let Some(q) = &m.root_quat {
        finite::all("root_quat", &q.iter().flat_map(quat).collect::<Vec<f64>>())?;
    }
    m.validate().map_err(|e| format!("an accepted motion fails its own validate(): {e}"))
}

/// The G1 model's joint names (the CSV's columns after the root), from the built-in model.
fn g1_joints() -> anyhow::Result<Vec<String>> {
    let model = wbwam_robot::builtin::model_by_name("g1").ok_or_else(|| anyhow::anyhow!("no built-in g1"))??;
    Ok(model.joint_names().into_iter().map(str::to_owned).collect())
}

/// A smooth synthetic G1 motion, with or without a root pose.
fn g1_motion(names: &[String], frames: usize, root: bool) -> JointStateMotion {
    let d = names.len();
    let dof_pos = (0..frames * d).map(|i| 0.3 * ((i % d) as f64 * 0.7 + (i / d) as f64 * 0.2).sin()).collect();
    let root_pos = root.then(|| (0..frames).map(|t| [0.01 * t as f64, 0.0, 0.79]).collect());
    let root_quat = root.then(|| (0..frames).map(|t| Quat::from_axis_angle([0.0, 0.0, 0.05 * t as f64])).collect());
    JointStateMotion { fps: 30.0, joint_names: names.to_vec(), root_pos, root_quat, dof_pos, source: Default::default() }
}

fn csv(setup: &Setup, gz: bool) -> anyhow::Result<Box<dyn Harness>> {
    let target = if gz { "humanoid-csv-gz" } else { "humanoid-csv" };
    let enc = if gz { Enc::Gzip } else { Enc::Plain };
    let dir = scratch(target)?;
    let names = g1_joints()?;
    let seed_path = dir.path().join("seed.csv");
    write_unitree_csv(&seed_path, &g1_motion(&names, 6, true))?;
    let mut seeds = vec![Seed::one("synthetic G1 motion (write_unitree_csv)", std::fs::read(&seed_path)?, enc)];
    if let Some(data) = &setup.shared.data {
        for sub in ["humanoid/g1_moves", "humanoid/g1_lafan1_unitree"] {
            if let Some(p) = seeds::smallest(&data.join(sub), ".csv.gz") {
                if let Some(text) = seeds::read_maybe_gz(&p) {
                    let name = format!("shared {sub}/{}", p.file_name().unwrap_or_default().to_string_lossy());
                    seeds.push(Seed::one(name, seeds::head_lines(&text, 12), enc).real());
                }
            }
        }
    }
    let path = input_path(&dir, if gz { "input.csv.gz" } else { "input.csv" });
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_unitree_csv(&path, &names, 30.0), check_joint_motion)
    };
    Ok(Box::new(Simple::new(seeds, Kind::Text(Flavor::Csv), &[], Box::new(run))))
}

fn joint_npz(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("humanoid-npz")?;
    let names = g1_joints()?;
    let (a, b) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
    write_joint_npz(&a, &g1_motion(&names, 5, true))?;
    write_joint_npz(&b, &g1_motion(&names[..7], 3, false))?;
    let seeds = vec![npz_seed("synthetic G1 motion with root (write_joint_npz)", &a)?, npz_seed("synthetic 7 joints, no root (write_joint_npz)", &b)?];
    let path = input_path(&dir, "input.npz");
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_joint_npz(&path), check_joint_motion)
    };
    let words = ["fps", "joint_names", "dof_pos", "root_pos", "root_rot"];
    Ok(Box::new(Simple::new(seeds, Kind::Npz, &words, Box::new(run))))
}

/// Checks of a robot model: finite poses, axes, anchors and limits, its own `validate`, and finite
/// world poses from forward kinematics at the zero configuration.
pub fn check_model(m: &RobotModel) -> Result<(), String> {
    m.validate().map_err(|e| format!("an accepted model fails its own validate(): {e}"))?;
    for (i, b) in m.bodies.iter().enumerate() {
        finite::all(&format!("bodies[{i}].pos"), &b.pos)?;
        finite::all(&format!("bodies[{i}].quat"), &quat(&b.quat))?;
    }
    for (i, j) in m.joints.iter().enumerate() {
        finite::all(&format!("joints[{i}].axis"), &j.axis)?;
        finite::all(&format!("joints[{i}].anchor"), &j.anchor)?;
        if let Some(r) = j.range {
            finite::all(&format!("joints[{i}].range"), &r)?;
        }
    }
    let mut out = vec![Pose::IDENTITY; m.bodies.len()];
    forward(m, &RobotState::zero(m), &mut out);
    for (i, p) in out.iter().enumerate() {
        finite::all(&format!("forward(zero)[{i}].pos"), &p.pos)?;
        finite::all(&format!("forward(zero)[{i}].quat"), &quat(&p.quat))?;
    }
    Ok(())
}

fn model(setup: &Setup, is_urdf: bool) -> anyhow::Result<Box<dyn Harness>> {
    let ext = if is_urdf { ".urdf" } else { ".xml" };
    let mut seeds = Vec::new();
    // The repository's own models (assets/, committed with their licenses).
    for p in seeds::files(&crate::repo_root().join("assets/robots/unitree_g1"), ext) {
        let name = format!("assets {}", p.file_name().unwrap_or_default().to_string_lossy());
        seeds.push(Seed::one(name, std::fs::read(&p)?, Enc::Plain));
    }
    if let Some(robots) = &setup.shared.robots {
        for sub in ["unitree_g1", "unitree_h1", "unitree_h1_2"] {
            for p in seeds::files(&robots.join(sub), ext) {
                let name = format!("shared robots/{sub}/{}", p.file_name().unwrap_or_default().to_string_lossy());
                seeds.push(Seed::one(name, std::fs::read(&p)?, Enc::Plain).real());
            }
        }
    }
    if seeds.is_empty() {
        anyhow::bail!("no {ext} robot model in assets/robots/unitree_g1 to start from");
    }
    let origin = std::path::PathBuf::from(if is_urdf { "fuzz.urdf" } else { "fuzz.xml" });
    let run = move |input: &[u8]| {
        let text = match utf8(input) {
            Ok(t) => t,
            Err(v) => return v,
        };
        let parsed = if is_urdf { urdf::parse_str(text, &origin) } else { mjcf::parse_str(text, &origin) };
        Verdict::of(parsed, check_model)
    };
    let words: &[&str] = if is_urdf {
        &["robot", "link", "joint", "parent", "child", "origin", "axis", "limit", "xyz", "rpy", "revolute", "continuous", "fixed", "floating", "prismatic", "lower", "upper", "name", "type", "inertial", "visual", "collision", "mimic"]
    } else {
        &["mujoco", "compiler", "default", "worldbody", "body", "joint", "freejoint", "site", "frame", "geom", "pos", "quat", "axisangle", "euler", "xyaxes", "zaxis", "axis", "range", "limited", "ref", "class", "childclass", "angle", "eulerseq", "autolimits", "hinge", "slide", "ball", "free", "include", "composite", "replicate", "attach"]
    };
    Ok(Box::new(Simple::new(seeds, Kind::Text(Flavor::Xml), words, Box::new(run))))
}
