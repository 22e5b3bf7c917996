//! The skeleton fallback and the orientation readings (issue 19), on hand-written bodies: a rig
//! whose joints are named `j0`, `j1`, ... maps joint by joint as its named version does, in a
//! T-pose and an A-pose; a Z-up world, a zero pose lying on its back and a stick zero pose convert
//! to what the upright rig gives; ambiguous geometry is an error naming the joints; the written
//! mapping file reproduces the conversion. With `../shared/data`, every joint of real CMU files is
//! renamed and the fallback must give the profile's poses.
//!
//! `cargo test -p wbwam-motion --test skeleton_fallback -- --nocapture` prints each mapping.

#[path = "support/body.rs"]
mod body;
mod common;

use std::path::Path;

use body::{Body, Stance};
use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::{canonicalize_bvh, Canonicalizer};
use wbwam_motion::rig::{detect, detect_explained, heuristic, Detection, MappingRule, RigError, RigProfile};
use wbwam_motion::rig_geometry::ReadPose;
use wbwam_motion::rotation::{dot, normalized, sub};
use wbwam_motion::skeleton::{JOINT_NAMES, NUM_JOINTS, NUM_SKELETON_JOINTS, Z_UP_TO_Y_UP};
use wbwam_motion::{mpjre_degrees, Axis, CanonicalMotion, Quat};

/// The source joint index each canonical joint maps to.
fn indices(bvh: &Bvh, p: &RigProfile) -> [Option<usize>; NUM_SKELETON_JOINTS] {
    p.joints.clone().map(|n| n.and_then(|n| bvh.joint(&n)))
}

/// Every frame converted, no frames dropped or resampled (the clip's own rate).
fn run(bvh: &Bvh, p: &RigProfile) -> CanonicalMotion {
    Canonicalizer::new(bvh, p.clone()).unwrap_or_else(|e| panic!("canonicalizer: {e}")).run(bvh)
}

/// Largest angle (rad) between the per-joint rotations of two motions, and between their roots.
fn max_diff(a: &CanonicalMotion, b: &CanonicalMotion) -> (f64, f64) {
    assert_eq!(a.frames(), b.frames());
    let (mut pose, mut root) = (0.0f64, 0.0f64);
    for t in 0..a.frames() {
        for j in 0..NUM_JOINTS {
            pose = pose.max(a.joint_quat(t, j).angle_to(b.joint_quat(t, j)));
        }
        root = root.max(a.root_quat(t).angle_to(b.root_quat(t)));
    }
    (pose, root)
}

/// Both mappings pick the same joints: `named` of `a`, `fallback` of `b`, two files of one
/// hierarchy (same file order).
fn assert_same_joints(label: &str, a_bvh: &Bvh, named: &RigProfile, bvh: &Bvh, fallback: &RigProfile) {
    let (a, b) = (indices(a_bvh, named), indices(bvh, fallback));
    let mut wrong = Vec::new();
    for c in 0..NUM_SKELETON_JOINTS {
        if a[c] != b[c] {
            wrong.push(format!("{}: named {:?}, skeleton {:?}", JOINT_NAMES[c], a[c].map(|j| &a_bvh.joints[j].name), b[c].map(|j| &bvh.joints[j].name)));
        }
    }
    println!("{label}: {} / {NUM_SKELETON_JOINTS} canonical joints map to the same source joint", NUM_SKELETON_JOINTS - wrong.len());
    assert!(wrong.is_empty(), "{label}: the skeleton fallback maps differently:\n  {}", wrong.join("\n  "));
}

