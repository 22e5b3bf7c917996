//! Robot model loaders and kinematics on the real robot files: every model loads and validates, joint
//! order and limits equal `../shared/robots/joints.json`, MJCF and URDF of one robot give the same
//! forward kinematics, our FK equals MuJoCo's (fixture written by `scripts/robot/export_fk_fixture.py`),
//! the Jacobian equals finite differences of FK, and malformed files fail with their path and line.
//!
//! The G1 files in `assets/robots/unitree_g1/` are always present; tests that need
//! `../shared/robots` (the G1 23-DoF, H1, H1-2 and `joints.json`) print why they skip when it is absent.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use wbwam_motion::rotation::{norm, sub};
use wbwam_motion::{Quat, Vec3};
use wbwam_robot::kinematics::{forward, jacobian, nv, Pose, RobotState};
use wbwam_robot::{mjcf, urdf, BodyKind, ModelError, RobotModel};

// ---------------------------------------------------------------------------------------------
// Paths and helpers

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn vendored(file: &str) -> PathBuf {
    repo().join("assets/robots/unitree_g1").join(file)
}

fn fixture(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(file)
}

/// `../shared/robots`, or `None` (with the reason printed) when this checkout has no shared folder.
fn shared_robots(test: &str) -> Option<PathBuf> {
    let dir = repo().join("../shared/robots");
    if dir.join("joints.json").is_file() {
        Some(dir)
    } else {
        eprintln!("{test}: skipped, {} is absent", dir.display());
        None
    }
}

fn load(path: &Path) -> RobotModel {
    let model = RobotModel::load(path).unwrap_or_else(|e| panic!("loading {}: {e}", path.display()));
    model.validate().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    model
}

fn fk(model: &RobotModel, state: &RobotState) -> Vec<Pose> {
    let mut out = vec![Pose::IDENTITY; model.bodies.len()];
    forward(model, state, &mut out);
    out
}

fn dist(a: Vec3, b: Vec3) -> f64 {
    norm(sub(a, b))
}

/// Largest component difference of two quaternions, up to sign (q and -q are one rotation).
fn quat_diff(a: Quat, b: Quat) -> f64 {
    let d = |s: f64| {
        [(a.w - s * b.w).abs(), (a.x - s * b.x).abs(), (a.y - s * b.y).abs(), (a.z - s * b.z).abs()]
            .into_iter()
            .fold(0.0, f64::max)
    };
    d(1.0).min(d(-1.0))
}

fn random_quat(rng: &mut impl Rng) -> Quat {
    Quat {
        w: rng.gen_range(-1.0..1.0),
        x: rng.gen_range(-1.0..1.0),
        y: rng.gen_range(-1.0..1.0),
        z: rng.gen_range(-1.0..1.0),
    }
    .normalize()
}

/// A random state: joints uniform within `ranges` (`None`: +-pi), root anywhere near the origin.
fn random_state(rng: &mut impl Rng, ranges: &[Option<[f64; 2]>]) -> RobotState {
    RobotState {
        root_pos: [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(0.0..1.5)],
        root_quat: random_quat(rng),
        q: ranges
            .iter()
            .map(|r| {
                let [lo, hi] = r.unwrap_or([-std::f64::consts::PI, std::f64::consts::PI]);
                rng.gen_range(lo..=hi)
            })
            .collect(),
    }
}

fn ranges(model: &RobotModel) -> Vec<Option<[f64; 2]>> {
    model.joints.iter().map(|j| j.range).collect()
}

fn vec3(v: &Value) -> Vec3 {
    let a = v.as_array().expect("an array of 3");
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap()]
}

fn quat(v: &Value) -> Quat {
    let a = v.as_array().expect("an array of 4");
    Quat { w: a[0].as_f64().unwrap(), x: a[1].as_f64().unwrap(), y: a[2].as_f64().unwrap(), z: a[3].as_f64().unwrap() }
}

fn range(v: &Value) -> [f64; 2] {
    let a = v.as_array().expect("a range");
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()]
}

// ---------------------------------------------------------------------------------------------
// The real files

