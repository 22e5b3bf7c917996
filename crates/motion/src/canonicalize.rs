//! Rest-pose-aware conversion of a BVH motion onto the canonical skeleton.
//!
//! For every mapped canonical joint `c` with source joint `s(c)` we build the source joint's frame in
//! the canonical T-pose, `G_T[c]` (source local axes -> canonical world axes), once per file from the
//! hierarchy. Per frame, with `G_s(t)` the source joint's global rotation,
//!
//! ```text
//! W_c(t) = C * G_s(t) * G_T[c]^-1        canonical global rotation (C turns a Z-up world to Y-up)
//! Q_c(t) = W_parent(c)(t)^-1 * W_c(t)    canonical local rotation, the 63-D value
//! ```
//!
//! In the T-pose `W = I`, so `W_c` applied to a canonical segment direction `d_c` gives
//! `C G_s(t) G_T^-1 d_c = C G_s(t) v_c`, the source segment in the world: segment directions are
//! preserved exactly for segments without intermediate rotating joints, whatever the source's rest
//! pose, and twist about a segment is the source joint frame's own twist. `G_T[c]` is chosen so its
//! bone axis maps onto the canonical segment:
//! - pelvis: from two axes, the source pelvis joint's own up axis and left (right hip -> left hip).
//!   The up axis is the profile's `[frames]` entry for the pelvis joint (rigs whose zero pose is not
//!   upright), else the source world's up axis in the zero pose (the spine's direction there when
//!   that pose is not upright, see `upright_or_spine`). It is not the pelvis -> spine
//!   vector, because where a rig puts its lowest spine joint varies by rig: LAFAN1's `Spine` sits
//!   20.7 degrees behind its `Hips` axis, cc's `CC_Base_Waist` 10 degrees ahead, mb31's `LowerBack`
//!   on the hips; taking up from it tilted the canonical pelvis (and the root orientation) by that
//!   much. So the pelvis -> spine1 segment is the one segment whose direction follows the source
//!   pelvis frame instead of the source lumbar offset;
//! - spine1-3, neck, head: the bone and the body's left axis at the shoulders (collars, or the
//!   shoulders when the collars coincide);
//! - limbs: the profile's `[frames]` table when the rig gives one (rigs whose bones run along a local
//!   axis, so the zero pose is far from a T-pose), then the minimal swing that aligns the bone
//!   exactly; otherwise the minimal swing from the zero pose, whose frames BVH makes world-aligned;
//! - joints that end the canonical tree (head, wrists, toes) without a table entry keep their zero-pose
//!   relation to the parent joint, i.e. a straight joint.
//!
//! A zero pose that does not stand upright in a Y-up world facing +Z (a Z-up world, a zero pose
//! lying on its back, one facing -Z) is first turned onto the standing T-pose by one rotation `R0`
//! (the profile's `zero_pose`, else the Z-up -> Y-up turn when the world is Z-up); the minimal swings
//! above then start from the turned bone, `G_T = swing(R0 v, d) * R0`, and the pelvis up axis is
//! `R0^-1 Y`. The swing alone would twist every limb whose bone the turn moves about itself (a
//! T-pose arm along X in a Z-up file keeps its direction under the turn, but its frame turns 90
//! degrees about it). The torso frames (two axes) do not depend on `R0`.
//!
//! Source joints between two mapped joints fold into the lower mapped joint through `G_s`. A canonical
//! joint the source lacks gets the identity local rotation, so its segment continues its parent's
//! direction (the chain stays straight there).
//!
//! Leading non-motion frames (an inserted T-pose, all-zero or frozen frames after it, the ramp out of
//! the T-pose some converters add) are detected per file and dropped; see [`leading_non_motion`].