#[test]
fn renamed_t_and_a_pose_rigs_map_joint_by_joint_like_the_named_ones() {
    for stance in [Stance::T, Stance::A] {
        let body = Body::mixamo(stance, 24);
        let named = body.bvh("named.bvh");
        let renamed = body.renamed().bvh("renamed.bvh");
        let dn = detect_explained(&named).expect("the named rig maps");
        let dr = detect_explained(&renamed).unwrap_or_else(|e| panic!("{stance:?}: the renamed rig does not map: {e}"));
        assert_eq!(dn.rule, MappingRule::Names);
        // A Y-up rig standing in its zero pose facing +Z reads as nothing to change: the heuristic's
        // conversion is what it was before the readings.
        assert_eq!(dn.profile, heuristic(&named).expect("heuristic"), "{stance:?}: the readings changed a standard rig");
        assert_eq!(dr.rule, MappingRule::Skeleton(ReadPose::ZeroPose), "{stance:?}");
        println!("{stance:?}-pose, renamed: {}", dr.report());
        // File order is the same in both, so indices compare joint by joint.
        assert_same_joints(&format!("{stance:?}-pose"), &named, &dn.profile, &renamed, &dr.profile);
        let roll = ["mixamorig:LeftForeArmRoll", "mixamorig:RightForeArmRoll"].map(|n| format!("j{}", body.index(n)));
        assert!(dr.notes.iter().any(|n| roll.iter().all(|r| n.contains(&format!("{r},")) || n.ends_with(r.as_str()))), "the twist bones {roll:?} are folded: {:?}", dr.notes);
        let (pose, root) = max_diff(&run(&named, &dn.profile), &run(&renamed, &dr.profile));
        println!("{stance:?}-pose: named vs renamed: max joint diff {pose:.1e} rad, root {root:.1e} rad");
        assert!(pose < 1e-9 && root < 1e-9, "{stance:?}: same mapping, different poses ({pose}, {root})");
    }
}

#[test]
fn a_z_up_world_converts_to_the_poses_of_the_y_up_one() {
    let body = Body::mixamo(Stance::T, 24);
    // Y up -> Z up is the inverse of the canonical Z-up -> Y-up turn.
    let z_up = body.turned_world(Z_UP_TO_Y_UP.conj());
    for (label, y, z) in [("named", body.clone(), z_up.clone()), ("renamed", body.renamed(), z_up.renamed())] {
        let (y, z) = (y.bvh("y-up.bvh"), z.bvh("z-up.bvh"));
        let (dy, dz) = (detect_explained(&y).expect("y-up maps"), detect_explained(&z).expect("z-up maps"));
        println!("{label}, Z-up: {}", dz.report());
        assert_eq!((dy.profile.up, dz.profile.up), (Axis::Y, Axis::Z), "{label}: the up axis is read from the motion");
        assert_eq!(dz.profile.zero_pose, None, "{label}: the Z-up zero pose stands upright in its world");
        assert_same_joints(&format!("{label} Z-up"), &y, &dy.profile, &z, &dz.profile);
        let (pose, root) = max_diff(&run(&y, &dy.profile), &run(&z, &dz.profile));
        println!("{label}: Y-up vs Z-up: max joint diff {pose:.1e} rad, root orientation {root:.1e} rad");
        assert!(pose < 1e-4, "{label}: the Z-up file's 63-D differs by {pose} rad");
        assert!(root < 1e-4, "{label}: the Z-up file's root orientation differs by {root} rad");
    }
}

#[test]
fn a_zero_pose_lying_on_its_back_converts_like_the_standing_one() {
    let body = Body::mixamo(Stance::A, 24);
    // -90 degrees about X: the face (+Z) turns up, the head (+Y) to -Z; the motion still stands.
    let lying = body.turned_zero_pose(Quat::from_axis_angle([-std::f64::consts::FRAC_PI_2, 0.0, 0.0]));
    for (label, s, l) in [("named", body.clone(), lying.clone()), ("renamed", body.renamed(), lying.renamed())] {
        let (s, l) = (s.bvh("standing.bvh"), l.bvh("lying.bvh"));
        let (ds, dl) = (detect_explained(&s).expect("standing maps"), detect_explained(&l).expect("lying maps"));
        println!("{label}, lying: {}", dl.report());
        assert_eq!(dl.profile.up, Axis::Y);
        assert!(dl.profile.zero_pose.is_some(), "{label}: the lying zero pose is turned");
        assert_same_joints(&format!("{label} lying"), &s, &ds.profile, &l, &dl.profile);
        let (pose, root) = max_diff(&run(&s, &ds.profile), &run(&l, &dl.profile));
        println!("{label}: standing vs lying zero pose: max joint diff {pose:.1e} rad, root {root:.1e} rad");
        assert!(pose < 1e-4 && root < 1e-4, "{label}: the lying zero pose converts differently ({pose}, {root} rad)");
    }
}

