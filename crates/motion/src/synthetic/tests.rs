//! Tests of the synthetic source: the rig, the anatomy, the four motions and the BVH they are
//! written as.

use std::f64::consts::{PI, TAU};

use super::anatomy::*;
use super::bvh_writer::*;
use super::rig::*;
use super::*;
use crate::rotation::{add, dot, norm, sub, Axis, EulerOrder, Vec3};
use crate::skeleton::{JOINT_NAMES, PARENTS};

/// The channel layout and values of a BVH, parsed independently of the crate's BVH reader.
struct Parsed {
    /// (joint name, channel names) in file order.
    joints: Vec<(String, Vec<String>)>,
    frames_declared: usize,
    frame_time_line: String,
    rows: Vec<Vec<f64>>,
}

fn parse(bvh: &str) -> Parsed {
    let mut lines = bvh.lines();
    let mut joints: Vec<(String, Vec<String>)> = Vec::new();
    for line in lines.by_ref() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.first().copied() {
            Some("ROOT") | Some("JOINT") => joints.push((w[1].to_string(), Vec::new())),
            Some("CHANNELS") => {
                let n: usize = w[1].parse().unwrap();
                assert_eq!(w.len(), n + 2, "CHANNELS count matches names: {line}");
                joints.last_mut().unwrap().1 = w[2..].iter().map(|s| s.to_string()).collect();
            }
            Some("MOTION") => break,
            _ => {}
        }
    }
    let frames_declared = lines.next().unwrap().strip_prefix("Frames: ").unwrap().parse().unwrap();
    let frame_time_line = lines.next().unwrap().to_string();
    let rows = lines.map(|l| l.split(' ').map(|v| v.parse::<f64>().unwrap()).collect()).collect();
    Parsed { joints, frames_declared, frame_time_line, rows }
}

/// Per joint: local rotation from the channel values (degrees, in the listed order), and the
/// root position (cm).
fn decode(p: &Parsed, row: &[f64]) -> (Vec<Quat>, Vec3) {
    let mut k = 0;
    let mut rots = Vec::new();
    let mut root = [0.0; 3];
    for (_, channels) in &p.joints {
        let mut axes = Vec::new();
        let mut angles = Vec::new();
        for c in channels {
            let axis = Axis::parse(c.chars().next().unwrap()).unwrap();
            if c.ends_with("position") {
                root[axis.index()] = row[k];
            } else {
                axes.push(axis);
                angles.push(row[k].to_radians());
            }
            k += 1;
        }
        let order = EulerOrder::new([axes[0], axes[1], axes[2]]).unwrap();
        rots.push(Quat::from_euler(order, [angles[0], angles[1], angles[2]]));
    }
    (rots, root)
}

fn decoded_frames(bvh: &str) -> Vec<(Vec<Quat>, Vec3)> {
    let p = parse(bvh);
    p.rows.iter().map(|r| decode(&p, r)).collect()
}

fn as_pose(rots: &[Quat]) -> Pose {
    std::array::from_fn(|j| rots[j])
}

fn position(name: &str) -> Vec3 {
    zero_pose_positions().into_iter().find(|(n, _)| n == name).unwrap().1
}

#[test]
fn rig_indices_match_names() {
    let rig = rig();
    assert_eq!(rig.len(), N_JOINTS);
    let named = |j: usize| rig[j].name;
    assert_eq!((named(ROOT), named(PELVIS), named(NECK), named(HEAD)), ("Root", "Pelvis", "Neck", "Head"));
    assert_eq!(SPINE.map(named), ["Spine_01", "Spine_02", "Spine_03", "Chest"]);
    for (side, suffix) in [(0, "_L"), (1, "_R")] {
        for (ids, base) in [
            (THIGH, "Thigh"),
            (CALF, "Calf"),
            (FOOT, "Foot"),
            (TOE, "Toe"),
            (CLAVICLE, "Clavicle"),
            (UPPER_ARM, "UpperArm"),
            (FOREARM, "Forearm"),
            (TWIST, "ForearmTwist"),
            (HAND, "Hand"),
        ] {
            assert_eq!(named(ids[side]), format!("{base}{suffix}"));
        }
    }
    // BVH order: every parent precedes its children, so motion columns follow the rig order.
    for (j, def) in rig.iter().enumerate() {
        assert!(def.parent.map_or(j == 0, |p| p < j));
    }
}

