//! One real file of every rig in `../shared/data`: detection, segment directions against the
//! source skeleton, joint frames against the source joints' frames, and leading non-motion frame
//! dropping.
//!
//! Segment directions are compared in the world frame: every rig here is Y-up, so the canonical
//! world (root_orient, trans) is the source world, and comparing world directions is comparing
//! directions relative to the pelvis once the pelvis orientations agree.

mod common;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::{canonicalize_bvh, Canonicalizer, LeadingReason};
use wbwam_motion::rig::detect;
use wbwam_motion::rotation::{dot, normalized, sub, Quat, Vec3};
use wbwam_motion::skeleton::{segment_child, JOINT_NAMES, NUM_SKELETON_JOINTS};
use wbwam_motion::Axis;

const RIGS: [(&str, &str); 7] = [
    ("cmu/mb31/07_01", "cmu-mb31"),
    ("cmu/daz/07_01", "cmu-daz43"),
    ("cmu/cc/07_05", "cmu-cc-hiproot"),
    ("cmu/cc/02_01", "cmu-cc-boneroot"),
    ("cmu/max31/131_01", "cmu-max31"),
    ("bandai/dataset-1/data/dataset-1_walk_normal_001", "bandai22"),
    ("humanoid/lafan1_human_bvh/walk4_subject1", "lafan1"),
];

/// Limb segments (canonical joint c whose segment is c -> segment_child(c)): hips (thighs),
/// knees (shins), shoulders (upper arms), elbows (forearms), both sides.
const LIMBS: [usize; 8] = [1, 2, 4, 5, 16, 17, 18, 19];
/// Limb bound, degrees: a limb segment has no folded source joint that bends it.
const LIMB_BOUND_DEG: f64 = 0.5;
/// The pelvis -> spine1 segment follows the source pelvis joint's up axis (see `canonicalize`), not
/// the source's lumbar offset: it is checked against that axis within the limb bound, and its angle
/// to the source's own pelvis -> spine vector is printed (the rig's lumbar offset: 20.67 deg in
/// LAFAN1, 10.0 deg in cc, 2.0 deg in daz, 0 elsewhere).
const PELVIS: usize = 0;
/// Bound for every other segment (spine chain, neck, collars, ankle->foot),
/// degrees. Looser because such a segment can fold an extra source joint between its two mapped
/// joints, whose own rotation bends the source chain where the canonical segment stays straight.
/// Measured (every 10th frame, one file per rig): every non-limb segment is exact (< 1e-3 deg)
/// except cc's spine3 -> neck, which folds `CC_Base_NeckTwist01` between `CC_Base_Spine02`
/// (spine3) and `CC_Base_NeckTwist02` (neck): 2.57 deg on cmu/cc/07_05 (hiproot), 1.63 deg on
/// cmu/cc/02_01 (boneroot). mb31/max31 map spine3 = `Neck` (zero offset) and neck = `Neck1`, so
/// their neck segments fold nothing and are exact; the cc limb twist bones
/// (`ThighTwist`, `CalfTwist`, ...) sit along the bone and turn about it, so limbs stay exact.
/// Bound: about twice the worst measured value.
const OTHER_BOUND_DEG: f64 = 5.0;

/// The nearest mapped canonical joint down the segment chain of c (as canonicalize does).
fn mapped_below(map: &[Option<usize>; NUM_SKELETON_JOINTS], c: usize) -> Option<usize> {
    let mut k = segment_child(c)?;
    loop {
        if map[k].is_some() {
            return Some(k);
        }
        k = segment_child(k)?;
    }
}

