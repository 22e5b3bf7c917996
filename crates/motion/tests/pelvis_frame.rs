//! The canonical pelvis frame convention (see `canonicalize`): up from the source pelvis joint's own
//! frame, left from the hip line; never from where the rig puts its lowest spine joint.

use std::path::Path;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::Canonicalizer;
use wbwam_motion::rig::RigProfile;
use wbwam_motion::rotation::{dot, normalized, Vec3};

/// A 7-joint rig: hips, two legs, a lumbar joint at `lumbar`, a chest straight above it. `axis(v)`
/// turns an upright (Y up, left +X) offset into the file's zero-pose layout. One frame, all zero.
fn rig(lumbar: Vec3, axis: impl Fn(Vec3) -> Vec3) -> Bvh {
    let o = |v: Vec3| {
        let w = axis(v);
        format!("OFFSET {} {} {}", w[0], w[1], w[2])
    };
    let ch = "CHANNELS 3 Zrotation Xrotation Yrotation";
    let text = format!(
        "HIERARCHY\nROOT Hips\n{{\n{}\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\
         JOINT LUpLeg\n{{\n{}\n{ch}\nJOINT LLeg\n{{\n{}\n{ch}\nEnd Site\n{{\n{}\n}}\n}}\n}}\n\
         JOINT RUpLeg\n{{\n{}\n{ch}\nJOINT RLeg\n{{\n{}\n{ch}\nEnd Site\n{{\n{}\n}}\n}}\n}}\n\
         JOINT Lumbar\n{{\n{}\n{ch}\nJOINT Chest\n{{\n{}\n{ch}\nEnd Site\n{{\n{}\n}}\n}}\n}}\n}}\n\
         MOTION\nFrames: 1\nFrame Time: 0.0333333\n{}\n",
        o([0.0, 100.0, 0.0]),
        o([10.0, 0.0, 0.0]),
        o([0.0, -45.0, 0.0]),
        o([0.0, -45.0, 0.0]),
        o([-10.0, 0.0, 0.0]),
        o([0.0, -45.0, 0.0]),
        o([0.0, -45.0, 0.0]),
        o(lumbar),
        o([0.0, 30.0, 0.0]),
        o([0.0, 30.0, 0.0]),
        vec!["0"; 24].join(" ")
    );
    Bvh::parse(&text, Path::new("pelvis-fixture.bvh")).expect("fixture parses")
}

fn profile(frames: &str) -> RigProfile {
    let text = format!(
        "name = \"fixture\"\nunits_to_m = 0.01\n[joints]\npelvis = \"Hips\"\nleft_hip = \"LUpLeg\"\nright_hip = \"RUpLeg\"\n\
         left_knee = \"LLeg\"\nright_knee = \"RLeg\"\nspine1 = \"Lumbar\"\nspine3 = \"Chest\"\n{frames}"
    );
    RigProfile::from_toml(&text, Path::new("fixture.toml")).expect("profile parses")
}

fn angle_deg(a: Vec3, b: Vec3) -> f64 {
    dot(normalized(a).unwrap(), normalized(b).unwrap()).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The canonical pelvis's up and left axes in the world, frame 0.
fn pelvis_axes(bvh: &Bvh, profile: RigProfile) -> (Vec3, Vec3) {
    let m = Canonicalizer::new(bvh, profile).expect("canonicalizer").run(bvh);
    let r = m.root_quat(0);
    (r.rotate([0.0, 1.0, 0.0]), r.rotate([1.0, 0.0, 0.0]))
}

#[test]
fn upright_rig_keeps_its_pelvis_upright_whatever_its_lumbar_offset() {
    // The lumbar joint 20 degrees behind the hips' up axis (as LAFAN1's Spine), then 10 ahead (cc).
    for tilt in [-20f64, 10.0] {
        let t = tilt.to_radians();
        let bvh = rig([0.0, 7.0 * t.cos(), 7.0 * t.sin()], |v| v);
        let (up, left) = pelvis_axes(&bvh, profile(""));
        assert!(angle_deg(up, [0.0, 1.0, 0.0]) < 1e-4, "tilt {tilt}: pelvis up {up:?}");
        assert!(angle_deg(left, [1.0, 0.0, 0.0]) < 1e-4, "tilt {tilt}: pelvis left {left:?}");
    }
}

#[test]
fn a_lying_zero_pose_takes_its_pelvis_frame_from_the_table_or_the_spine() {
    // The same body lying along +X (up -> +X, left -> -Z): a stick zero pose as Bandai's or LAFAN1's.
    let lying = |v: Vec3| [v[1], -v[2], -v[0]];
    let bvh = rig([0.0, 7.0, 0.0], lying);
    // Stated by a [frames] entry for the pelvis joint: local +X is up.
    let (up, _) = pelvis_axes(&bvh, profile("[frames]\nHips = \"x:+y z:-x\"\n"));
    // Without it the zero pose is not upright, so the spine gives the up axis.
    let (up_spine, _) = pelvis_axes(&bvh, profile(""));
    // In the file's world the canonical pelvis's up points where the body's up does: +X.
    assert!(angle_deg(up, [1.0, 0.0, 0.0]) < 1e-4, "table: pelvis up {up:?}");
    assert!(angle_deg(up_spine, [1.0, 0.0, 0.0]) < 1e-4, "spine: pelvis up {up_spine:?}");
}

#[test]
fn a_pelvis_up_along_the_hip_line_is_an_error_naming_the_joint() {
    let bvh = rig([0.0, 7.0, 0.0], |v| v);
    let err = Canonicalizer::new(&bvh, profile("[frames]\nHips = \"x:+y y:+x\"\n")).unwrap_err().to_string();
    assert!(err.contains("Hips") && err.contains("hip line"), "{err}");
}