/// The three vendored G1 files load, validate, agree on the joint order and look as documented.
#[test]
fn vendored_g1_models_load_and_validate() {
    let gmr = load(&vendored("g1_mocap_29dof.gmr.xml"));
    let hw = load(&vendored("g1_29dof_rev_1_0.xml"));
    let urdf = load(&vendored("g1_29dof_rev_1_0.urdf"));
    for m in [&gmr, &hw, &urdf] {
        assert_eq!(m.dof(), 29, "{}", m.name);
        assert!(m.floating_base, "{}", m.name);
        assert_eq!(m.bodies[0].name, "pelvis");
        assert!(m.joints.iter().all(|j| j.range.is_some()), "{}: every G1 joint is limited", m.name);
    }
    assert_eq!(
        (gmr.name.as_str(), hw.name.as_str(), urdf.name.as_str()),
        ("g1_mocap", "g1_29dof_rev_1_0", "g1_29dof_rev_1_0")
    );
    assert_eq!(gmr.joint_names(), hw.joint_names());
    assert_eq!(gmr.joint_names(), urdf.joint_names());
    // MJCF root pose is the file's; URDF's root is at the identity.
    assert_eq!(gmr.bodies[0].pos, [0.0, 0.0, 0.793]);
    assert_eq!(urdf.bodies[0].pos, [0.0; 3]);

    let count = |m: &RobotModel, k: BodyKind| m.bodies.iter().filter(|b| b.kind == k).count();
    // GMR: 30 Unitree bodies + toes, rubber hands, head_link, head_mocap, imu_in_torso,
    // pelvis_contour_link; sites imu_in_pelvis and imu_in_torso (renamed, a body has its name).
    assert_eq!((count(&gmr, BodyKind::Link), count(&gmr, BodyKind::Site)), (38, 2));
    assert_eq!((count(&hw, BodyKind::Link), count(&hw, BodyKind::Site)), (30, 2));
    assert_eq!((count(&urdf, BodyKind::Link), count(&urdf, BodyKind::Site)), (39, 0));
    let site = gmr.body_index("imu_in_torso_site").expect("renamed site");
    assert_eq!(gmr.bodies[site].kind, BodyKind::Site);
    assert_eq!(gmr.bodies[gmr.body_index("imu_in_torso").unwrap()].kind, BodyKind::Link);
    assert_eq!(gmr.warnings.len(), 1, "{:?}", gmr.warnings);
    assert!(gmr.warnings[0].contains("imu_in_torso_site"), "{:?}", gmr.warnings);
    assert!(hw.warnings.is_empty(), "{:?}", hw.warnings);
    assert!(urdf.warnings.is_empty(), "{:?}", urdf.warnings);

    // GMR's IK ranges are tighter than the hardware's; Unitree's MJCF has the URDF's (rounded).
    let k = gmr.joint_index("left_hip_pitch_joint").unwrap();
    assert_eq!(gmr.joints[k].range, Some([-1.57, 1.57]));
    assert_eq!(urdf.joints[k].range, Some([-2.5307, 2.8798]));
    for (a, b) in hw.joints.iter().zip(&urdf.joints) {
        let ([a0, a1], [b0, b1]) = (a.range.unwrap(), b.range.unwrap());
        assert!((a0 - b0).abs() < 1e-4 && (a1 - b1).abs() < 1e-4, "{}: {a0}..{a1} vs {b0}..{b1}", a.name);
    }
}

/// The commented-out `world` link and floating joint of Unitree's URDF, when enabled, give the same
/// model: the floating joint marks the base and its `world` parent is dropped.
#[test]
fn urdf_floating_joint_from_world_is_the_base() {
    let path = vendored("g1_29dof_rev_1_0.urdf");
    let text = std::fs::read_to_string(&path).unwrap();
    let enabled = text
        .replace("<!-- <link name=\"world\"></link>", "<link name=\"world\"></link>")
        .replace("<child link=\"pelvis\"/>\n  </joint> -->", "<child link=\"pelvis\"/>\n  </joint>");
    assert_ne!(enabled, text, "the commented block was not found");
    let with_world = urdf::parse_str(&enabled, &path).unwrap();
    let plain = urdf::parse_str(&text, &path).unwrap();
    assert_eq!(with_world, plain);
}