/// LAFAN1's pelvis frame, `Hips = "x:+y z:+x"` (columns: where the local axes point in the upright
/// body): local x -> +Y (up), y -> +Z, z -> +X (left). Its spine joints share it.
const LAFAN1_PELVIS: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
/// A pelvis frame on the world's axes, so a stick spine (along the spine frame's local +x, which is
/// the pelvis's left) runs along the hip line.
const HIP_LINE_PELVIS: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// LAFAN1's leg frame, `"x:-y z:-x"`: x -> -Y (down the leg), y -> +Z, z -> -X.
const LAFAN1_LEG: [[f64; 3]; 3] = [[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
/// LAFAN1's left arm frame, `"x:+x z:+y"`: x -> +X (out along the arm), y -> -Z, z -> +Y.
const LAFAN1_LEFT_ARM: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]];
/// LAFAN1's right arm frame, `"x:-x z:-y"`: x -> -X, y -> -Z, z -> -Y.
const LAFAN1_RIGHT_ARM: [[f64; 3]; 3] = [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]];

/// The body re-rigged as LAFAN1 is: one set of local axes per body part (spine, each leg, each
/// arm), the bones running along local +x, so the zero pose (every rotation zero) is a stick; the
/// pelvis's axes set to `pelvis`. The motion is unchanged in the world.
fn stick(body: &Body, pelvis: [[f64; 3]; 3]) -> Body {
    let n = body.bones.len();
    let part = |j: usize| {
        let name = &body.bones[j].name;
        if body.bones[j].parent.is_none() {
            pelvis
        } else if name.contains("Left") && (name.contains("Leg") || name.contains("Foot") || name.contains("Toe")) || name.contains("Right") && (name.contains("Leg") || name.contains("Foot") || name.contains("Toe")) {
            LAFAN1_LEG
        } else if name.contains("LeftShoulder") || name.contains("LeftArm") || name.contains("LeftForeArm") || name.contains("LeftHand") {
            LAFAN1_LEFT_ARM
        } else if name.contains("RightShoulder") || name.contains("RightArm") || name.contains("RightForeArm") || name.contains("RightHand") {
            LAFAN1_RIGHT_ARM
        } else {
            LAFAN1_PELVIS
        }
    };
    let frame: Vec<Quat> = (0..n).map(|j| Quat::from_matrix(part(j))).collect();
    let mut out = body.clone();
    for (j, bone) in out.bones.iter_mut().enumerate() {
        // Offsets are in the parent's local axes; the End Site in the joint's own.
        if let Some(p) = body.bones[j].parent {
            bone.offset = frame[p].conj().rotate(body.bones[j].offset);
        }
        bone.end_site = body.bones[j].end_site.map(|e| frame[j].conj().rotate(e));
    }
    for q in &mut out.local {
        for j in 0..n {
            let parent = body.bones[j].parent.map_or(Quat::IDENTITY, |p| frame[p].conj());
            q[j] = parent * q[j] * frame[j];
        }
    }
    out
}