#[test]
fn mapping_covers_the_canonical_skeleton_and_keeps_its_tree() {
    let map = rig_mapping();
    let canon: Vec<&str> = map.iter().map(|m| m.0).collect();
    assert_eq!(canon, JOINT_NAMES.to_vec());
    let rig = rig();
    let index = |name: &str| rig.iter().position(|j| j.name == name).unwrap_or_else(|| panic!("{name}"));
    let synth: Vec<usize> = map.iter().map(|m| index(m.1)).collect();
    let mut unique = synth.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), synth.len(), "each synth joint mapped once");
    // The synth joint of a canonical parent is an ancestor of the child's synth joint.
    for c in 1..JOINT_NAMES.len() {
        let target = synth[PARENTS[c] as usize];
        let mut a = rig[synth[c]].parent;
        while a.is_some_and(|a| a != target) {
            a = rig[a.unwrap()].parent;
        }
        assert_eq!(a, Some(target), "{} under {}", JOINT_NAMES[c], JOINT_NAMES[PARENTS[c] as usize]);
    }
    // Some rig joints are not in the canonical skeleton, so folding is exercised.
    for extra in ["Root", "Spine_03", "ForearmTwist_L", "ForearmTwist_R"] {
        assert!(!map.iter().any(|m| m.1 == extra));
    }
}

#[test]
fn zero_pose_is_an_a_pose_of_an_adult() {
    for (s, upper, fore) in [(1.0, "UpperArm_L", "Forearm_L"), (-1.0, "UpperArm_R", "Forearm_R")] {
        let d = sub(position(fore), position(upper));
        let below = (-d[1]).atan2(d[0].hypot(d[2])).to_degrees();
        assert!(below > 45.0, "{upper}: {below} degrees below horizontal");
        assert!((below - ARM_DROP_DEG).abs() < 1e-9);
        assert!(d[0] * s > 0.0, "{upper} points out to its own side");
    }
    // Left is +X, feet on the ground, head top at 1.75 m, facing +Z (toes ahead of ankles).
    assert!(position("Thigh_L")[0] > 0.0 && position("Hand_L")[0] > 0.0 && position("Hand_R")[0] < 0.0);
    assert!(position("Toe_L")[1].abs() < 1e-9);
    assert!(position("Toe_L")[2] > position("Foot_L")[2] + 10.0);
    let head_top = add(position("Head"), rig()[HEAD].end_site.unwrap());
    assert!((head_top[1] - 175.0).abs() < 1e-9);
    assert!((position("UpperArm_L")[1] - 143.5).abs() < 1e-9);
}

#[test]
fn a_horizontal_arm_is_seventy_degrees_from_zero() {
    for side in Side::BOTH {
        let q = shoulder(side, 0.0, 90.0, 0.0);
        let zxy = q.to_euler(JOINT_ORDER).map(f64::to_degrees);
        assert!((zxy[0] - side.s() * 70.0).abs() < 1e-9 && zxy[1].abs() < 1e-9 && zxy[2].abs() < 1e-9);
        let rig = rig();
        let mut pose = [Quat::IDENTITY; N_JOINTS];
        pose[UPPER_ARM[side.i()]] = q;
        let (_, pos) = forward(&rig, &pose, [0.0; 3]);
        let d = sub(pos[FOREARM[side.i()]], pos[UPPER_ARM[side.i()]]);
        assert!(d[1].abs() < 1e-9 && d[2].abs() < 1e-9 && d[0] * side.s() > 0.0);
        // A neutral (hanging) arm points straight down.
        pose[UPPER_ARM[side.i()]] = shoulder(side, 0.0, 0.0, 0.0);
        let (_, pos) = forward(&rig, &pose, [0.0; 3]);
        let d = sub(pos[FOREARM[side.i()]], pos[UPPER_ARM[side.i()]]);
        assert!(d[0].abs() < 1e-9 && d[2].abs() < 1e-9 && d[1] < 0.0);
    }
}

#[test]
fn hinges_bend_the_right_way() {
    let rig = rig();
    for clip in generate(2, 2, 4.0, DEFAULT_FPS) {
        for (rots, _) in decoded_frames(&clip.bvh) {
            for side in Side::BOTH {
                // The shank never swings forward of the thigh line; the forearm never behind the arm.
                let shank = rots[CALF[side.i()]].rotate(rig[FOOT[side.i()]].offset);
                assert!(shank[2] < 1.0, "{}: knee hyperextends {shank:?}", clip.name);
                let fix = a_pose_fix(side);
                let forearm = (fix * rots[FOREARM[side.i()]] * fix.conj()).rotate([0.0, -1.0, 0.0]);
                assert!(forearm[2] > -0.02, "{}: elbow hyperextends {forearm:?}", clip.name);
            }
        }
    }
}

