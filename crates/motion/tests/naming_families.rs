//! The naming families of public BVH sources that have no built-in profile: each a hand-written
//! rig (the hierarchy is written here, not downloaded) standing in a T-pose, which must convert
//! without `--rig` and whose automatic mapping is checked joint by joint.
//!
//! `cargo test -p wbwam-motion --test naming_families -- --nocapture` prints the count of
//! canonical joints each family maps as expected; with `WBWAM_FAMILY_BVH_DIR=DIR` it also writes each
//! family's rig there as `NAME.bvh`, for `wbwam motion preview` to draw.

use std::path::Path;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::canonicalize_bvh;
use wbwam_motion::rig::{detect, RigProfile};
use wbwam_motion::skeleton::JOINT_NAMES;

/// One bone of a test rig: its name (with `{S}` for the side), its parent's, and its offset
/// (x to the rig's left for `{S}` = left; mirrored for the right side), in centimetres, Y up.
struct Bone(&'static str, &'static str, [f64; 3]);

/// A naming family: its trunk, one side's limbs, the side spellings and the expected mapping
/// (canonical joint -> bone name, `{S}` for the side; `left_*` joints stand for both sides).
struct Family {
    name: &'static str,
    /// Spelling of `{P}`, a prefix of every name (Mixamo's `mixamorig1:` and the like).
    prefix: &'static str,
    /// Spellings of left and right for `{S}`.
    sides: [&'static str; 2],
    /// The root first; the rest in parent order.
    trunk: &'static [Bone],
    /// Both sides are made from these.
    limbs: &'static [Bone],
    expect: &'static [(&'static str, &'static str)],
}

/// The usual T-pose limbs with the given names: hip offset, thigh, shin, foot; collar, upper arm,
/// forearm, hand. `pelvis` and `chest` are the trunk bones they hang from.
macro_rules! limbs {
    ($pelvis:literal, $chest:literal, [$($hipjoint:literal)?], $hip:literal, $knee:literal, $ankle:literal, $toe:literal, $collar:literal, $shoulder:literal, $elbow:literal, $wrist:literal $(, $extra:expr)*) => {
        &[
            $(Bone($hipjoint, $pelvis, [5.0, -2.0, 0.0]),)?
            Bone($hip, limbs!(@parent $pelvis $(, $hipjoint)?), [4.0, -3.0, 0.0]),
            Bone($knee, $hip, [0.0, -42.0, 0.0]),
            Bone($ankle, $knee, [0.0, -40.0, 0.0]),
            Bone($toe, $ankle, [0.0, -6.0, 12.0]),
            Bone($collar, $chest, [4.0, 8.0, 0.0]),
            Bone($shoulder, $collar, [12.0, 0.0, 0.0]),
            Bone($elbow, $shoulder, [27.0, 0.0, 0.0]),
            Bone($wrist, $elbow, [25.0, 0.0, 0.0]),
            $($extra,)*
        ]
    };
    (@parent $pelvis:literal) => { $pelvis };
    (@parent $pelvis:literal, $hipjoint:literal) => { $hipjoint };
}

/// The trunk every family shares in shape: pelvis at 95 cm, a spine of `n` bones to the chest,
/// neck, head.
const UP: [f64; 3] = [0.0, 10.0, 0.0];

/// Mixamo's rig, every name behind `prefix`.
fn mixamo(name: &'static str, prefix: &'static str) -> Family {
    Family {
        name,
        prefix,
        sides: ["Left", "Right"],
        trunk: &[
            Bone("{P}Hips", "", [0.0, 95.0, 0.0]),
            Bone("{P}Spine", "{P}Hips", UP),
            Bone("{P}Spine1", "{P}Spine", UP),
            Bone("{P}Spine2", "{P}Spine1", UP),
            Bone("{P}Neck", "{P}Spine2", UP),
            Bone("{P}Head", "{P}Neck", UP),
        ],
        limbs: limbs!(
            "{P}Hips", "{P}Spine2", [], "{P}{S}UpLeg", "{P}{S}Leg", "{P}{S}Foot", "{P}{S}ToeBase", "{P}{S}Shoulder", "{P}{S}Arm", "{P}{S}ForeArm", "{P}{S}Hand",
            Bone("{P}{S}HandThumb1", "{P}{S}Hand", [3.0, 0.0, 3.0])
        ),
        expect: &[
            ("pelvis", "{P}Hips"), ("spine1", "{P}Spine"), ("spine2", "{P}Spine1"), ("spine3", "{P}Spine2"), ("neck", "{P}Neck"), ("head", "{P}Head"),
            ("left_hip", "{P}{S}UpLeg"), ("left_knee", "{P}{S}Leg"), ("left_ankle", "{P}{S}Foot"), ("left_foot", "{P}{S}ToeBase"),
            ("left_collar", "{P}{S}Shoulder"), ("left_shoulder", "{P}{S}Arm"), ("left_elbow", "{P}{S}ForeArm"), ("left_wrist", "{P}{S}Hand"),
        ],
    }
}

fn families() -> Vec<Family> {
    vec![
        mixamo("Mixamo (mixamorig12:)", "mixamorig12:"),
        mixamo("Mixamo (no separator)", "mixamorig"),
        Family {
            name: "CMU ASF/AMC",
            prefix: "",
            sides: ["l", "r"],
            trunk: &[
                Bone("root", "", [0.0, 95.0, 0.0]),
                Bone("lowerback", "root", UP),
                Bone("upperback", "lowerback", UP),
                Bone("thorax", "upperback", UP),
                Bone("lowerneck", "thorax", UP),
                Bone("upperneck", "lowerneck", [0.0, 5.0, 0.0]),
                Bone("head", "upperneck", [0.0, 5.0, 0.0]),
            ],
            limbs: limbs!(
                "root", "thorax", ["{S}hipjoint"], "{S}femur", "{S}tibia", "{S}foot", "{S}toes", "{S}clavicle", "{S}humerus", "{S}radius", "{S}wrist",
                Bone("{S}hand", "{S}wrist", [8.0, 0.0, 0.0])
            ),
            expect: &[
                ("pelvis", "root"), ("spine1", "lowerback"), ("spine2", "upperback"), ("spine3", "thorax"), ("neck", "lowerneck"), ("head", "head"),
                ("left_hip", "{S}femur"), ("left_knee", "{S}tibia"), ("left_ankle", "{S}foot"), ("left_foot", "{S}toes"),
                ("left_collar", "{S}clavicle"), ("left_shoulder", "{S}humerus"), ("left_elbow", "{S}radius"), ("left_wrist", "{S}wrist"),
            ],
        },
        Family {
            name: "MakeHuman / MB-Lab",
            prefix: "",
            sides: ["l", "r"],
            trunk: &[
                Bone("root", "", [0.0, 95.0, 0.0]),
                Bone("spine05", "root", UP),
                Bone("spine04", "spine05", UP),
                Bone("spine03", "spine04", UP),
                Bone("spine02", "spine03", UP),
                Bone("spine01", "spine02", UP),
                Bone("neck01", "spine01", UP),
                Bone("head", "neck01", UP),
                Bone("jaw", "head", [0.0, -2.0, 5.0]),
            ],
            limbs: limbs!(
                "pelvis.{S}", "spine01", [], "upperleg01.{S}", "lowerleg01.{S}", "foot.{S}", "toe1-1.{S}", "clavicle.{S}", "upperarm01.{S}", "lowerarm01.{S}", "wrist.{S}",
                Bone("pelvis.{S}", "root", [3.0, -1.0, 0.0]),
                Bone("shoulder01.{S}", "clavicle.{S}", [2.0, 0.0, -1.0]),
                Bone("upperarm02.{S}", "upperarm01.{S}", [10.0, 0.0, 0.0]),
                Bone("lowerleg02.{S}", "lowerleg01.{S}", [0.0, -15.0, 0.0]),
                Bone("finger2-1.{S}", "wrist.{S}", [8.0, 0.0, 0.0]),
                Bone("toe2-1.{S}", "foot.{S}", [2.0, -6.0, 12.0])
            ),
            expect: &[
                ("pelvis", "root"), ("spine1", "spine05"), ("spine2", "spine03"), ("spine3", "spine01"), ("neck", "neck01"), ("head", "head"),
                ("left_hip", "upperleg01.{S}"), ("left_knee", "lowerleg01.{S}"), ("left_ankle", "foot.{S}"), ("left_foot", "toe1-1.{S}"),
                ("left_collar", "clavicle.{S}"), ("left_shoulder", "upperarm01.{S}"), ("left_elbow", "lowerarm01.{S}"), ("left_wrist", "wrist.{S}"),
            ],
        },
        Family {
            name: "Blender Rigify metarig",
            prefix: "",
            sides: ["L", "R"],
            trunk: &[
                Bone("spine", "", [0.0, 95.0, 0.0]),
                Bone("spine.001", "spine", UP),
                Bone("spine.002", "spine.001", UP),
                Bone("spine.003", "spine.002", UP),
                Bone("spine.004", "spine.003", UP),
                Bone("spine.005", "spine.004", [0.0, 5.0, 0.0]),
                Bone("spine.006", "spine.005", [0.0, 5.0, 0.0]),
            ],
            limbs: limbs!(
                "spine", "spine.003", [], "thigh.{S}", "shin.{S}", "foot.{S}", "toe.{S}", "shoulder.{S}", "upper_arm.{S}", "forearm.{S}", "hand.{S}",
                Bone("heel.02.{S}", "shin.{S}", [0.0, -40.0, -4.0])
            ),
            expect: &[
                ("pelvis", "spine"), ("spine1", "spine.001"), ("spine2", "spine.002"), ("spine3", "spine.003"), ("neck", "spine.004"), ("head", "spine.006"),
                ("left_hip", "thigh.{S}"), ("left_knee", "shin.{S}"), ("left_ankle", "foot.{S}"), ("left_foot", "toe.{S}"),
                ("left_collar", "shoulder.{S}"), ("left_shoulder", "upper_arm.{S}"), ("left_elbow", "forearm.{S}"), ("left_wrist", "hand.{S}"),
            ],
        },
        Family {
            name: "Unreal mannequin",
            prefix: "",
            sides: ["l", "r"],
            trunk: &[
                Bone("root", "", [0.0, 0.0, 0.0]),
                Bone("pelvis", "root", [0.0, 95.0, 0.0]),
                Bone("spine_01", "pelvis", UP),
                Bone("spine_02", "spine_01", UP),
                Bone("spine_03", "spine_02", UP),
                Bone("neck_01", "spine_03", UP),
                Bone("head", "neck_01", UP),
                Bone("ik_foot_root", "root", [0.0, 0.0, 0.0]),
            ],
            limbs: limbs!(
                "pelvis", "spine_03", [], "thigh_{S}", "calf_{S}", "foot_{S}", "ball_{S}", "clavicle_{S}", "upperarm_{S}", "lowerarm_{S}", "hand_{S}",
                Bone("upperarm_twist_01_{S}", "upperarm_{S}", [10.0, 0.0, 0.0]),
                Bone("thigh_twist_01_{S}", "thigh_{S}", [0.0, -20.0, 0.0]),
                Bone("calf_twist_01_{S}", "calf_{S}", [0.0, -20.0, 0.0]),
                Bone("ik_foot_{S}", "ik_foot_root", [10.0, 8.0, 0.0])
            ),
            expect: &[
                ("pelvis", "pelvis"), ("spine1", "spine_01"), ("spine2", "spine_02"), ("spine3", "spine_03"), ("neck", "neck_01"), ("head", "head"),
                ("left_hip", "thigh_{S}"), ("left_knee", "calf_{S}"), ("left_ankle", "foot_{S}"), ("left_foot", "ball_{S}"),
                ("left_collar", "clavicle_{S}"), ("left_shoulder", "upperarm_{S}"), ("left_elbow", "lowerarm_{S}"), ("left_wrist", "hand_{S}"),
            ],
        },
        Family {
            name: "Xsens / Rokoko",
            prefix: "",
            sides: ["Left", "Right"],
            trunk: &[
                Bone("Hips", "", [0.0, 95.0, 0.0]),
                Bone("Spine", "Hips", UP),
                Bone("Spine1", "Spine", UP),
                Bone("Spine2", "Spine1", UP),
                Bone("Spine3", "Spine2", UP),
                Bone("Neck", "Spine3", UP),
                Bone("Head", "Neck", UP),
            ],
            limbs: limbs!(
                "Hips", "Spine3", [], "{S}Thigh", "{S}Shin", "{S}Foot", "{S}Toe", "{S}Shoulder", "{S}UpperArm", "{S}ForeArm", "{S}Hand"
            ),
            expect: &[
                ("pelvis", "Hips"), ("spine1", "Spine"), ("spine2", "Spine2"), ("spine3", "Spine3"), ("neck", "Neck"), ("head", "Head"),
                ("left_hip", "{S}Thigh"), ("left_knee", "{S}Shin"), ("left_ankle", "{S}Foot"), ("left_foot", "{S}Toe"),
                ("left_collar", "{S}Shoulder"), ("left_shoulder", "{S}UpperArm"), ("left_elbow", "{S}ForeArm"), ("left_wrist", "{S}Hand"),
            ],
        },
    ]
}

/// The family's rig as BVH text: every joint with three rotation channels (the root also three
/// positions), two frames: the T-pose and one with every joint turned 10 degrees about Z.
fn bvh_text(f: &Family) -> String {
    let named = |n: &str| n.replace("{P}", f.prefix);
    let mut bones: Vec<(String, String, [f64; 3])> = f.trunk.iter().map(|b| (named(b.0), named(b.1), b.2)).collect();
    for (side, sx) in [(f.sides[0], 1.0), (f.sides[1], -1.0)] {
        for b in f.limbs {
            let name = named(b.0).replace("{S}", side);
            let parent = named(b.1).replace("{S}", side);
            if !bones.iter().any(|(n, ..)| *n == name) {
                bones.push((name, parent, [sx * b.2[0], b.2[1], b.2[2]]));
            }
        }
    }
    // Parents before children, as BVH nests them.
    let mut text = String::from("HIERARCHY\n");
    let mut order = Vec::new();
    fn emit(bones: &[(String, String, [f64; 3])], i: usize, depth: usize, text: &mut String, order: &mut Vec<usize>) {
        let (name, parent, o) = &bones[i];
        let ind = "  ".repeat(depth);
        let kw = if parent.is_empty() { "ROOT" } else { "JOINT" };
        let ch = if parent.is_empty() { "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" } else { "CHANNELS 3 Zrotation Xrotation Yrotation" };
        text.push_str(&format!("{ind}{kw} {name}\n{ind}{{\n{ind}  OFFSET {} {} {}\n{ind}  {ch}\n", o[0], o[1], o[2]));
        order.push(i);
        let kids: Vec<usize> = (0..bones.len()).filter(|&k| bones[k].1 == *name).collect();
        if kids.is_empty() {
            text.push_str(&format!("{ind}  End Site\n{ind}  {{\n{ind}    OFFSET 0 1 0\n{ind}  }}\n"));
        }
        for k in kids {
            emit(bones, k, depth + 1, text, order);
        }
        text.push_str(&format!("{ind}}}\n"));
    }
    emit(&bones, 0, 0, &mut text, &mut order);
    assert_eq!(order.len(), bones.len(), "{}: every bone hangs from the root", f.name);
    text.push_str("MOTION\nFrames: 2\nFrame Time: 0.0333333\n");
    for frame in 0..2 {
        let angle = if frame == 0 { 0.0 } else { 10.0 };
        let mut row = vec![0.0, 95.0, 0.0];
        row.extend([angle, 0.0, 0.0]);
        for _ in 1..bones.len() {
            row.extend([angle, 0.0, 0.0]);
        }
        text.push_str(&row.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" "));
        text.push('\n');
    }
    text
}