#[test]
fn segment_directions_every_rig() {
    let Some(root) = common::shared_data() else { return };
    let mut failures = Vec::new();
    let mut worst_other: f64 = 0.0;
    println!("{:<50} {:>16} -> {:<16} {:>9}", "file", "segment", "", "max deg");
    for (rel, rig) in RIGS {
        let bvh = Bvh::read(&root.join(format!("{rel}.bvh.gz"))).expect("read");
        let profile = detect(&bvh).expect("detect");
        assert_eq!(profile.name, rig, "{rel}: detected {} instead of {rig}", profile.name);
        assert_eq!(profile.up, Axis::Y, "{rel}: this test assumes a Y-up rig");
        let pelvis_up = {
            let name = profile.joints[PELVIS].as_deref().expect("pelvis mapped");
            match profile.frames.get(name) {
                Some(m) => Quat::from_matrix(*m).conj().rotate([0.0, 1.0, 0.0]),
                None => profile.up.unit(),
            }
        };
        let conv = Canonicalizer::new(&bvh, profile).expect("canonicalizer");
        let map = *conv.mapping();
        let m = conv.run(&bvh);
        assert_eq!(m.frames(), bvh.frames());
        for c in 0..NUM_SKELETON_JOINTS {
            let Some(sc) = map[c] else { continue };
            let Some(k) = mapped_below(&map, c) else { continue };
            let sk = map[k].unwrap();
            let angle = |a: Vec3, b: Vec3| dot(a, b).clamp(-1.0, 1.0).acos().to_degrees();
            let (mut worst, mut lumbar): (f64, f64) = (0.0, 0.0);
            for t in (0..bvh.frames()).step_by(10) {
                let (sg, sp) = bvh.world(t);
                let cp = m.joint_positions(t);
                let Some(a) = normalized(sub(cp[k], cp[c])) else { continue };
                let source = normalized(sub(sp[sk], sp[sc]));
                if c == PELVIS {
                    worst = worst.max(angle(a, sg[sc].rotate(pelvis_up)));
                    lumbar = lumbar.max(source.map_or(0.0, |b| angle(a, b)));
                } else if let Some(b) = source {
                    worst = worst.max(angle(a, b));
                }
            }
            if c == PELVIS {
                println!("{rel:<50} {:>16} -> {:<16} {worst:>9.4}  (against the pelvis up axis; {lumbar:.2} from the source lumbar offset)", JOINT_NAMES[c], JOINT_NAMES[k]);
                if worst > LIMB_BOUND_DEG {
                    failures.push(format!("{rel}: pelvis up {worst:.3} deg > {LIMB_BOUND_DEG}"));
                }
                continue;
            }
            let limb = LIMBS.contains(&c);
            println!(
                "{:<50} {:>16} -> {:<16} {:>9.4}{}",
                rel,
                JOINT_NAMES[c],
                JOINT_NAMES[k],
                worst,
                if limb { "  (limb)" } else { "" }
            );
            if limb {
                if worst > LIMB_BOUND_DEG {
                    failures.push(format!("{rel}: limb {}->{} {worst:.3} deg > {LIMB_BOUND_DEG}", JOINT_NAMES[c], JOINT_NAMES[k]));
                }
            } else {
                worst_other = worst_other.max(worst);
                if worst > OTHER_BOUND_DEG {
                    failures.push(format!("{rel}: {}->{} {worst:.3} deg > {OTHER_BOUND_DEG}", JOINT_NAMES[c], JOINT_NAMES[k]));
                }
            }
        }
    }
    println!("limb bound {LIMB_BOUND_DEG} deg; other-segment bound {OTHER_BOUND_DEG} deg (worst measured {worst_other:.3} deg)");
    assert!(failures.is_empty(), "segment directions off:\n{}", failures.join("\n"));
}

/// Bound on how far a mapped joint's canonical world rotation strays from the source joint's world
/// rotation times a per-file constant, degrees. `canonicalize` makes it exact (`W_c = C G_s G_T^-1`);
/// what is left is the 63-D's f32 axis-angles multiplied down the chain: measured at most 1e-5
/// degrees on every rig (wrists and elbows, the deepest joints).
const FRAME_BOUND_DEG: f64 = 1e-3;