use crate::bvh::{apply_euler, Bvh};
pub use crate::motion::CanonicalFrame;
use crate::motion::{resample_frames, CanonicalMotion, FramePair, CANONICAL_FPS};
use crate::rig::{RigError, RigProfile};
use crate::rotation::{add, cross, dot, norm, normalized, scale, sub, Axis, Quat, Vec3};
use crate::skeleton::{rest_offsets, segment_child, JOINT_NAMES, NUM_SKELETON_JOINTS, PARENTS};

/// Where the unit scale came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnitsSource {
    /// The rig profile states it.
    Profile,
    /// Inferred from the skeleton's height against a 1.70 m adult, snapped to a common unit.
    Inferred,
}

/// A prepared converter for one file's hierarchy.
#[derive(Clone, Debug)]
pub struct Canonicalizer {
    /// The profile used.
    pub profile: RigProfile,
    /// Meters per source unit.
    pub units_to_m: f64,
    /// How `units_to_m` was found.
    pub units_source: UnitsSource,
    map: [Option<usize>; NUM_SKELETON_JOINTS],
    rest_inv: [Quat; NUM_SKELETON_JOINTS],
    world: Quat,
    /// Source joints whose global rotation is needed (mapped joints and their ancestors), in file
    /// order so parents come first.
    chain: Vec<ChainJoint>,
    /// Source joints from the root down to the pelvis, whose positions give the root translation.
    root_chain: Vec<usize>,
}

/// A source joint in [`Canonicalizer`]'s per-frame chain, its channels resolved once per file so the
/// per-frame loop neither walks channel lists nor skips unneeded joints.
#[derive(Clone, Debug)]
struct ChainJoint {
    joint: usize,
    parent: Option<usize>,
    rotation: Option<[(usize, Axis); 3]>,
}

/// The result of converting a whole file.
#[derive(Clone, Debug)]
pub struct Canonicalized {
    /// The motion at 30 fps (or the requested rate), leading non-motion frames removed.
    pub motion: CanonicalMotion,
    /// Source frames dropped at the start, and why.
    pub dropped: Vec<(usize, LeadingReason)>,
    /// Meters per source unit and where it came from.
    pub units: (f64, UnitsSource),
    /// The rig profile used.
    pub rig: String,
}

/// Why a leading frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LeadingReason {
    /// Every channel is exactly zero.
    AllZero,
    /// Arms straight out and legs straight down.
    TPose,
    /// Identical to the next frame, after a T-pose.
    Frozen,
    /// A joint turns faster than the ramp threshold, after a T-pose.
    Ramp,
}

impl std::fmt::Display for LeadingReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LeadingReason::AllZero => "all-zero",
            LeadingReason::TPose => "T-pose",
            LeadingReason::Frozen => "frozen",
            LeadingReason::Ramp => "ramp",
        })
    }
}

/// Common length units, meters each, for snapping an inferred scale.
const KNOWN_UNITS: [f64; 5] = [1.0, 0.01, 0.001, 0.0254, 0.056444];

