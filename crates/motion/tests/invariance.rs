//! Invariances of the 63-D pose: a rigid motion of the whole source world, a change of a joint's
//! Euler channel order (same rotations) and a change of length units must leave `poses` unchanged.
//!
//! Run on the synthetic source (always) and on real mb31 and Bandai files from `../shared/data`
//! (skipped, with the reason printed, when that folder is absent).

mod common;

use std::path::Path;

use wbwam_motion::bvh::{self, Bvh, Channel};
use wbwam_motion::canonicalize::Canonicalizer;
use wbwam_motion::rig::{detect, RigProfile};
use wbwam_motion::rotation::{add, norm, scale, sub};
use wbwam_motion::skeleton::NUM_JOINTS;
use wbwam_motion::{Axis, CanonicalMotion, EulerOrder, Quat};

/// Largest rotation angle (rad) between the per-joint rotations of two motions' 63-D poses.
fn max_pose_diff(a: &CanonicalMotion, b: &CanonicalMotion) -> (f64, usize, usize) {
    assert_eq!(a.frames(), b.frames(), "frame counts differ");
    let mut worst = (0.0, 0, 0);
    for t in 0..a.frames() {
        for j in 0..NUM_JOINTS {
            let d = a.joint_quat(t, j).angle_to(b.joint_quat(t, j));
            if d > worst.0 {
                worst = (d, t, j);
            }
        }
    }
    worst
}

fn run(bvh: &Bvh, profile: &RigProfile) -> CanonicalMotion {
    Canonicalizer::new(bvh, profile.clone()).expect("canonicalizer").run(bvh)
}

fn rot_angles_deg(bvh: &Bvh, j: usize, frame: &[f32]) -> [f64; 3] {
    let joint = &bvh.joints[j];
    let mut a = [0.0; 3];
    let mut k = 0;
    for (c, ch) in joint.channels.iter().enumerate() {
        if let Channel::Rotation(_) = ch {
            a[k] = frame[joint.channel_start + c] as f64;
            k += 1;
        }
    }
    a
}

/// The world rotation used for (a): 37 degrees about an oblique axis.
fn world_rotation() -> Quat {
    let axis = [0.3, 0.8, -0.52];
    let n = norm(axis);
    Quat::from_axis_angle(scale(axis, 37f64.to_radians() / n))
}

/// Rewrite the root's channels so its global transform becomes `W * root` (+ `t`, source units).
fn transform_world(bvh: &Bvh, w: Quat, t: [f64; 3]) -> Bvh {
    let mut out = bvh.clone();
    let root = out.joints.iter().position(|j| j.parent.is_none()).expect("a root");
    let joint = bvh.joints[root].clone();
    let order = joint.rotation_order.expect("root has rotation channels");
    let has_pos = joint.position_channels.iter().filter(|c| c.is_some()).count();
    assert!(has_pos == 0 || has_pos == 3, "root with partial position channels is not handled");
    if has_pos == 0 {
        out.joints[root].offset = add(w.rotate(joint.offset), t);
    }
    for f in 0..bvh.frames() {
        let frame = bvh.frame(f);
        let r = bvh.local_rotation(root, frame);
        let p = bvh.local_translation(root, frame);
        let new_r = w * r;
        let e = new_r.to_euler(order);
        let new_p = add(w.rotate(p), t);
        let row = &mut out.values[f * bvh.channels..(f + 1) * bvh.channels];
        let mut k = 0;
        for (c, ch) in joint.channels.iter().enumerate() {
            let slot = &mut row[joint.channel_start + c];
            match ch {
                Channel::Rotation(_) => {
                    *slot = e[k].to_degrees() as f32;
                    k += 1;
                }
                Channel::Position(a) if has_pos == 3 => *slot = new_p[a.index()] as f32,
                Channel::Position(_) => {}
            }
        }
    }
    out
}

/// Reverse the Euler order of every second joint (and the root), moving position channels after
/// the rotations in reversed axis order, with the same rotations; round-trip through BVH text.
fn change_euler_orders(bvh: &Bvh) -> Bvh {
    let mut out = bvh.clone();
    let mut changed = 0;
    for j in 0..bvh.joints.len() {
        let joint = &bvh.joints[j];
        let Some(order) = joint.rotation_order else { continue };
        if j % 2 == 1 && joint.parent.is_some() {
            continue;
        }
        let new_order = EulerOrder::new([order.0[2], order.0[1], order.0[0]]).expect("reversed order is valid");
        let pos_axes: Vec<Axis> =
            joint.channels.iter().filter_map(|c| if let Channel::Position(a) = c { Some(*a) } else { None }).collect();
        let mut chans: Vec<Channel> = new_order.0.iter().map(|a| Channel::Rotation(*a)).collect();
        chans.extend(pos_axes.iter().rev().map(|a| Channel::Position(*a)));
        assert_eq!(chans.len(), joint.channels.len());
        let mut pos_idx = [None; 3];
        for (c, ch) in chans.iter().enumerate() {
            if let Channel::Position(a) = ch {
                pos_idx[a.index()] = Some(c);
            }
        }
        for f in 0..bvh.frames() {
            let frame = bvh.frame(f);
            let deg = rot_angles_deg(bvh, j, frame);
            let q = Quat::from_euler(order, deg.map(f64::to_radians));
            let e = q.to_euler(new_order);
            // Old position values by axis.
            let mut pos = [0f32; 3];
            for (c, ch) in joint.channels.iter().enumerate() {
                if let Channel::Position(a) = ch {
                    pos[a.index()] = frame[joint.channel_start + c];
                }
            }
            let row = &mut out.values[f * bvh.channels..(f + 1) * bvh.channels];
            for (c, ch) in chans.iter().enumerate() {
                row[joint.channel_start + c] = match ch {
                    Channel::Rotation(_) => e[c].to_degrees() as f32,
                    Channel::Position(a) => pos[a.index()],
                };
            }
        }
        let jm = &mut out.joints[j];
        jm.channels = chans;
        jm.rotation_order = Some(new_order);
        jm.position_channels = pos_idx;
        changed += 1;
    }
    assert!(changed > 0);
    let text = bvh::write(&out);
    let parsed = Bvh::parse(&text, Path::new("reordered.bvh")).expect("rewritten BVH parses");
    for j in 0..parsed.joints.len() {
        assert_eq!(parsed.joints[j].channels, out.joints[j].channels, "channels of {}", parsed.joints[j].name);
        assert_eq!(parsed.joints[j].rotation_order, out.joints[j].rotation_order);
        assert_eq!(parsed.joints[j].position_channels, out.joints[j].position_channels);
    }
    parsed
}