/// The retargeting path relies on this: GMR's configs target joint orientations, and the canonical
/// path's are the source's up to a constant per joint (which the config's rotation offsets absorb).
#[test]
fn joint_frames_follow_the_source_every_rig() {
    let Some(root) = common::shared_data() else { return };
    let mut failures = Vec::new();
    for (rel, _) in RIGS {
        let bvh = Bvh::read(&root.join(format!("{rel}.bvh.gz"))).expect("read");
        let conv = Canonicalizer::new(&bvh, detect(&bvh).expect("detect")).expect("canonicalizer");
        let map = *conv.mapping();
        let m = conv.run(&bvh);
        let world = |t: usize| {
            let mut local = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
            local[0] = m.root_quat(t);
            for (j, l) in local.iter_mut().enumerate().skip(1) {
                *l = m.joint_quat(t, j - 1);
            }
            wbwam_motion::motion::forward_kinematics(&local, m.root_trans(t)).0
        };
        let (w0, (g0, _)) = (world(0), bvh.world(0));
        let mut worst: f64 = 0.0;
        let mut worst_joint = "";
        for t in (0..bvh.frames()).step_by(7) {
            let (w, (g, _)) = (world(t), bvh.world(t));
            for c in 0..NUM_SKELETON_JOINTS {
                let Some(s) = map[c] else { continue };
                // The constant offset at frame 0 against the one at frame t. BVH rotations come from
                // f32 half-angle sines (`apply_euler`), so their norms drift by up to 1e-6 down a
                // chain; normalize before taking the angle, which 2 acos(w) would otherwise inflate.
                let d = ((w0[c].conj() * g0[s]).conj() * (w[c].conj() * g[s])).normalize();
                let angle = 2.0 * d.w.abs().min(1.0).acos().to_degrees();
                if angle > worst {
                    (worst, worst_joint) = (angle, JOINT_NAMES[c]);
                }
            }
        }
        println!("{rel:<50} worst {worst:.5} deg ({worst_joint})");
        if worst > FRAME_BOUND_DEG {
            failures.push(format!("{rel}: {worst_joint} strays {worst:.4} deg from its source frame"));
        }
    }
    assert!(failures.is_empty(), "joint frames off:\n{}", failures.join("\n"));
}

#[test]
fn leading_frames_are_dropped_per_rig() {
    let Some(root) = common::shared_data() else { return };
    // (file, check on the dropped list)
    type Check = fn(&[(usize, LeadingReason)]) -> bool;
    let cases: [(&str, &str, Check); 7] = [
        ("cmu/mb31/07_12", "exactly 2 (T-pose, all-zero)", |d| {
            d.len() == 2 && d[0].1 == LeadingReason::TPose && d[1].1 == LeadingReason::AllZero
        }),
        ("cmu/mb31/09_10", "at least 5", |d| d.len() >= 5),
        ("cmu/daz/07_01", "1 T-pose then 2..=4 ramp", |d| {
            (3..=5).contains(&d.len()) && d[0].1 == LeadingReason::TPose && d[1..].iter().all(|(_, r)| *r == LeadingReason::Ramp)
        }),
        ("bandai/dataset-1/data/dataset-1_walk_normal_001", "none", |d| d.is_empty()),
        ("humanoid/lafan1_human_bvh/walk4_subject1", "the held T-pose up to the 1 s cap: 30", |d| {
            d.len() == 30 && d.iter().all(|(_, r)| *r == LeadingReason::TPose)
        }),
        ("cmu/cc/02_01", "none", |d| d.is_empty()),
        ("cmu/cc/07_05", "exactly 1", |d| d.len() == 1),
    ];
    let mut failures = Vec::new();
    for (rel, want, check) in cases {
        let bvh = Bvh::read(&root.join(format!("{rel}.bvh.gz"))).expect("read");
        let profile = detect(&bvh).expect("detect");
        let c = canonicalize_bvh(&bvh, profile, 30.0).expect("canonicalize");
        let reasons: Vec<String> = c.dropped.iter().map(|(t, r)| format!("{t}:{r}")).collect();
        let step = if c.motion.frames() > 1 {
            wbwam_motion::rotation::norm(sub(c.motion.root_trans(1), c.motion.root_trans(0)))
        } else {
            0.0
        };
        println!("{rel}: dropped {} [{}], first root step {step:.4} m (want {want})", c.dropped.len(), reasons.join(", "));
        if !check(&c.dropped) {
            failures.push(format!("{rel}: dropped [{}], want {want}", reasons.join(", ")));
        }
        if !(step < 0.5) {
            failures.push(format!("{rel}: first root step {step} m after dropping"));
        }
    }
    assert!(failures.is_empty(), "leading frames:\n{}", failures.join("\n"));
}