/// How many of the family's expected joints the automatic mapping gets right, and its profile.
fn mapped(f: &Family, profile: &RigProfile) -> usize {
    let mut right = 0;
    for (canon, bone) in f.expect {
        for (side_word, side) in [("left", f.sides[0]), ("right", f.sides[1])] {
            // Trunk joints appear once; limbs on both sides.
            if !canon.starts_with("left_") && side_word == "right" {
                continue;
            }
            let canon = canon.replacen("left", side_word, 1);
            let want = bone.replace("{P}", f.prefix).replace("{S}", side);
            let ci = JOINT_NAMES.iter().position(|n| *n == canon).unwrap_or_else(|| panic!("no canonical joint {canon}"));
            let got = profile.joints[ci].clone().unwrap_or_default();
            if got == want {
                right += 1;
            } else {
                eprintln!("{}: {canon} -> {got:?}, expected {want:?}", f.name);
            }
        }
    }
    right
}

#[test]
fn every_naming_family_converts_without_a_rig_and_maps_joint_by_joint() {
    let mut failures = Vec::new();
    for f in families() {
        let text = bvh_text(&f);
        if let Some(dir) = std::env::var_os("WBWAM_FAMILY_BVH_DIR") {
            let file = f.name.replace(|c: char| !c.is_ascii_alphanumeric(), "-");
            std::fs::write(Path::new(&dir).join(format!("{file}.bvh")), &text).unwrap();
        }
        let bvh = Bvh::parse(&text, Path::new(f.name)).unwrap_or_else(|e| panic!("{}: the test rig does not parse: {e}", f.name));
        let expected = f.expect.iter().map(|(c, _)| if c.starts_with("left_") { 2 } else { 1 }).sum::<usize>();
        let (right, converted) = match detect(&bvh) {
            Ok(profile) => {
                let right = mapped(&f, &profile);
                let converted = canonicalize_bvh(&bvh, profile, 30.0).map(|c| c.motion.frames() > 0).map_err(|e| e.to_string());
                (right, converted)
            }
            Err(e) => (0, Err(e.to_string())),
        };
        println!("{:<34} {right:>2} / {expected} joints mapped as expected, converts: {}", f.name, converted.as_ref().map_or_else(|e| format!("no ({e})"), |_| "yes".into()));
        if right != expected || converted.is_err() {
            failures.push(f.name);
        }
    }
    assert!(failures.is_empty(), "families that do not map or convert: {failures:?}");
}