/// Scale every OFFSET, End Site and position channel by `k`.
fn scale_units(bvh: &Bvh, k: f64) -> Bvh {
    let mut out = bvh.clone();
    for (j, joint) in bvh.joints.iter().enumerate() {
        out.joints[j].offset = scale(joint.offset, k);
        out.joints[j].end_site = joint.end_site.map(|e| scale(e, k));
        for f in 0..bvh.frames() {
            for (c, ch) in joint.channels.iter().enumerate() {
                if let Channel::Position(_) = ch {
                    let i = f * bvh.channels + joint.channel_start + c;
                    out.values[i] = (bvh.values[i] as f64 * k) as f32;
                }
            }
        }
    }
    out
}

const TOL: f64 = 1e-3;

fn check_all(label: &str, bvh: &Bvh, profile: &RigProfile) {
    let base = run(bvh, profile);
    assert!(base.frames() > 10, "{label}: too few frames");

    // (a) rigid motion of the whole world.
    let w = world_rotation();
    let t = [1.2, -0.4, 3.0];
    let moved = transform_world(bvh, w, t);
    let m = run(&moved, profile);
    let (d, f, j) = max_pose_diff(&base, &m);
    println!("{label}: world transform: max pose diff {d:.2e} rad (frame {f}, joint {j})");
    assert!(d < TOL, "{label}: world transform changed the 63-D pose by {d} rad at frame {f}, joint {j}");
    let mut root_err: f64 = 0.0;
    let mut trans_err: f64 = 0.0;
    let conv = Canonicalizer::new(bvh, profile.clone()).unwrap();
    for k in 0..base.frames() {
        root_err = root_err.max((w * base.root_quat(k)).angle_to(m.root_quat(k)));
        let expect = add(w.rotate(base.root_trans(k)), scale(t, conv.units_to_m));
        trans_err = trans_err.max(norm(sub(expect, m.root_trans(k))));
    }
    println!("{label}: world transform: root orient err {root_err:.2e} rad, trans err {trans_err:.2e} m");
    assert!(root_err < TOL, "{label}: root_orient is not W * old ({root_err} rad)");
    assert!(trans_err < 1e-3, "{label}: trans is not W * old + t ({trans_err} m)");

    // (b) Euler channel orders.
    let reordered = change_euler_orders(bvh);
    let m = run(&reordered, profile);
    let (d, f, j) = max_pose_diff(&base, &m);
    println!("{label}: euler order: max pose diff {d:.2e} rad (frame {f}, joint {j})");
    assert!(d < TOL, "{label}: Euler order change altered the 63-D pose by {d} rad at frame {f}, joint {j}");
    let mut root_err: f64 = 0.0;
    for k in 0..base.frames() {
        root_err = root_err.max(base.root_quat(k).angle_to(m.root_quat(k)));
    }
    assert!(root_err < TOL, "{label}: Euler order change altered root_orient by {root_err} rad");

    // (c) units.
    let k = 2.54;
    let scaled = scale_units(bvh, k);
    let mut p2 = profile.clone();
    p2.units_to_m = Some(conv.units_to_m / k);
    let m = run(&scaled, &p2);
    let (d, f, j) = max_pose_diff(&base, &m);
    let mut trans_err: f64 = 0.0;
    for i in 0..base.frames() {
        trans_err = trans_err.max(norm(sub(base.root_trans(i), m.root_trans(i))));
    }
    println!("{label}: units x{k}: max pose diff {d:.2e} rad (frame {f}, joint {j}), trans err {trans_err:.2e} m");
    assert!(d < TOL, "{label}: unit change altered the 63-D pose by {d} rad at frame {f}, joint {j}");
    assert!(trans_err < 1e-4, "{label}: unit change altered trans by {trans_err} m");
}

#[test]
fn synthetic_invariances() {
    let clips = wbwam_motion::synthetic::generate(0, 1, 2.0, 30.0);
    assert!(!clips.is_empty());
    let profile = RigProfile::by_name(wbwam_motion::synthetic::SYNTH_RIG).expect("synth profile");
    for clip in &clips {
        let bvh = Bvh::parse(&clip.bvh, Path::new(&clip.name)).expect("synthetic BVH parses");
        check_all(&clip.name, &bvh, &profile);
    }
}

fn real(rel: &str, expected_rig: &str) {
    let Some(root) = common::shared_data() else { return };
    let bvh = Bvh::read(&root.join(rel)).expect("read");
    let profile = detect(&bvh).expect("detect");
    assert_eq!(profile.name, expected_rig);
    check_all(rel, &bvh, &profile);
}

#[test]
fn mb31_invariances() {
    real("cmu/mb31/07_01.bvh.gz", "cmu-mb31");
}

#[test]
fn bandai_invariances() {
    real("bandai/dataset-1/data/dataset-1_walk_normal_001.bvh.gz", "bandai22");
}