#[test]
fn a_stick_zero_pose_is_read_in_the_first_frame_with_the_pelvis_frame_from_the_motion() {
    let body = Body::mixamo(Stance::T, 24);
    let upright = body.bvh("upright.bvh");
    let du = detect_explained(&upright).expect("upright maps");
    let mu = run(&upright, &du.profile);
    // LAFAN1's layout (pelvis local +x up), then a pelvis on the world's axes whose stick spine runs
    // along the hip line: the name heuristic's profile alone took the pelvis up from the spine's
    // zero-pose direction, 1 degree off in the first and along the hip line (an error) in the second.
    for (layout, pelvis, up_row) in [("LAFAN1 pelvis", LAFAN1_PELVIS, 0usize), ("spine along the hip line", HIP_LINE_PELVIS, 1)] {
        let named_stick = stick(&body, pelvis).bvh("stick.bvh");
        match Canonicalizer::new(&named_stick, heuristic(&named_stick).expect("the heuristic maps the stick")) {
            Ok(c) => println!("{layout}: the heuristic profile alone: root orientation {:.1} deg from the upright rig's", max_diff(&mu, &c.run(&named_stick)).1.to_degrees()),
            Err(e) => {
                println!("{layout}: the heuristic profile alone: {e}");
                assert!(up_row == 1 && e.to_string().contains("hip line"), "{layout}: {e}");
            }
        }
        for (label, b) in [("named", stick(&body, pelvis)), ("renamed", stick(&body, pelvis).renamed())] {
            let label = format!("{layout}, {label}");
            let bvh = b.bvh("stick.bvh");
            let d = detect_explained(&bvh).unwrap_or_else(|e| panic!("{label}: the stick rig does not map: {e}"));
            println!("{label}: {}", d.report());
            if label.ends_with("renamed") {
                assert_eq!(d.rule, MappingRule::Skeleton(ReadPose::Frame(0)));
            }
            assert_same_joints(&label, &upright, &du.profile, &bvh, &d.profile);
            let pelvis_name = d.profile.joints[0].clone().unwrap_or_default();
            let table = d.profile.frames.get(&pelvis_name).unwrap_or_else(|| panic!("{label}: a pelvis frame from the motion: {:?}", d.notes));
            // The pelvis's up axis (local x for LAFAN1's layout, y for the other) goes to canonical up:
            // row 1 (canonical Y) of the table has its 1 in that column.
            assert_eq!(table[1][up_row], 1.0, "{label}: the pelvis's up axis: {table:?}");
            let m = run(&bvh, &d.profile);
            let (_, root) = max_diff(&mu, &m);
            println!("{label}: stick vs upright root orientation {root:.1e} rad");
            assert!(root < 1e-4, "{label}: the pelvis frame differs by {root} rad");
            // Segment directions are the conversion's rule: every segment points where the upright
            // rig's does, whatever the rest frames.
            let mut worst: f64 = 0.0;
            for t in 0..m.frames() {
                let (a, b) = (mu.joint_positions(t), m.joint_positions(t));
                for c in 1..NUM_SKELETON_JOINTS {
                    let p = wbwam_motion::skeleton::PARENTS[c] as usize;
                    if let (Some(u), Some(v)) = (normalized(sub(a[c], a[p])), normalized(sub(b[c], b[p]))) {
                        worst = worst.max(dot(u, v).clamp(-1.0, 1.0).acos());
                    }
                }
            }
            assert!(worst < 1e-4, "{label}: segment directions differ by {worst} rad");
            // The twist about them is the rest frames': hips, knees, shoulders and elbows, framed
            // from the hinges, turn as the upright rig's do (measured: 0.0 degrees; bound 3). Only
            // the toes differ, by the foot's pitch (7.7 degrees): the stick's toe frame points
            // forward and level, as LAFAN1's and Bandai's tables do, the upright rig's keeps the
            // ankle's.
            let per_joint: Vec<String> = (0..NUM_JOINTS)
                .map(|j| {
                    let w = (0..m.frames()).map(|t| mu.joint_quat(t, j).angle_to(m.joint_quat(t, j))).fold(0.0, f64::max).to_degrees();
                    if [0usize, 1, 3, 4, 15, 16, 17, 18].contains(&j) {
                        assert!(w < 3.0, "{label}: {} turns {w:.2} degrees away from the upright rig's", JOINT_NAMES[j + 1]);
                    }
                    format!("{} {w:.1}", JOINT_NAMES[j + 1])
                })
                .collect();
            println!("{label}: segment directions within {:.1e} deg; largest joint difference to the upright rig, deg: {}", worst.to_degrees(), per_joint.join(", "));
        }
    }
}

/// The message of the error detecting `bvh` gives, which must name each of `joints`.
fn error_naming(label: &str, bvh: &Bvh, joints: &[String]) -> String {
    let err = match detect(bvh) {
        Ok(p) => panic!("{label}: mapped, expected an error: {:?}", p.joints),
        Err(e @ RigError::Unmapped { .. }) => e.to_string(),
        Err(e) => panic!("{label}: the wrong error: {e}"),
    };
    println!("{label}: {err}");
    for j in joints {
        assert!(err.contains(&format!("`{j}`")) || err.contains(&format!("{j},")) || err.contains(&format!("{j} ")), "{label}: the error does not name {j}: {err}");
    }
    err
}