impl Canonicalizer {
    /// Prepare the conversion of `bvh` with `profile`.
    pub fn new(bvh: &Bvh, profile: RigProfile) -> Result<Canonicalizer, RigError> {
        profile.validate(bvh)?;
        let mut map = [None; NUM_SKELETON_JOINTS];
        for (c, name) in profile.joints.iter().enumerate() {
            map[c] = name.as_ref().and_then(|n| bvh.joint(n));
        }
        let p0 = bvh.zero_pose_positions();
        let canon = rest_positions();
        let invalid = |message: String| RigError::Invalid { rig: profile.name.clone(), message };

        // The nearest mapped canonical joint along the segment chain below c.
        let mapped_below = |c: usize| -> Option<usize> {
            let mut k = segment_child(c)?;
            loop {
                if map[k].is_some() {
                    return Some(k);
                }
                k = segment_child(k)?;
            }
        };
        let src_vec = |a: usize, b: usize| sub(p0[map[b].unwrap_or(0)], p0[map[a].unwrap_or(0)]);
        let left_of = |l: usize, r: usize| -> Option<Vec3> {
            let v = sub(p0[map[l]?], p0[map[r]?]);
            (norm(v) > 1e-6).then_some(v)
        };
        let upper_left = left_of(13, 14).or_else(|| left_of(16, 17));
        // Pelvis to the highest mapped torso joint (head, neck, spine3, spine2, spine1), zero pose.
        let spine_of_pelvis = || {
            [15usize, 12, 9, 6, 3].iter().find_map(|&c| map[c].map(|_| src_vec(0, c)).filter(|v| norm(*v) > 1e-6))
        };

        // The zero pose's turn onto the standing T-pose (module doc); `None` keeps the plain swings
        // of a Y-up zero pose that stands facing +Z, exactly as before the turn existed.
        let turn = match (profile.zero_pose, profile.up) {
            (Some(m), _) => Some(Quat::from_matrix(m)),
            (None, Axis::Z) => Some(crate::skeleton::Z_UP_TO_Y_UP),
            (None, _) => None,
        };
        let swing = |v: Vec3, d: Vec3| match turn {
            Some(r) => Quat::from_two_vectors(r.rotate(v), d) * r,
            None => Quat::from_two_vectors(v, d),
        };
        let mut rest = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
        let torso = [0usize, 3, 6, 9, 12, 15];
        for c in 0..NUM_SKELETON_JOINTS {
            let Some(s) = map[c] else { continue };
            let below = mapped_below(c);
            let bone = below.map(|b| (src_vec(c, b), sub(canon[b], canon[c])));
            let table = profile.frames.get(&bvh.joints[s].name).copied();
            rest[c] = if c == 0 {
                // The pelvis's table, else a stated zero-pose turn, says where up is in the zero pose.
                let up = match table.or(profile.zero_pose) {
                    Some(m) => Quat::from_matrix(m).conj().rotate([0.0, 1.0, 0.0]),
                    None => upright_or_spine(profile.up.unit(), spine_of_pelvis()),
                };
                let left = left_of(1, 2).ok_or_else(|| invalid("both hips must be mapped and apart".into()))?;
                if norm(cross(up, left)) < 0.5 * norm(left) {
                    return Err(invalid(format!(
                        "the pelvis up axis {up:?} runs within 30 degrees of the hip line; give the pelvis joint {:?} a [frames] entry",
                        bvh.joints[s].name
                    )));
                }
                Quat::from_frames(up, left, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
            } else if let Some(m) = table {
                let g = Quat::from_matrix(m);
                match bone {
                    Some((v, d)) => Quat::from_two_vectors(g.rotate(v), d) * g,
                    None => g,
                }
            } else if torso.contains(&c) {
                let (v, d) = match bone {
                    Some(b) => b,
                    None => match own_tip(bvh, s) {
                        Some(tip) => (tip, [0.0, 1.0, 0.0]),
                        None => {
                            rest[c] = rest[PARENTS[c] as usize];
                            continue;
                        }
                    },
                };
                match upper_left {
                    Some(left) => Quat::from_frames(v, left, d, [1.0, 0.0, 0.0]),
                    None => swing(v, d),
                }
            } else {
                match bone {
                    Some((v, d)) => swing(v, d),
                    None => rest[PARENTS[c] as usize],
                }
            };
        }
        let mut rest_inv = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
        for c in 0..NUM_SKELETON_JOINTS {
            rest_inv[c] = rest[c].conj();
        }

        let mut needed = vec![false; bvh.joints.len()];
        for s in map.iter().flatten() {
            let mut k = Some(*s);
            while let Some(j) = k {
                if needed[j] {
                    break;
                }
                needed[j] = true;
                k = bvh.joints[j].parent;
            }
        }
        let chain = (0..bvh.joints.len())
            .filter(|&j| needed[j])
            .map(|j| ChainJoint { joint: j, parent: bvh.joints[j].parent, rotation: bvh.joints[j].rotation_channels() })
            .collect();
        let pelvis = map[0].ok_or_else(|| invalid("the pelvis is not mapped".into()))?;
        let mut root_chain = vec![pelvis];
        while let Some(p) = bvh.joints[*root_chain.last().unwrap_or(&pelvis)].parent {
            root_chain.push(p);
        }
        root_chain.reverse();

        let (units_to_m, units_source) = match profile.units_to_m {
            Some(u) => (u, UnitsSource::Profile),
            None => (infer_units(bvh, &map, &p0), UnitsSource::Inferred),
        };
        let world = match profile.up {
            Axis::Z => crate::skeleton::Z_UP_TO_Y_UP,
            _ => Quat::IDENTITY,
        };
        Ok(Canonicalizer { profile, units_to_m, units_source, map, rest_inv, world, chain, root_chain })
    }

    /// Source joint index mapped to each canonical joint.
    pub fn mapping(&self) -> &[Option<usize>; NUM_SKELETON_JOINTS] {
        &self.map
    }

    /// Convert one frame of channel values. `global` is scratch space of the hierarchy's size.
    pub fn frame(&self, bvh: &Bvh, values: &[f32], global: &mut [Quat]) -> CanonicalFrame {
        for c in &self.chain {
            let parent = match c.parent {
                Some(p) => global[p],
                None => self.world,
            };
            global[c.joint] = c.rotation.map_or(parent, |r| apply_euler(parent, values, &r));
        }
        let mut trans = [0.0; 3];
        for (k, &j) in self.root_chain.iter().enumerate() {
            let t = bvh.local_translation(j, values);
            trans = if k == 0 { self.world.rotate(t) } else { add(trans, global[self.root_chain[k - 1]].rotate(t)) };
        }
        let mut world = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
        let mut local = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
        for c in 0..NUM_SKELETON_JOINTS {
            let parent = PARENTS[c];
            world[c] = match self.map[c] {
                Some(s) => global[s] * self.rest_inv[c],
                None if parent >= 0 => world[parent as usize],
                None => Quat::IDENTITY,
            };
            local[c] = if parent < 0 { world[c] } else { world[parent as usize].conj() * world[c] };
        }
        CanonicalFrame { local, trans: scale(trans, self.units_to_m) }
    }

    /// Convert every frame at the source's own rate.
    pub fn run(&self, bvh: &Bvh) -> CanonicalMotion {
        let mut global = vec![Quat::IDENTITY; bvh.joints.len()];
        let mut out = CanonicalMotion::with_capacity(bvh.fps(), bvh.frames());
        for t in 0..bvh.frames() {
            out.push_frame(&self.frame(bvh, bvh.frame(t), &mut global));
        }
        out
    }

    /// The file's frames from source frame `first` on, converted on demand: frame `t` of the pair
    /// is source frame `first + t`.
    fn frames<'a>(&'a self, bvh: &'a Bvh, first: usize) -> FramePair<impl FnMut(usize) -> CanonicalFrame + 'a> {
        let mut global = vec![Quat::IDENTITY; bvh.joints.len()];
        FramePair::new(move |t| self.frame(bvh, bvh.frame(first + t), &mut global))
    }
}

/// World positions of the canonical rest (T-pose) joints.
pub fn rest_positions() -> [Vec3; NUM_SKELETON_JOINTS] {
    let o = rest_offsets();
    let mut p = [[0.0; 3]; NUM_SKELETON_JOINTS];
    for j in 0..NUM_SKELETON_JOINTS {
        p[j] = if PARENTS[j] < 0 { o[j] } else { add(p[PARENTS[j] as usize], o[j]) };
    }
    p
}

/// The pelvis up axis of a rig without a `[frames]` entry for its pelvis: the world's up axis when
/// the zero pose stands upright (the spine within 45 degrees of it), else the spine's direction
/// (a zero pose lying down or a stick), the best estimate that pose offers.
fn upright_or_spine(world_up: Vec3, spine: Option<Vec3>) -> Vec3 {
    match spine.and_then(normalized) {
        Some(v) if dot(v, world_up) < std::f64::consts::FRAC_1_SQRT_2 => v,
        _ => world_up,
    }
}

/// The offset of a joint's End Site, if it has a non-zero one. Other children (eyes, jaw, facial
/// bones) do not tell where the segment points.
fn own_tip(bvh: &Bvh, s: usize) -> Option<Vec3> {
    bvh.joints[s].end_site.filter(|v| norm(*v) > 1e-9)
}

/// Meters per unit from the head-to-ankle path length against the canonical 1.70 m adult, snapped to
/// a common unit when within 35 % of one.
fn infer_units(bvh: &Bvh, map: &[Option<usize>; NUM_SKELETON_JOINTS], p0: &[Vec3]) -> f64 {
    let path_len = |a: usize, b: usize| -> f64 {
        // Sum of segment lengths from source joint a up to the root and down to b (pose-independent).
        let chain = |mut j: usize| {
            let mut v = vec![j];
            while let Some(p) = bvh.joints[j].parent {
                v.push(p);
                j = p;
            }
            v
        };
        let (ca, cb) = (chain(a), chain(b));
        let common = ca.iter().find(|j| cb.contains(j)).copied().unwrap_or(0);
        let len = |c: &[usize]| c.iter().take_while(|&&j| j != common).map(|&j| norm(bvh.joints[j].offset)).sum::<f64>();
        len(&ca) + len(&cb)
    };
    let canon = rest_positions();
    let canon_len = norm(sub(canon[15], canon[12])) + norm(sub(canon[12], canon[0])) + norm(sub(canon[0], canon[1]))
        + norm(sub(canon[1], canon[4]))
        + norm(sub(canon[4], canon[7]));
    let src_len = match (map[15].or(map[12]), map[7].or(map[4])) {
        (Some(h), Some(a)) => path_len(h, a),
        _ => {
            let ys: Vec<f64> = p0.iter().map(|p| p[1]).collect();
            ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min)
        }
    };
    if src_len.is_nan() || src_len <= 0.0 {
        return 1.0;
    }
    let raw = canon_len / src_len;
    KNOWN_UNITS
        .iter()
        .copied()
        .min_by(|a, b| (a / raw).ln().abs().total_cmp(&(b / raw).ln().abs()))
        .filter(|u| (u / raw).ln().abs() < 0.35f64.ln_1p())
        .unwrap_or(raw)
}