/// joints.json (generated from the upstream files) gives order, bodies, axes and limits; every model
/// of the four robots matches it.
#[test]
fn shared_models_match_joints_json() {
    let Some(dir) = shared_robots("shared_models_match_joints_json") else { return };
    let json: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("joints.json")).unwrap()).unwrap();
    let robots = json["robots"].as_object().unwrap();
    assert_eq!(robots.len(), 4);
    for (key, robot) in robots {
        let rows = robot["joints"].as_array().unwrap();
        assert_eq!(rows.len() as u64, robot["dof"].as_u64().unwrap());
        let mut files = vec![("urdf", robot["urdf"].as_str().unwrap())];
        files.push(("mjcf", robot["mjcf"].as_str().unwrap()));
        if let Some(g) = robot["gmr_ik_mjcf"].as_str() {
            files.push(("gmr", g));
        }
        for (kind, file) in files {
            let m = load(&dir.join(file));
            assert_eq!(m.dof(), rows.len(), "{key} {file}");
            assert!(m.floating_base, "{key} {file}");
            assert_eq!(m.bodies[0].name, robot["root_body"].as_str().unwrap(), "{key} {file}");
            for (i, row) in rows.iter().enumerate() {
                let j = &m.joints[i];
                let ctx = format!("{key} {file} joint {i}");
                assert_eq!(j.name, row["name"].as_str().unwrap(), "{ctx}");
                let body = &m.bodies[j.body];
                assert_eq!(body.name, row["child_body"].as_str().unwrap(), "{ctx}");
                assert_eq!(m.bodies[body.parent.unwrap()].name, row["parent_body"].as_str().unwrap(), "{ctx}");
                assert!(dist(j.axis, vec3(&row["axis"])) < 1e-12, "{ctx}: axis {:?}", j.axis);
                let urdf_limit = range(&row["urdf_limit"]);
                let (expected, tol) = match kind {
                    "urdf" => (urdf_limit, 1e-12),
                    "mjcf" => (row.get("mjcf_range").map(range).unwrap_or(urdf_limit), 1e-4),
                    _ => (row.get("gmr_ik_range").map(range).unwrap_or(urdf_limit), 1e-4),
                };
                let got = j.range.unwrap_or_else(|| panic!("{ctx}: no range"));
                assert!(
                    (got[0] - expected[0]).abs() <= tol && (got[1] - expected[1]).abs() <= tol,
                    "{ctx}: {got:?} vs {expected:?}"
                );
            }
        }
    }
}