#[test]
fn ambiguous_geometry_is_an_error_naming_the_joints() {
    let j = |body: &Body, name: &str| format!("j{}", body.index(&format!("mixamorig:{name}")));

    // The collar as long as the upper arm: which one swings the upper arm is not in the geometry.
    let mut even = Body::mixamo(Stance::T, 12);
    for (side, s) in [("Left", 1.0), ("Right", -1.0)] {
        let arm = even.index(&format!("mixamorig:{side}Arm"));
        even.bones[arm].offset = [27.0 * s, 0.0, 0.0];
    }
    let names = [j(&even, "LeftShoulder"), j(&even, "LeftArm"), j(&even, "LeftForeArm")];
    let err = error_naming("collar = upper arm", &even.renamed().bvh("even.bvh"), &names);
    assert!(err.contains("collar"), "{err}");

    // Arms raised above the head in the zero pose and the whole clip: no head is apart from them.
    let mut raised = Body::mixamo(Stance::T, 12);
    for (side, s) in [("Left", 1.0f64), ("Right", -1.0)] {
        for bone in ["ForeArm", "ForeArmRoll", "Hand"] {
            let k = raised.index(&format!("mixamorig:{side}{bone}"));
            let len = wbwam_motion::rotation::norm(raised.bones[k].offset);
            raised.bones[k].offset = [0.2 * len * s, len, 0.0];
        }
        for f in raised.local.iter_mut() {
            let arm = raised.bones.iter().position(|b| b.name == format!("mixamorig:{side}Arm")).unwrap_or(0);
            f[arm] = Quat::IDENTITY;
        }
    }
    let names = [j(&raised, "HeadTop_End")];
    let err = error_naming("arms raised", &raised.renamed().bvh("raised.bvh"), &names);
    assert!(err.contains("zero pose") && err.contains("first frame"), "{err}");

    // Five chains from one joint: a star, not a body.
    let mut star = String::from("HIERARCHY\nROOT c\n{\n  OFFSET 0 100 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n");
    for (k, dir) in [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.3], [0.0, -1.0, -0.3]].iter().enumerate() {
        star.push_str(&format!(
            "  JOINT a{k}\n  {{\n    OFFSET {} {} {}\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n    {{\n      OFFSET {} {} {}\n    }}\n  }}\n",
            dir[0] * 10.0, dir[1] * 10.0, dir[2] * 10.0, dir[0] * 30.0, dir[1] * 30.0, dir[2] * 30.0
        ));
    }
    star.push_str(&format!("}}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n{}\n", vec!["0"; 21].join(" ")));
    let bvh = Bvh::parse(&star, Path::new("star.bvh")).expect("the star parses");
    error_naming("star", &bvh, &["c".to_string(), "a0".into(), "a4".into()]);
}

/// Write `d` as a mapping file, read it back, and convert with it.
fn round_trip(label: &str, bvh: &Bvh, d: &Detection) {
    let text = d.mapping_file(Path::new("clip.bvh")).unwrap_or_else(|| panic!("{label}: the mapping cannot be written"));
    let back = RigProfile::from_toml(&text, Path::new("MAPPING.toml")).unwrap_or_else(|e| panic!("{label}: the written mapping does not parse: {e}\n{text}"));
    assert_eq!(back, d.profile, "{label}: the mapping file gives another profile:\n{text}");
    let (a, b) = (canonicalize_bvh(bvh, d.profile.clone(), 30.0).expect("convert"), canonicalize_bvh(bvh, back, 30.0).expect("convert with the file"));
    assert_eq!(a.motion, b.motion, "{label}: the mapping file converts differently");
    assert_eq!(a.rig, b.rig);
}

#[test]
fn the_written_mapping_file_reproduces_the_conversion() {
    let body = Body::mixamo(Stance::A, 24);
    let lying = body.turned_zero_pose(Quat::from_axis_angle([-std::f64::consts::FRAC_PI_2, 0.0, 0.0]));
    let cases = [
        ("renamed (skeleton)", body.renamed()),
        ("named Z-up (heuristic, up = z)", body.turned_world(Z_UP_TO_Y_UP.conj())),
        ("renamed lying (zero_pose)", lying.renamed()),
        ("renamed stick (pelvis and limb [frames])", stick(&body, LAFAN1_PELVIS).renamed()),
    ];
    for (label, b) in cases {
        let bvh = b.bvh("clip.bvh");
        let d = detect_explained(&bvh).unwrap_or_else(|e| panic!("{label}: {e}"));
        if label.starts_with("renamed stick") {
            let text = d.mapping_file(Path::new("clip.bvh")).unwrap_or_default();
            println!("{label}: the written mapping file:\n{text}");
        }
        round_trip(label, &bvh, &d);
    }
}

/// Every joint of `bvh` renamed `j0`, `j1`, ... in file order.
fn renamed(bvh: &Bvh) -> Bvh {
    let mut b = bvh.clone();
    for (i, j) in b.joints.iter_mut().enumerate() {
        j.name = format!("j{i}");
    }
    b
}