/// Thresholds for leading-frame detection.
#[derive(Clone, Copy, Debug)]
pub struct LeadingThresholds {
    /// Max angle (deg) of arm and leg segments from the T-pose directions to count as a T-pose.
    pub tpose_deg: f64,
    /// Joint speed (deg per 30 fps frame) above which a frame right after a T-pose is ramp.
    pub ramp_deg_per_frame: f64,
    /// At most this many seconds are dropped.
    pub max_seconds: f64,
}

impl Default for LeadingThresholds {
    fn default() -> Self {
        LeadingThresholds { tpose_deg: 25.0, ramp_deg_per_frame: 40.0, max_seconds: 1.0 }
    }
}

/// Detect leading non-motion frames of a file at its source rate, reading canonical frames from
/// `frames`. Frames are dropped while they are all-zero or a T-pose; once such a frame was seen,
/// also while frozen (equal to the next frame) or ramping (a joint turning faster than the ramp
/// threshold towards the next frame).
pub fn leading_non_motion<F: FnMut(usize) -> CanonicalFrame>(
    bvh: &Bvh,
    frames: &mut FramePair<F>,
    th: &LeadingThresholds,
) -> Vec<(usize, LeadingReason)> {
    let n = bvh.frames();
    let max = ((th.max_seconds * bvh.fps()) as usize).min(n.saturating_sub(1));
    let per_30 = bvh.fps() / CANONICAL_FPS;
    let mut out = Vec::new();
    let mut seen = false;
    for t in 0..max {
        let (f0, f1) = frames.get(t, t + 1);
        let step = || max_step_deg(f0.local[1..].iter().copied().zip(f1.local[1..].iter().copied()));
        let reason = if bvh.frame(t).iter().all(|v| *v == 0.0) {
            Some(LeadingReason::AllZero)
        } else if is_tpose(f0, th.tpose_deg) {
            Some(LeadingReason::TPose)
        } else if seen && bvh.frame(t) == bvh.frame(t + 1) {
            Some(LeadingReason::Frozen)
        } else if seen && step() * per_30 > th.ramp_deg_per_frame {
            Some(LeadingReason::Ramp)
        } else {
            None
        };
        match reason {
            Some(r) => {
                seen = true;
                out.push((t, r));
            }
            None => break,
        }
    }
    out
}