#[test]
fn generation_is_deterministic_and_seeded() {
    let a = generate(7, 2, 2.0, DEFAULT_FPS);
    assert_eq!(a, generate(7, 2, 2.0, DEFAULT_FPS));
    let b = generate(8, 2, 2.0, DEFAULT_FPS);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.name, y.name);
        assert_ne!(x.bvh, y.bvh, "{}", x.name);
    }
    // Clips do not depend on how many are asked for.
    let more = generate(7, 3, 2.0, DEFAULT_FPS);
    for clip in &a {
        assert!(more.contains(clip), "{}", clip.name);
    }
}

#[test]
fn bvh_layout_is_consistent() {
    for fps in [DEFAULT_FPS, 60.0, 120.0] {
        for clip in generate(1, 1, 2.5, fps) {
            let p = parse(&clip.bvh);
            assert!(clip.bvh.starts_with("HIERARCHY\nROOT Root\n"));
            assert_eq!(p.joints.len(), N_JOINTS);
            assert_eq!(p.joints[0].1.join(" "), "Xposition Yposition Zposition Yrotation Xrotation Zrotation");
            assert!(p.joints[1..].iter().all(|j| j.1.join(" ") == "Zrotation Xrotation Yrotation"));
            let channels: usize = p.joints.iter().map(|j| j.1.len()).sum();
            assert_eq!(channels, 6 + 3 * (N_JOINTS - 1));
            assert_eq!(p.frames_declared, p.rows.len());
            assert_eq!(p.rows.len(), (2.5 * fps).round() as usize);
            assert!(p.rows.iter().all(|r| r.len() == channels));
            assert_eq!(p.frame_time_line, format!("Frame Time: {:.7}", 1.0 / fps));
            assert_eq!(clip.bvh.matches("End Site").count(), 5);
            assert_eq!(clip.bvh.matches('{').count(), clip.bvh.matches('}').count());
        }
    }
    assert!(generate(0, 1, 1.0, DEFAULT_FPS)[0].bvh.contains("Frame Time: 0.0333333\n"));
}

#[test]
fn motion_is_smooth_at_thirty_fps() {
    for seed in 0..4 {
        for clip in generate(seed, 2, 4.0, DEFAULT_FPS) {
            let frames = decoded_frames(&clip.bvh);
            let p = parse(&clip.bvh);
            for w in frames.windows(2) {
                for (j, (a, b)) in w[0].0.iter().zip(&w[1].0).enumerate() {
                    let deg = a.angle_to(*b).to_degrees();
                    assert!(deg < 25.0, "{} {}: {deg} degrees in one frame", clip.name, p.joints[j].0);
                }
                let step = norm(sub(w[1].1, w[0].1));
                assert!(step < 5.0, "{}: root step {step} cm", clip.name);
            }
            // Channel curves are continuous too (no +/-180 wraps or Euler branch flips).
            for r in p.rows.windows(2) {
                let jump = r[0].iter().zip(&r[1]).skip(3).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                assert!(jump < 45.0, "{}: channel jumps {jump} degrees", clip.name);
            }
        }
    }
}

#[test]
fn feet_stay_on_the_ground_and_standing_feet_stay_put() {
    let rig = rig();
    for clip in generate(3, 2, 4.0, DEFAULT_FPS) {
        let mut first_ankles: Option<[Vec3; 2]> = None;
        for (rots, root) in decoded_frames(&clip.bvh) {
            let (rot, pos) = forward(&rig, &as_pose(&rots), root);
            let lowest = Side::BOTH
                .iter()
                .flat_map(|s| [add(pos[FOOT[s.i()]], rot[FOOT[s.i()]].rotate(HEEL))[1], pos[TOE[s.i()]][1]])
                .fold(f64::INFINITY, f64::min);
            assert!(lowest > -0.5, "{}: foot {lowest} cm below ground", clip.name);
            if clip.kind == SyntheticKind::Walk {
                continue;
            }
            let ankles = [pos[FOOT[0]], pos[FOOT[1]]];
            let first = *first_ankles.get_or_insert(ankles);
            for k in 0..2 {
                let slide = sub(ankles[k], first[k]);
                assert!(slide[0].hypot(slide[2]) < 1.0, "{}: foot slides {slide:?}", clip.name);
                assert!(ankles[k][1] < 10.0, "{}: a standing foot lifts", clip.name);
            }
        }
    }
}