/// The fallback's poses against the profile's, every joint renamed; returns MPJRE in degrees.
fn renamed_against_profile(label: &str, bvh: &Bvh) -> f64 {
    let profile = detect(bvh).expect("the profile");
    let r = renamed(bvh);
    let d = detect_explained(&r).unwrap_or_else(|e| panic!("{label}: the renamed file does not map: {e}"));
    println!("{label} (profile {}), renamed: {}", profile.name, d.report().lines().take(1 + d.notes.len()).collect::<Vec<_>>().join("\n  "));
    assert!(matches!(d.rule, MappingRule::Skeleton(_)), "{label}: {:?}", d.rule);
    let (a, b) = (indices(bvh, &profile), indices(&r, &d.profile));
    let differ: Vec<String> = (0..NUM_SKELETON_JOINTS)
        .filter(|&c| a[c] != b[c])
        .map(|c| format!("{} profile {:?} skeleton {:?}", JOINT_NAMES[c], a[c].map(|j| &bvh.joints[j].name), b[c].map(|j| &bvh.joints[j].name)))
        .collect();
    let (m, n) = (canonicalize_bvh(bvh, profile, 30.0).expect("convert"), canonicalize_bvh(&r, d.profile, 30.0).expect("convert renamed"));
    let e = mpjre_degrees(&m.motion.poses, &n.motion.poses);
    println!("{label}: {} / 22 joints as the profile maps them{}; MPJRE to the profile's conversion {e:.2e} deg", 22 - differ.len(), if differ.is_empty() { String::new() } else { format!(" (differ: {})", differ.join("; ")) });
    e
}

/// The renamed synthetic source (an A-pose with in-line forearm twist bones) against its profile.
#[test]
fn the_renamed_synthetic_rig_converts_as_its_profile_does() {
    let clip = &wbwam_motion::synthetic::generate(0, 1, 2.0, 30.0)[0];
    let bvh = Bvh::parse(&clip.bvh, Path::new(&clip.name)).expect("synthetic BVH parses");
    let e = renamed_against_profile("wbwam-synth", &bvh);
    assert!(e < 2.0, "wbwam-synth renamed: MPJRE {e} deg to the profile's conversion");
}

/// The strongest test: real files, every joint renamed, convert without a rig as their profile
/// converts them. mb31 (T-pose zero pose, splayed thighs), daz (T-pose, eyes, five fingers) and
/// max31 (arms down) are read in their zero pose; LAFAN1 and Bandai (stick zero poses, every bone
/// along a local axis) in a frame, their pelvis frame and limb frames read from the motion, which
/// gives their profiles' measured tables. Bound: the 2 degrees MPJRE; measured 0 to 1e-15
/// (the fallback picks the profile's joints and frames, so the conversion is the same arithmetic).
#[test]
fn renamed_real_files_convert_as_their_profiles_do() {
    let Some(root) = common::shared_data() else { return };
    let mut failures = Vec::new();
    let files = [
        "cmu/mb31/07_01",
        "cmu/mb31/02_04",
        "cmu/daz/07_01",
        "cmu/daz/acrnn_indian_04",
        "cmu/max31/131_01",
        "cmu/max31/animateddrawings_jumping_jacks",
        "humanoid/lafan1_human_bvh/walk4_subject1",
        "humanoid/lafan1_human_bvh/dance1_subject1",
        "bandai/dataset-1/data/dataset-1_walk_normal_001",
        "bandai/dataset-1/data/dataset-1_bow_normal_001",
    ];
    for rel in files {
        let path = root.join(format!("{rel}.bvh.gz"));
        let bvh = match Bvh::read(&path) {
            Ok(b) => b,
            Err(e) => {
                eprintln!("skipped {rel}: {e}");
                continue;
            }
        };
        let e = renamed_against_profile(rel, &bvh);
        if e >= 2.0 {
            failures.push(format!("{rel}: {e:.2} deg"));
        }
    }
    assert!(failures.is_empty(), "renamed files convert away from their profile: {failures:?}");
}

/// cc, measured and printed, not held: its profile keeps the plain swings from a zero pose whose
/// legs point up, where the fallback reads the limbs' frames from the hinges, and it maps the neck
/// to the second of two neck twist bones.
#[test]
fn renamed_cc_rigs_are_measured() {
    let Some(root) = common::shared_data() else { return };
    for rel in ["cmu/cc/07_05", "cmu/cc/02_01"] {
        let Ok(bvh) = Bvh::read(&root.join(format!("{rel}.bvh.gz"))) else {
            eprintln!("skipped {rel}: not readable");
            continue;
        };
        let profile = detect(&bvh).expect("the profile");
        match detect_explained(&renamed(&bvh)) {
            Ok(_) => {
                renamed_against_profile(rel, &bvh);
            }
            Err(e) => println!("{rel} (profile {}), renamed: no mapping: {e}", profile.name),
        }
    }
}