/// Largest joint rotation (degrees) between frames `t` and `t + 1`, over the 21 joints.
pub fn max_joint_step_deg(m: &CanonicalMotion, t: usize) -> f64 {
    let q = |t| (0..crate::skeleton::NUM_JOINTS).map(move |j| m.joint_quat(t, j));
    max_step_deg(q(t).zip(q(t + 1)))
}

/// Largest geodesic angle (degrees) between the rotations of each pair.
fn max_step_deg(pairs: impl Iterator<Item = (Quat, Quat)>) -> f64 {
    pairs.map(|(a, b)| a.angle_to(b)).fold(0.0, f64::max).to_degrees()
}

/// Whether a frame's arms are straight out and legs straight down, within `tol_deg`, whatever the
/// root orientation.
fn is_tpose(f: &CanonicalFrame, tol_deg: f64) -> bool {
    let mut local = f.local;
    local[0] = Quat::IDENTITY;
    let (_, p) = crate::motion::forward_kinematics(&local, [0.0; 3]);
    let segs: [(usize, usize, Vec3); 8] = [
        (16, 18, [1.0, 0.0, 0.0]),
        (18, 20, [1.0, 0.0, 0.0]),
        (17, 19, [-1.0, 0.0, 0.0]),
        (19, 21, [-1.0, 0.0, 0.0]),
        (1, 4, [0.0, -1.0, 0.0]),
        (4, 7, [0.0, -1.0, 0.0]),
        (2, 5, [0.0, -1.0, 0.0]),
        (5, 8, [0.0, -1.0, 0.0]),
    ];
    let cos_tol = tol_deg.to_radians().cos();
    segs.iter().all(|(a, b, d)| normalized(sub(p[*b], p[*a])).is_some_and(|v| dot(v, *d) > cos_tol))
}