#[test]
fn walks_go_forward_and_squats_go_down() {
    for seed in 0..4 {
        for clip in generate(seed, 3, 4.0, DEFAULT_FPS) {
            let frames = decoded_frames(&clip.bvh);
            match clip.kind {
                SyntheticKind::Walk => {
                    // Progress along the root's own facing, summed frame by frame (turns allowed).
                    let forward: f64 = frames
                        .windows(2)
                        .map(|w| {
                            let facing = w[0].0[ROOT].rotate([0.0, 0.0, 1.0]);
                            dot(sub(w[1].1, w[0].1), [facing[0], 0.0, facing[2]])
                        })
                        .sum();
                    assert!(forward > 50.0, "{}: {forward} cm forward in 4 s", clip.name);
                }
                SyntheticKind::Squat => {
                    let y: Vec<f64> = frames.iter().map(|f| f.1[1]).collect();
                    let drop =
                        y.iter().cloned().fold(f64::MIN, f64::max) - y.iter().cloned().fold(f64::MAX, f64::min);
                    assert!(drop >= 20.0, "{}: root goes down only {drop} cm", clip.name);
                }
                _ => {}
            }
        }
    }
}

#[test]
fn other_frame_rates_sample_the_same_motion() {
    let base = generate(4, 1, 2.0, DEFAULT_FPS);
    for (fps, k) in [(60.0, 2), (120.0, 4)] {
        for (a, b) in base.iter().zip(generate(4, 1, 2.0, fps)) {
            assert_eq!(a.text, b.text);
            let (fa, fb) = (decoded_frames(&a.bvh), decoded_frames(&b.bvh));
            for (t, x) in fa.iter().enumerate() {
                let y = &fb[t * k];
                assert!(norm(sub(x.1, y.1)) < 1e-3, "{} root at frame {t}", a.name);
                for (q, r) in x.0.iter().zip(&y.0) {
                    assert!(q.angle_to(*r).to_degrees() < 1e-3, "{} frame {t}", a.name);
                }
            }
        }
    }
}

#[test]
fn texts_names_and_kinds() {
    let clips = generate(0, 3, 2.0, DEFAULT_FPS);
    assert_eq!(clips.len(), 12);
    for kind in SyntheticKind::ALL {
        assert_eq!(clips.iter().filter(|c| c.kind == kind).count(), 3, "{kind:?}");
    }
    for clip in &clips {
        assert!(clip.text.starts_with("synthetic: ") && clip.text.contains("synthetic"));
        assert!(!clip.text.contains('\t') && !clip.text.contains('\n'));
        assert!(clip.name.starts_with(&format!("synthetic_{}_", clip.kind.name())));
    }
    assert_eq!(clips[3].name, "synthetic_reach_000");
    assert_eq!(clips[2].name, "synthetic_walk_002");
}

#[test]
fn euler_branches_are_the_same_rotation() {
    let q = Quat::from_axis_angle([0.4, -1.1, 0.7]);
    for order in [ROOT_ORDER, JOINT_ORDER] {
        let e = q.to_euler(order);
        let other = euler_near(q, order, Some([e[0] + PI, PI - e[1], e[2] + PI + TAU]));
        assert!((other[1] - (PI - e[1])).abs() < 1e-9, "took the other branch");
        assert!(Quat::from_euler(order, other).angle_to(q) < 1e-9);
    }
}

#[test]
fn dataset_files_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let paths = write_dataset(dir.path(), 5, 2, 1.0, DEFAULT_FPS).unwrap();
    let clips = generate(5, 2, 1.0, DEFAULT_FPS);
    assert_eq!(paths.len(), clips.len());
    for (path, clip) in paths.iter().zip(&clips) {
        assert_eq!(path.file_name().unwrap().to_str().unwrap(), format!("{}.bvh", clip.name));
        assert_eq!(fs::read_to_string(path).unwrap(), clip.bvh);
    }
    let tsv = fs::read_to_string(dir.path().join("texts.tsv")).unwrap();
    let expected: Vec<String> = clips.iter().map(|c| format!("{}\t{}", c.name, c.text)).collect();
    assert_eq!(tsv.lines().collect::<Vec<_>>(), expected);
    let leftovers = fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".tmp"));
    assert_eq!(leftovers.count(), 0);
}