/// World positions (and orientations) of every body both files have, over 20 random configurations
/// within both files' limits; returns the largest position and quaternion differences.
fn compare_fk(a: &RobotModel, b: &RobotModel, seed: u64) -> (f64, f64, usize) {
    assert_eq!(a.joint_names(), b.joint_names(), "{} vs {}", a.name, b.name);
    let shared: Vec<(usize, usize)> = a
        .bodies
        .iter()
        .enumerate()
        .filter(|(_, x)| x.kind == BodyKind::Link)
        .filter_map(|(i, x)| b.body_index(&x.name).map(|k| (i, k)))
        .collect();
    let both: Vec<Option<[f64; 2]>> = a
        .joints
        .iter()
        .zip(&b.joints)
        .map(|(x, y)| match (x.range, y.range) {
            (Some([l0, h0]), Some([l1, h1])) => Some([l0.max(l1), h0.min(h1)]),
            (r, None) | (None, r) => r,
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut max_pos, mut max_quat) = (0.0f64, 0.0f64);
    for _ in 0..20 {
        let s = random_state(&mut rng, &both);
        let (pa, pb) = (fk(a, &s), fk(b, &s));
        for &(i, k) in &shared {
            max_pos = max_pos.max(dist(pa[i].pos, pb[k].pos));
            max_quat = max_quat.max(quat_diff(pa[i].quat, pb[k].quat));
        }
    }
    (max_pos, max_quat, shared.len())
}

/// MJCF and URDF of the same robot put every shared body at the same place: within 1e-6 m, except
/// 2e-6 m for the H1-2, because the MJCFs round the URDF's rpy to 6-digit quaternions (MuJoCo's own
/// FK of the two H1-2 files differs by 1.2e-6 m at the right wrist, too).
#[test]
fn mjcf_and_urdf_give_same_fk() {
    let mut pairs = vec![
        (vendored("g1_29dof_rev_1_0.xml"), vendored("g1_29dof_rev_1_0.urdf"), 30, 1e-6),
        (vendored("g1_mocap_29dof.gmr.xml"), vendored("g1_29dof_rev_1_0.urdf"), 35, 1e-6),
    ];
    if let Some(dir) = shared_robots("mjcf_and_urdf_give_same_fk (G1 23-DoF, H1, H1-2)") {
        let g1 = dir.join("unitree_g1");
        pairs.push((g1.join("g1_23dof_rev_1_0.xml"), g1.join("g1_23dof_rev_1_0.urdf"), 24, 1e-6));
        pairs.push((dir.join("unitree_h1/h1.xml"), dir.join("unitree_h1/h1.urdf"), 20, 1e-6));
        let h1_2 = dir.join("unitree_h1_2");
        pairs.push((h1_2.join("h1_2_handless.xml"), h1_2.join("h1_2_handless.urdf"), 28, 2e-6));
    }
    for (seed, (mjcf_path, urdf_path, min_shared, tol)) in pairs.into_iter().enumerate() {
        let (a, b) = (load(&mjcf_path), load(&urdf_path));
        let (pos, q, shared) = compare_fk(&a, &b, seed as u64);
        let file = mjcf_path.file_name().unwrap().to_string_lossy().into_owned();
        println!("{file} vs its URDF: {shared} shared bodies, max |dpos| {pos:.3e} m, max |dquat| {q:.3e}");
        assert!(shared >= min_shared, "{file}: only {shared} shared bodies");
        assert!(pos < tol, "{file}: positions differ by {pos:e} m");
        assert!(q < 1e-5, "{file}: orientations differ by {q:e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Against MuJoCo

/// Our FK of the three fixture models (the GMR G1, and two synthetic files exercising the MJCF and
/// URDF features) equals MuJoCo's: joint order, limits, body order, and every body and site pose.
#[test]
fn fk_matches_mujoco() {
    let json: Value = serde_json::from_str(&std::fs::read_to_string(fixture("g1_fk.json")).unwrap()).unwrap();
    let models = [
        ("g1_mocap_29dof", vendored("g1_mocap_29dof.gmr.xml")),
        ("mjcf_features", fixture("mjcf_features.xml")),
        ("urdf_features", fixture("urdf_features.urdf")),
    ];
    for (key, path) in models {
        let entry = &json["models"][key];
        let model = load(&path);
        let names: Vec<&str> = entry["joints"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        assert_eq!(model.joint_names(), names, "{key}: joint order");
        for (j, r) in model.joints.iter().zip(entry["jnt_range"].as_array().unwrap()) {
            match (j.range, r.is_null()) {
                (None, true) => {}
                (Some(got), false) => {
                    let want = range(r);
                    assert!(
                        (got[0] - want[0]).abs() < 1e-12 && (got[1] - want[1]).abs() < 1e-12,
                        "{key} {}: {got:?} vs {want:?}",
                        j.name
                    );
                }
                (got, _) => panic!("{key} {}: range {got:?}, MuJoCo {r}", j.name),
            }
        }
        // Link order is MuJoCo's body order (bodies this loader skips, like a loose top-level body,
        // left out).
        let ours: Vec<&str> =
            model.bodies.iter().filter(|b| b.kind == BodyKind::Link).map(|b| b.name.as_str()).collect();
        let theirs: Vec<&str> = entry["bodies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .filter(|n| ours.contains(n))
            .collect();
        assert_eq!(ours, theirs, "{key}: body order");
        let sites = entry["sites"].as_array().unwrap();
        assert_eq!(sites.len(), model.bodies.iter().filter(|b| b.kind == BodyKind::Site).count(), "{key}: sites");

        let adr: Vec<usize> =
            entry["qpos_address"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        let floating = entry["floating"].as_bool().unwrap();
        let (mut max_pos, mut max_quat) = (0.0f64, 0.0f64);
        for config in entry["configs"].as_array().unwrap() {
            let qpos: Vec<f64> = config["qpos"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            let state = if floating {
                RobotState {
                    root_pos: [qpos[0], qpos[1], qpos[2]],
                    root_quat: Quat { w: qpos[3], x: qpos[4], y: qpos[5], z: qpos[6] },
                    q: adr.iter().map(|&a| qpos[a]).collect(),
                }
            } else {
                // MuJoCo welds a URDF's root link to the world at the identity.
                RobotState { root_pos: [0.0; 3], root_quat: Quat::IDENTITY, q: adr.iter().map(|&a| qpos[a]).collect() }
            };
            if config["label"] == "zero" && floating {
                // The zero configuration's root is MuJoCo's qpos0, the root body's own pose.
                let zero = RobotState::zero(&model);
                max_pos = max_pos.max(dist(zero.root_pos, state.root_pos));
                max_quat = max_quat.max(quat_diff(zero.root_quat, state.root_quat));
            }
            let poses = fk(&model, &state);
            let mut checked = 0;
            for (name, xpos) in config["xpos"].as_object().unwrap() {
                let Some(i) = model.body_index(name) else { continue };
                max_pos = max_pos.max(dist(poses[i].pos, vec3(xpos)));
                max_quat = max_quat.max(quat_diff(poses[i].quat, quat(&config["xquat"][name])));
                checked += 1;
            }
            assert_eq!(checked, ours.len(), "{key}: every link compared");
            for (name, xpos) in config["site_xpos"].as_object().unwrap() {
                let i = model
                    .body_index(name)
                    .filter(|&i| model.bodies[i].kind == BodyKind::Site)
                    .or_else(|| model.body_index(&format!("{name}_site")))
                    .unwrap_or_else(|| panic!("{key}: no site {name}"));
                max_pos = max_pos.max(dist(poses[i].pos, vec3(xpos)));
                max_quat = max_quat.max(quat_diff(poses[i].quat, quat(&config["site_xquat"][name])));
            }
        }
        println!("{key}: vs MuJoCo max |dpos| {max_pos:.3e} m, max |dquat| {max_quat:.3e}");
        assert!(max_pos < 1e-9, "{key}: positions differ from MuJoCo by {max_pos:e} m");
        assert!(max_quat < 1e-9, "{key}: orientations differ from MuJoCo by {max_quat:e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Jacobian

/// Every column of the 6 x nv Jacobian equals central differences of FK (through
/// `RobotState::integrate`, so the root's 6 columns are checked in their world-frame convention).
fn check_jacobian(model: &RobotModel, state: &RobotState, body: usize, local: Vec3) -> f64 {
    let n = nv(model);
    let poses = fk(model, state);
    let point = poses[body].transform(local);
    let mut jac = vec![0.0; 6 * n];
    jacobian(model, &poses, body, point, &mut jac);
    let h = 1e-6;
    let mut worst = 0.0f64;
    for col in 0..n {
        let moved = |sign: f64| {
            let mut s = state.clone();
            let mut dv = vec![0.0; n];
            dv[col] = sign * h;
            s.integrate(&dv);
            fk(model, &s)[body]
        };
        let (plus, minus) = (moved(1.0), moved(-1.0));
        let lin = sub(plus.transform(local), minus.transform(local));
        let ang = (plus.quat * minus.quat.conj()).to_axis_angle();
        for row in 0..3 {
            worst = worst.max((jac[row * n + col] - lin[row] / (2.0 * h)).abs());
            worst = worst.max((jac[(3 + row) * n + col] - ang[row] / (2.0 * h)).abs());
        }
    }
    worst
}

/// The Jacobian against finite differences on the G1 (hands, toes, head, a site) and on the features
/// model, whose joints have anchors off the body origin and a folded `ref`.
#[test]
fn jacobian_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cases = [
        (
            load(&vendored("g1_mocap_29dof.gmr.xml")),
            vec!["left_toe_link", "right_rubber_hand", "head_mocap", "imu_in_pelvis", "torso_link"],
        ),
        (load(&fixture("mjcf_features.xml")), vec!["hand", "palm", "foot", "lower"]),
        (load(&vendored("g1_29dof_rev_1_0.urdf")), vec!["left_rubber_hand", "right_ankle_roll_link"]),
    ];
    let mut worst = 0.0f64;
    for (model, bodies) in &cases {
        for _ in 0..3 {
            let state = random_state(&mut rng, &ranges(model));
            for name in bodies {
                let body = model.body_index(name).unwrap_or_else(|| panic!("{}: no body {name}", model.name));
                for local in [[0.0; 3], [0.05, -0.03, 0.12]] {
                    worst = worst.max(check_jacobian(model, &state, body, local));
                }
            }
        }
    }
    println!("Jacobian vs central differences: max abs error {worst:.3e}");
    assert!(worst < 1e-6, "Jacobian differs from finite differences by {worst:e}");
}

// ---------------------------------------------------------------------------------------------
// MJCF semantics not covered by the fixtures

/// MuJoCo reads angles in degrees unless the compiler says radian; `autolimits="false"` ignores a
/// range without `limited="true"`; `limited="false"` drops a range.
#[test]
fn mjcf_angle_unit_and_limits() {
    let text = |compiler: &str, joint: &str| {
        format!("<mujoco>{compiler}<worldbody><body name=\"b\"><joint name=\"j\" {joint}/></body></worldbody></mujoco>")
    };
    let parse = |t: String| mjcf::parse_str(&t, Path::new("t.xml")).unwrap();
    let m = parse(text("", "range=\"-90 45\""));
    let [lo, hi] = m.joints[0].range.unwrap();
    assert!((lo + std::f64::consts::FRAC_PI_2).abs() < 1e-15 && (hi - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
    assert_eq!(parse(text("<compiler angle=\"radian\"/>", "range=\"-1 2\"")).joints[0].range, Some([-1.0, 2.0]));
    assert_eq!(parse(text("<compiler autolimits=\"false\"/>", "range=\"-1 2\"")).joints[0].range, None);
    assert_eq!(
        parse(text("<compiler angle=\"radian\" autolimits=\"false\"/>", "range=\"-1 2\" limited=\"true\"")).joints[0]
            .range,
        Some([-1.0, 2.0])
    );
    assert_eq!(parse(text("", "range=\"-1 2\" limited=\"false\"")).joints[0].range, None);
    // A fixed-base robot whose top body has a hinge gets a fixed `world` root to move against.
    let m = parse(text("", "axis=\"0 0 3\""));
    assert!(!m.floating_base);
    assert_eq!((m.bodies[0].name.as_str(), m.bodies[1].name.as_str()), ("world", "b"));
    assert_eq!(m.joints[0].axis, [0.0, 0.0, 1.0]);
    assert_eq!(m.joints[0].body, 1);
}

// ---------------------------------------------------------------------------------------------
// Malformed input

/// Writes `text` to a temporary file named `name` and loads it.
fn load_text(name: &str, text: &str) -> (PathBuf, Result<RobotModel, ModelError>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    let result = RobotModel::load(&path);
    (path, result, dir)
}

/// Loading fails with an error whose message starts `PATH:LINE:` and contains every `needle`.
fn expect_error(name: &str, text: &str, line: u32, needles: &[&str]) -> ModelError {
    let (path, result, _dir) = load_text(name, text);
    let err = result.expect_err("the file should not load");
    let msg = err.to_string();
    let prefix = format!("{}:{line}:", path.display());
    assert!(msg.starts_with(&prefix), "`{msg}` does not start with `{prefix}`");
    for n in needles {
        assert!(msg.contains(n), "`{msg}` does not mention `{n}`");
    }
    err
}

const GOOD_MJCF_HEAD: &str =
    "<mujoco model=\"m\">\n<compiler angle=\"radian\"/>\n<worldbody>\n<body name=\"pelvis\">\n<freejoint/>\n";

#[test]
fn not_xml_is_an_xml_error() {
    let err = expect_error("robot.xml", "this is not XML at all\n", 1, &["malformed XML"]);
    assert!(matches!(err, ModelError::Xml { .. }));
    let err = expect_error("robot.urdf", "\n\n<robot name=\"r\"><link name=\"a\"></robot>\n", 3, &["malformed XML"]);
    assert!(matches!(err, ModelError::Xml { .. }));
}

/// Issue 20 (found by wbwam-fuzz): 5,000 nested bodies overflowed the stack in the recursive body
/// walk (an abort); nesting beyond 256 elements is an error at the line of the first one too deep,
/// and a deep but plausible tree still loads.
#[test]
fn nesting_beyond_the_depth_limit_is_an_xml_error() {
    let nested = |bodies: usize| {
        let mut text = String::from("<mujoco>\n<worldbody>\n");
        for k in 0..bodies {
            text.push_str(&format!("<body name=\"b{k}\"><joint name=\"j{k}\"/>\n"));
        }
        text.push_str(&"</body>".repeat(bodies));
        text.push_str("\n</worldbody>\n</mujoco>\n");
        text
    };
    let (_path, model, _dir) = load_text("deep.xml", &nested(200));
    assert_eq!(model.unwrap().joints.len(), 200);
    // <mujoco> is level 1 on line 1, <worldbody> level 2 on line 2, body k level k + 3 on line k + 3
    // and its joint level k + 4: the first at level 257 is the joint of body 253, on line 256.
    let err = expect_error("deep.xml", &nested(5000), 256, &["nested deeper than 256 levels"]);
    assert!(matches!(err, ModelError::Xml { .. }));
}

#[test]
fn truncated_file_is_an_xml_error() {
    let full = std::fs::read_to_string(vendored("g1_mocap_29dof.gmr.xml")).unwrap();
    let cut: String = full.lines().take(120).collect::<Vec<_>>().join("\n");
    let err = expect_error("g1.xml", &cut, 120, &["malformed XML"]);
    assert!(matches!(err, ModelError::Xml { .. }));
}

#[test]
fn bad_number_names_attribute_and_line() {
    let text = format!("{GOOD_MJCF_HEAD}<body name=\"a\" pos=\"0 a 1\">\n<joint name=\"j\"/>\n</body>\n</body>\n</worldbody>\n</mujoco>\n");
    let err = expect_error("robot.xml", &text, 6, &["pos", "`a`", "<body>"]);
    assert!(matches!(err, ModelError::Invalid { .. }));
    let text = format!("{GOOD_MJCF_HEAD}<body name=\"a\">\n<joint name=\"j\"\n  range=\"-1\"/>\n</body>\n</body>\n</worldbody>\n</mujoco>\n");
    expect_error("robot.xml", &text, 8, &["range", "expected 2 numbers, found 1"]);
    let urdf = "<robot name=\"r\">\n<link name=\"a\"/>\n<link name=\"b\"/>\n<joint name=\"j\" type=\"fixed\">\n<parent link=\"a\"/><child link=\"b\"/>\n<origin xyz=\"0 0 nan\"/>\n</joint>\n</robot>\n";
    expect_error("robot.urdf", urdf, 6, &["xyz", "`nan`"]);
}

#[test]
fn slide_and_ball_joints_are_refused() {
    let text = format!("{GOOD_MJCF_HEAD}<body name=\"a\">\n<joint name=\"rail\" type=\"slide\"/>\n</body>\n</body>\n</worldbody>\n</mujoco>\n");
    expect_error("robot.xml", &text, 7, &["`rail`", "slide joint", "only hinge"]);
    // The type can come from a default class.
    let text = "<mujoco>\n<default><default class=\"b\"><joint type=\"ball\"/></default></default>\n<worldbody><body name=\"p\"><freejoint/>\n<body name=\"a\">\n<joint name=\"sph\" class=\"b\"/>\n</body></body></worldbody></mujoco>";
    expect_error("robot.xml", text, 5, &["`sph`", "ball joint"]);
    let urdf = "<robot name=\"r\">\n<link name=\"a\"/>\n<link name=\"b\"/>\n<joint name=\"lift\" type=\"prismatic\">\n<parent link=\"a\"/><child link=\"b\"/>\n<limit lower=\"0\" upper=\"1\"/>\n</joint>\n</robot>\n";
    expect_error("robot.urdf", urdf, 4, &["`lift`", "prismatic"]);
}

#[test]
fn urdf_joint_to_missing_link() {
    let urdf = "<robot name=\"r\">\n<link name=\"a\"/>\n<joint name=\"j\" type=\"revolute\">\n<parent link=\"a\"/>\n<child link=\"ghost\"/>\n<limit lower=\"-1\" upper=\"1\"/>\n</joint>\n</robot>\n";
    expect_error("robot.urdf", urdf, 5, &["`j`", "`ghost`", "not defined"]);
}

#[test]
fn structural_errors_name_the_line() {
    let mj = |body: &str| format!("{GOOD_MJCF_HEAD}{body}</body>\n</worldbody>\n</mujoco>\n");
    expect_error("r.xml", &mj("<body name=\"a\">\n<freejoint/>\n</body>\n"), 7, &["free joint", "`a`", "not the root"]);
    expect_error(
        "r.xml",
        &mj("<body name=\"a\">\n<joint name=\"j1\"/>\n<joint name=\"j2\"/>\n</body>\n"),
        8,
        &["several hinge joints"],
    );
    expect_error(
        "r.xml",
        &mj("<body name=\"a\" quat=\"1 0 0 0\"\n euler=\"0 0 1\">\n</body>\n"),
        6,
        &["several orientations"],
    );
    expect_error(
        "r.xml",
        &mj("<body name=\"a\">\n<joint name=\"j\" class=\"nope\"/>\n</body>\n"),
        7,
        &["no default class `nope`"],
    );
    expect_error(
        "r.xml",
        &mj("<body name=\"a\">\n<joint name=\"j\" axis=\"0 0 0\"/>\n</body>\n"),
        7,
        &["axis is zero"],
    );
    expect_error("r.xml", &mj("<body name=\"a\">\n<joint name=\"j\" range=\"2 1\"/>\n</body>\n"), 7, &["empty"]);
    expect_error(
        "r.xml",
        &mj("<body name=\"a\">\n<composite type=\"grid\"/>\n</body>\n"),
        7,
        &["composite", "not supported"],
    );
    expect_error("r.xml", "<mujoco>\n<include file=\"other.xml\"/>\n</mujoco>", 2, &["include"]);
    expect_error("r.xml", "<robot>\n</robot>", 1, &["expected <mujoco>"]);
    expect_error(
        "r.xml",
        "<mujoco>\n<worldbody>\n<body name=\"a\"/>\n<body name=\"b\"/>\n</worldbody>\n</mujoco>",
        3,
        &["ambiguous"],
    );
    let urdf_two_parents = "<robot name=\"r\">\n<link name=\"a\"/><link name=\"b\"/><link name=\"c\"/>\n<joint name=\"j1\" type=\"fixed\"><parent link=\"a\"/><child link=\"c\"/></joint>\n<joint name=\"j2\" type=\"fixed\"><parent link=\"b\"/><child link=\"c\"/></joint>\n</robot>";
    expect_error("r.urdf", urdf_two_parents, 4, &["child of two joints"]);
    let urdf_no_limit = "<robot name=\"r\">\n<link name=\"a\"/><link name=\"b\"/>\n<joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\n</robot>";
    expect_error("r.urdf", urdf_no_limit, 3, &["no <limit>"]);
}

#[test]
fn unknown_elements_warn_but_load() {
    let text = format!(
        "{GOOD_MJCF_HEAD}<gizmo/>\n<body name=\"a\">\n<joint name=\"j\"/>\n<gizmo/>\n<sprocket/>\n</body>\n</body>\n</worldbody>\n<weather/>\n</mujoco>\n"
    );
    let (_path, result, _dir) = load_text("robot.xml", &text);
    let m = result.expect("unknown elements are not errors");
    assert_eq!(m.dof(), 1);
    assert_eq!(m.warnings.len(), 3, "{:?}", m.warnings);
    assert!(
        m.warnings.iter().any(|w| w.contains("<gizmo>") && w.contains("line 6") && w.contains("2 in the file")),
        "{:?}",
        m.warnings
    );
    assert!(m.warnings.iter().any(|w| w.contains("<sprocket>")), "{:?}", m.warnings);
    assert!(m.warnings.iter().any(|w| w.contains("<weather>")), "{:?}", m.warnings);

    let urdf = "<robot name=\"r\">\n<link name=\"a\"><shimmer/></link>\n<link name=\"b\"/>\n<joint name=\"j\" type=\"continuous\"><parent link=\"a\"/><child link=\"b\"/><wobble/></joint>\n</robot>";
    let (_path, result, _dir) = load_text("robot.urdf", urdf);
    let m = result.expect("unknown elements are not errors");
    assert_eq!(m.joints[0].range, None, "continuous joints are unlimited");
    assert_eq!(m.joints[0].axis, [1.0, 0.0, 0.0], "URDF's default axis");
    assert_eq!(m.warnings.len(), 2, "{:?}", m.warnings);
    assert!(m.warnings[0].contains("<shimmer>") && m.warnings[1].contains("<wobble>"), "{:?}", m.warnings);
}

#[test]
fn io_and_format_errors() {
    let missing = repo().join("no/such/robot.xml");
    assert!(matches!(RobotModel::load(&missing), Err(ModelError::Io { .. })));
    assert!(matches!(RobotModel::load(Path::new("robot.sdf")), Err(ModelError::UnknownFormat { .. })));
    assert!(matches!(mjcf::load(&missing), Err(ModelError::Io { .. })));
}