/// Convert a parsed BVH with a profile: canonicalize, drop leading non-motion frames, resample.
///
/// Frames stay rotations from conversion through resampling and become axis-angle once, at the
/// output rate: source frames that resampling steps over are never converted, and no frame takes the
/// axis-angle -> quaternion -> axis-angle round trip (which would also round it to f32 twice).
pub fn canonicalize_bvh(bvh: &Bvh, profile: RigProfile, fps: f64) -> Result<Canonicalized, RigError> {
    let conv = Canonicalizer::new(bvh, profile)?;
    let dropped = leading_non_motion(bvh, &mut conv.frames(bvh, 0), &LeadingThresholds::default());
    let start = dropped.len();
    let motion = resample_frames(&mut conv.frames(bvh, start), bvh.frames() - start, bvh.fps(), fps);
    Ok(Canonicalized { motion, dropped, units: (conv.units_to_m, conv.units_source), rig: conv.profile.name.clone() })
}

/// Human-readable mapping table (canonical joint -> source joint) for reports.
pub fn mapping_table(conv: &Canonicalizer, bvh: &Bvh) -> Vec<(&'static str, String)> {
    JOINT_NAMES
        .iter()
        .enumerate()
        .map(|(c, n)| (*n, conv.map[c].map_or_else(|| "(missing: identity)".to_string(), |s| bvh.joints[s].name.clone())))
        .collect()
}
