//! Mapping a rig from its skeleton alone, for files whose joint names no rule knows (`j0`, `j1`, ...).
//!
//! The reading is made in the zero pose, or in the first frame when the zero pose does not stand
//! like a T- or A-pose (a stick zero pose whose bones all run along one local axis), or else in the
//! first of 64 frames sampled over the clip that stands (a first frame mid-stride, its foot
//! pointing down). [`crate::orientation`] then reads the world's up and the rest frames:
//!
//! 1. **Five chains.** Leaf branches (a childless joint up to the nearest joint with two or more
//!    children) are pruned, shortest first, until five chain ends remain: fingers, toe tips, eyes,
//!    jaws, IK bones go before the feet, the hands and the head; helper bones (a leaf branch
//!    along a sibling's bone, shorter than it: twist and share bones) go first. Where those five do
//!    not read as a body (a short head pruned before a heel bone or a twist bone of its length),
//!    the other sets of five among the eight longest-lasting ends are tried, longest first; the
//!    first that reads wins.
//! 2. **Pelvis and trunk.** The pelvis is the joint where the five meet. One of its branches carries
//!    three of the ends (the trunk); the other two ends are the legs. The trunk rises from the pelvis
//!    to the chest, the joint where its three ends meet; of those three, the one whose end lies
//!    within 40 degrees of the trunk's direction is the head, the two that branch sideways (60 degrees
//!    or more: T-pose, A-pose, arms down) are the arms. The pose stands when both legs descend (their
//!    ends within 40 degrees of straight down from the pelvis) and the left-right pairs match in
//!    length (within 25 %).
//! 3. **Nodes.** Along each chain, joints at one place (zero offsets, e.g. CMU's `LHipJoint` on the
//!    hips) form one node. A limb node that stays in line with its bone in every pose (within 1
//!    degree, over the zero pose and up to 64 frames of a clip that bends its limbs elsewhere) is a
//!    twist bone and folds into the segment it sits on; the chain's first and last nodes never fold.
//! 4. **Joints.** A canonical joint that swings a segment takes the node's deepest joint (its
//!    rotation moves the segment; the others fold in through the global rotation); one that ends the
//!    canonical tree (wrist, toe, head) takes the node's first. Legs: thigh and shin are the two
//!    adjacent segments of greatest length, so the hip starts the first, the knee the second, the
//!    ankle ends it and the next node, if any, is the toe. Arms: a collar exists when
//!    the first segment is the shorter of the first two (collar, then upper arm), else the chain
//!    starts with the upper arm; elbow and wrist follow. Trunk: spine3 is the chest node, spine1 the
//!    first node above the pelvis, spine2 the middle of those between; above the chest the neck is
//!    the first node and the head the first that branches (eyes, jaw) or else the last that starts
//!    a segment before the chain turns down (a lone jaw). A chain's last joint starts one when it
//!    turns in the clip, as LAFAN1's `Head` does, unlike an end marker such as Mixamo's
//!    `HeadTop_End`.
//! 5. **Sides.** The feet point forward: left = up x forward, with up the trunk's direction (canonical
//!    Y up, +Z forward, +X left). The left hip and shoulder lie on that side.
//!
//! Every ambiguity is an error naming the joints; nothing is guessed.

use crate::bvh::Bvh;
use crate::rig::RigProfile;
use crate::rotation::{cross, dot, norm, normalized, scale, sub, Axis, Quat, Vec3};
use crate::skeleton::NUM_SKELETON_JOINTS;

/// Chain ends a body has: two feet, two hands, the head.
const BODY_ENDS: usize = 5;
/// Longest-lasting chain ends among which sets of five are tried.
const CANDIDATE_ENDS: usize = 8;
/// A leaf branch within this angle of a sibling's bone, and shorter, is a helper bone, degrees.
const HELPER_DEG: f64 = 5.0;
/// Largest angle of the head's end from the trunk's direction, degrees.
const HEAD_MAX_DEG: f64 = 40.0;
/// Smallest angle of an arm's end from the trunk's direction, degrees (90 for a T-pose).
const ARM_MIN_DEG: f64 = 60.0;
/// Largest angle of a leg's end from straight down below the pelvis, degrees (a walking stride in a
/// first frame included).
const LEG_MAX_DEG: f64 = 40.0;
/// Largest length ratio of a left-right pair.
const PAIR_RATIO: f64 = 1.25;
/// A node is in line with its bone below this bend, degrees, in every pose (twist bones).
const IN_LINE_DEG: f64 = 1.0;
/// A limb bends somewhere by at least this much before any of its nodes is judged in line, degrees.
const LIMB_MOVES_DEG: f64 = 5.0;
/// Frames of the clip sampled for the in-line test.
const SAMPLED_FRAMES: usize = 64;
/// A joint turns in the clip when its rotation changes by more than this, degrees.
const TURNS_DEG: f64 = 0.5;
/// The collar and the upper arm must differ in length by this ratio for the reading to tell them.
const COLLAR_RATIO: f64 = 1.1;
/// A foot points forward when its horizontal part is at least this fraction of it.
const FOOT_FORWARD: f64 = 0.3;
/// Two feet point the same way within this angle, degrees.
const FEET_AGREE_DEG: f64 = 60.0;
/// A left-right pair is side by side when its separation along the left axis is at least this
/// fraction of the whole separation.
const SIDE_BY_SIDE: f64 = 0.3;

/// The pose the skeleton was read in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadPose {
    /// All rotations zero, offsets only (BVH's rest pose).
    ZeroPose,
    /// A frame of the clip: the first that stands (the first frame, unless it is mid-stride with a
    /// foot pointing down, or otherwise not standing).
    Frame(usize),
}

impl std::fmt::Display for ReadPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadPose::ZeroPose => f.write_str("the zero pose"),
            ReadPose::Frame(0) => f.write_str("the first frame"),
            ReadPose::Frame(t) => write!(f, "frame {t}, the first of the clip that stands"),
        }
    }
}

/// Why the skeleton alone does not give a mapping.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// Fewer chain ends than a body has.
    #[error("the skeleton has {} chain ends ({}), a body five (two feet, two hands and the head)", ends.len(), ends.join(", "))]
    TooFewEnds {
        /// The ends found.
        ends: Vec<String>,
    },
    /// The five longest chains do not split into legs and a trunk.
    #[error("the five longest chains end at {} and meet at `{pelvis}`, which does not split them into two legs and a trunk carrying two arms and a head", ends.join(", "))]
    NoBodySplit {
        /// Where they meet.
        pelvis: String,
        /// The five chain ends.
        ends: Vec<String>,
    },
    /// Neither the zero pose nor any sampled frame reads as a standing body.
    #[error("neither the zero pose nor any of {frames} frames of the clip stands like a T- or A-pose (zero pose: {zero_pose}; first frame: {first_frame})")]
    NotStanding {
        /// What the zero pose lacks (boxed, as the other: faults carry names and are rare).
        zero_pose: Box<PoseFault>,
        /// What the first frame lacks.
        first_frame: Box<PoseFault>,
        /// Frames tried.
        frames: usize,
    },
}

/// What keeps one pose from reading as a standing body, naming the joints.
#[derive(Clone, Debug, thiserror::Error)]
pub enum PoseFault {
    /// The chest sits on the pelvis.
    #[error("the trunk from `{pelvis}` to `{chest}` has no length")]
    NoTrunk {
        /// The pelvis joint.
        pelvis: String,
        /// The chest joint.
        chest: String,
    },
    /// None of the trunk's three ends continues it upward, or more than one might.
    #[error("no one of {} continues the trunk upward as a head does while the other two branch sideways (their ends lie {:.0}, {:.0} and {:.0} degrees from the trunk's direction)", ends.iter().map(|e| format!("`{e}`")).collect::<Vec<_>>().join(", "), deg[0], deg[1], deg[2])]
    NoHead {
        /// The trunk's three chain ends.
        ends: [String; 3],
        /// Their angles from the trunk's direction.
        deg: [f64; 3],
    },
    /// A leg does not hang below the pelvis.
    #[error("the leg ending at `{end}` does not descend from `{pelvis}` ({deg:.0} degrees from straight down)")]
    LegNotDown {
        /// The leg's chain end.
        end: String,
        /// The pelvis joint.
        pelvis: String,
        /// Its angle from straight down.
        deg: f64,
    },
    /// A left-right pair differs in length.
    #[error("the {limbs} ending at `{a}` and `{b}` differ in length ({la:.3} and {lb:.3} file units), so they are no left-right pair")]
    Unpaired {
        /// "legs" or "arms".
        limbs: &'static str,
        /// One chain end.
        a: String,
        /// The other.
        b: String,
        /// Length of the first chain.
        la: f64,
        /// Length of the second.
        lb: f64,
    },
    /// The two arms leave the trunk at different joints.
    #[error("the arms leave the trunk at different joints (`{a}` and `{b}`)")]
    ArmsApart {
        /// Where one arm leaves.
        a: String,
        /// Where the other leaves.
        b: String,
    },
    /// A limb chain has too few segments to hold the joints it must.
    #[error("the {limb} chain {} has too few segments", joints.join(" > "))]
    ShortChain {
        /// Which limb.
        limb: &'static str,
        /// Its joints.
        joints: Vec<String>,
    },
    /// Collar and upper arm have the same length.
    #[error("cannot tell the collar from the upper arm: `{a}` > `{b}` and `{b}` > `{c}` are within {:.0} % in length", (COLLAR_RATIO - 1.0) * 100.0)]
    CollarOrUpperArm {
        /// The chain's first node.
        a: String,
        /// Its second.
        b: String,
        /// Its third (or its end).
        c: String,
    },
    /// The feet do not give a facing direction.
    #[error("cannot tell the facing direction: the feet below `{a}` and `{b}` do not point forward together")]
    NoFacing {
        /// One ankle.
        a: String,
        /// The other.
        b: String,
    },
    /// A pair is not side by side across the facing direction.
    #[error("cannot tell left from right: `{a}` and `{b}` are not side by side across the facing direction")]
    NoSides {
        /// One joint of the pair.
        a: String,
        /// The other.
        b: String,
    },
    /// The file has no frames to read.
    #[error("the file has no frames")]
    NoFrames,
}

/// The mapping read from the skeleton.
#[derive(Clone, Debug, PartialEq)]
pub struct SkeletonReading {
    /// The pose it was read in.
    pub pose: ReadPose,
    /// Source joint index for each canonical joint (index 0 = pelvis).
    pub joints: [Option<usize>; NUM_SKELETON_JOINTS],
    /// Limb joints folded as twist bones (in line with their bone in every pose).
    pub folded: Vec<usize>,
}

impl SkeletonReading {
    /// The reading as a profile named `skeleton` (Y up; [`crate::orientation`] reads the rest).
    pub fn profile(&self, bvh: &Bvh) -> RigProfile {
        RigProfile {
            name: "skeleton".into(),
            units_to_m: None,
            up: Axis::Y,
            zero_pose: None,
            joints: self.joints.map(|j| j.map(|s| bvh.joints[s].name.clone())),
            frames: Default::default(),
            root: None,
        }
    }

    /// What the reading did, for the user.
    pub fn notes(&self, bvh: &Bvh) -> Vec<String> {
        let mut notes = Vec::new();
        // Only the folds that enter the conversion: joints below the last mapped one (finger
        // segments in line) are ignored anyway.
        let above_mapped = |j: usize| {
            self.joints.iter().flatten().any(|&m| {
                let mut k = bvh.joints[m].parent;
                while let Some(p) = k {
                    if p == j {
                        return true;
                    }
                    k = bvh.joints[p].parent;
                }
                false
            })
        };
        let folded: Vec<usize> = self.folded.iter().copied().filter(|&j| above_mapped(j)).collect();
        if !folded.is_empty() {
            let names: Vec<&str> = folded.iter().map(|&j| bvh.joints[j].name.as_str()).collect();
            notes.push(format!("twist joints folded into their segment (in line with their bone in every frame): {}", names.join(", ")));
        }
        notes
    }
}

/// Map `bvh` from its skeleton alone (module doc), or say why not.
pub fn read_skeleton(bvh: &Bvh) -> Result<SkeletonReading, GeometryError> {
    let frames: Vec<usize> = sampled_frames(bvh.frames()).collect();
    let mut poses = vec![Pose::zero(bvh)];
    poses.extend(frames.iter().map(|&t| Pose::frame(bvh, t)));
    let tree = Tree::new(bvh, &frames);
    // The five longest chains first; where they do not read as a body (a heel bone outlasting a
    // short head, an IK chain), other fives among the eight longest, longest first.
    let mut first_err = None;
    for ends in tree.candidate_ends()? {
        match Body::new(&tree, ends).and_then(|body| body.read_any(&poses, &frames)) {
            Ok(reading) => return Ok(reading),
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    Err(first_err.unwrap_or(GeometryError::TooFewEnds { ends: vec![] }))
}

/// Frame indices sampled evenly over a clip of `n` frames, the first included.
fn sampled_frames(n: usize) -> impl Iterator<Item = usize> {
    let k = n.min(SAMPLED_FRAMES);
    (0..k).map(move |i| if k > 1 { i * (n - 1) / (k - 1) } else { 0 })
}

/// Joint positions and global rotations in one pose, source units and world.
#[derive(Clone, Debug)]
struct Pose {
    pos: Vec<Vec3>,
    rot: Vec<Quat>,
}

impl Pose {
    fn zero(bvh: &Bvh) -> Pose {
        Pose { pos: bvh.zero_pose_positions(), rot: vec![Quat::IDENTITY; bvh.joints.len()] }
    }
    fn frame(bvh: &Bvh, t: usize) -> Pose {
        let (rot, pos) = bvh.world(t);
        Pose { pos, rot }
    }
}

/// A chain from the joint it hangs from down to a chain end, its joints grouped into nodes.
#[derive(Clone, Debug)]
struct Chain {
    /// The joint the chain hangs from (pelvis or chest).
    attach: usize,
    /// Groups of consecutive joints at one place, top first.
    nodes: Vec<Vec<usize>>,
}

impl Chain {
    /// Every joint of the chain, top first.
    fn joints(&self) -> impl Iterator<Item = usize> + '_ {
        self.nodes.iter().flatten().copied()
    }
    /// A node's deepest joint: the one whose rotation swings the segment leaving the node.
    fn deepest(&self, k: usize) -> usize {
        self.nodes[k][self.nodes[k].len() - 1]
    }
    /// A node's first joint: the one that ends the segment arriving at the node.
    fn first(&self, k: usize) -> usize {
        self.nodes[k][0]
    }
}

/// Pose-independent facts of the hierarchy, shared by every reading.
struct Tree<'a> {
    bvh: &'a Bvh,
    kids: Vec<Vec<usize>>,
    /// Offsets shorter than this are zero (joints at one place).
    eps: f64,
    /// Joints whose rotation changes over the clip: a leaf joint without a bone of its own (LAFAN1's
    /// `Head`, whose End Site is zero) is still a joint when it turns, unlike an end marker
    /// (Mixamo's `HeadTop_End`).
    turns: Vec<bool>,
}

impl<'a> Tree<'a> {
    fn new(bvh: &'a Bvh, frames: &[usize]) -> Tree<'a> {
        let n = bvh.joints.len();
        let mut kids = vec![Vec::new(); n];
        for (j, joint) in bvh.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                kids[p].push(j);
            }
        }
        let total: f64 = bvh.joints.iter().map(|j| norm(j.offset)).sum();
        let eps = 1e-5 * total.max(f64::MIN_POSITIVE);
        let turns = (0..n)
            .map(|j| {
                let first = frames.first().map(|&t| bvh.local_rotation(j, bvh.frame(t)));
                first.is_some_and(|q0| frames.iter().any(|&t| bvh.local_rotation(j, bvh.frame(t)).angle_to(q0) > TURNS_DEG.to_radians()))
            })
            .collect();
        Tree { bvh, kids, eps, turns }
    }

    /// Sets of five chain ends to read, best first (module doc, step 1): the five the pruning
    /// keeps, then the other fives among the eight it keeps longest, by how long they last.
    fn candidate_ends(&self) -> Result<Vec<[usize; BODY_ENDS]>, GeometryError> {
        let order = prune_order(self.bvh, &self.kids);
        if order.len() < BODY_ENDS {
            return Err(GeometryError::TooFewEnds { ends: order.iter().map(|&j| self.bvh.joints[j].name.clone()).collect() });
        }
        // `order` lists the ends longest-lasting first; rank 0 is the best.
        let best: Vec<usize> = order.iter().copied().take(CANDIDATE_ENDS).collect();
        let k = best.len();
        let mut sets: Vec<([usize; BODY_ENDS], usize)> = Vec::new();
        let mut pick = [0usize; BODY_ENDS];
        fn choose(k: usize, start: usize, depth: usize, pick: &mut [usize; BODY_ENDS], out: &mut Vec<([usize; BODY_ENDS], usize)>) {
            if depth == BODY_ENDS {
                out.push((*pick, pick.iter().sum()));
                return;
            }
            for i in start..k {
                pick[depth] = i;
                choose(k, i + 1, depth + 1, pick, out);
            }
        }
        choose(k, 0, 0, &mut pick, &mut sets);
        // Stable: equal rank sums keep the lexicographic order of their ranks.
        sets.sort_by_key(|(_, rank)| *rank);
        Ok(sets.into_iter().map(|(ranks, _)| ranks.map(|r| best[r])).collect())
    }
}

/// One reading's structure: five chain ends, the pelvis where they meet, the trunk's ends.
struct Body<'a> {
    bvh: &'a Bvh,
    kids: &'a [Vec<usize>],
    eps: f64,
    turns: &'a [bool],
    pelvis: usize,
    /// The trunk's three chain ends.
    trunk_ends: [usize; 3],
    /// The legs' two chain ends.
    leg_ends: [usize; 2],
    /// Where the trunk's three ends meet.
    chest: usize,
}

impl<'a> Body<'a> {
    fn new(tree: &'a Tree<'a>, ends: [usize; BODY_ENDS]) -> Result<Body<'a>, GeometryError> {
        let bvh = tree.bvh;
        let name = |j: usize| bvh.joints[j].name.clone();
        let pelvis = ends.iter().skip(1).fold(ends[0], |a, &b| lca(bvh, a, b));
        // Group the ends by the pelvis's child they hang from (every end lies below the pelvis).
        let branch_of = |mut j: usize| {
            while let Some(p) = bvh.joints[j].parent.filter(|&p| p != pelvis) {
                j = p;
            }
            j
        };
        let no_split = || GeometryError::NoBodySplit { pelvis: name(pelvis), ends: ends.iter().map(|&j| name(j)).collect() };
        let branches: Vec<usize> = ends.iter().map(|&e| branch_of(e)).collect();
        let trunk_branch = branches.iter().copied().find(|b| branches.iter().filter(|x| *x == b).count() == 3).ok_or_else(no_split)?;
        let trunk: Vec<usize> = ends.iter().zip(&branches).filter(|(_, b)| **b == trunk_branch).map(|(e, _)| *e).collect();
        let legs: Vec<usize> = ends.iter().zip(&branches).filter(|(_, b)| **b != trunk_branch).map(|(e, _)| *e).collect();
        let (&[t0, t1, t2], &[l0, l1]) = (trunk.as_slice(), legs.as_slice()) else { return Err(no_split()) };
        let chest = lca(bvh, lca(bvh, t0, t1), t2);
        Ok(Body { bvh, kids: &tree.kids, eps: tree.eps, turns: &tree.turns, pelvis, trunk_ends: [t0, t1, t2], leg_ends: [l0, l1], chest })
    }

    /// Read in the zero pose, else in the first sampled frame that stands.
    fn read_any(&self, poses: &[Pose], frames: &[usize]) -> Result<SkeletonReading, GeometryError> {
        let zero_fault = match self.read(&poses[0], poses) {
            Ok((joints, folded)) => return Ok(SkeletonReading { pose: ReadPose::ZeroPose, joints, folded }),
            Err(f) => f,
        };
        let mut first_fault = None;
        for (k, &t) in frames.iter().enumerate() {
            match self.read(&poses[k + 1], poses) {
                Ok((joints, folded)) => return Ok(SkeletonReading { pose: ReadPose::Frame(t), joints, folded }),
                Err(f) => {
                    first_fault.get_or_insert(f);
                }
            }
        }
        Err(GeometryError::NotStanding {
            zero_pose: Box::new(zero_fault),
            first_frame: Box::new(first_fault.unwrap_or(PoseFault::NoFrames)),
            frames: frames.len(),
        })
    }

    fn name(&self, j: usize) -> String {
        self.bvh.joints[j].name.clone()
    }

    /// The end point of a chain end: its End Site when it has a non-zero one, else the joint.
    fn end_point(&self, pose: &Pose, j: usize) -> Vec3 {
        match self.bvh.joints[j].end_site.filter(|e| norm(*e) > self.eps) {
            Some(e) => crate::rotation::add(pose.pos[j], pose.rot[j].rotate(e)),
            None => pose.pos[j],
        }
    }

    /// The chain from `attach`'s child down to `end`, joints at one place grouped.
    fn chain(&self, attach: usize, end: usize) -> Chain {
        let mut path = vec![end];
        while let Some(p) = self.bvh.joints[*path.last().unwrap_or(&end)].parent {
            if p == attach {
                break;
            }
            path.push(p);
        }
        path.reverse();
        let mut nodes: Vec<Vec<usize>> = Vec::new();
        for j in path {
            match nodes.last_mut() {
                Some(node) if norm(self.bvh.joints[j].offset) < self.eps => node.push(j),
                _ => nodes.push(vec![j]),
            }
        }
        Chain { attach, nodes }
    }

    /// The chain's points in `pose`: the attach joint, each node, the end's End Site if any.
    fn points(&self, chain: &Chain, end: usize, pose: &Pose) -> Vec<Vec3> {
        let mut p = vec![pose.pos[chain.attach]];
        p.extend(chain.nodes.iter().map(|n| pose.pos[n[0]]));
        let tip = self.end_point(pose, end);
        if norm(sub(tip, pose.pos[end])) > self.eps {
            p.push(tip);
        }
        p
    }

    /// Read the body in `pose`; `poses` (the zero pose and sampled frames) tell twist bones apart.
    fn read(&self, pose: &Pose, poses: &[Pose]) -> Result<Reading, PoseFault> {
        let (pelvis, chest) = (self.pelvis, self.chest);
        let up = normalized(sub(pose.pos[chest], pose.pos[pelvis]))
            .ok_or_else(|| PoseFault::NoTrunk { pelvis: self.name(pelvis), chest: self.name(chest) })?;
        let angle = |a: Vec3, b: Vec3| normalized(a).map_or(180.0, |a| dot(a, b).clamp(-1.0, 1.0).acos().to_degrees());

        // The head continues the trunk; the arms branch sideways.
        let deg = self.trunk_ends.map(|e| angle(sub(self.end_point(pose, e), pose.pos[chest]), up));
        let order = {
            let mut o = [0usize, 1, 2];
            o.sort_by(|&a, &b| deg[a].total_cmp(&deg[b]));
            o
        };
        if deg[order[0]] > HEAD_MAX_DEG || deg[order[1]] < ARM_MIN_DEG {
            return Err(PoseFault::NoHead { ends: self.trunk_ends.map(|e| self.name(e)), deg });
        }
        let head_end = self.trunk_ends[order[0]];
        let arm_ends = [self.trunk_ends[order[1]], self.trunk_ends[order[2]]];

        // The legs descend from the pelvis, below the trunk's length.
        let trunk_len = norm(sub(pose.pos[chest], pose.pos[pelvis]));
        for &l in &self.leg_ends {
            let v = sub(self.end_point(pose, l), pose.pos[pelvis]);
            let d = angle(v, scale(up, -1.0));
            if d > LEG_MAX_DEG || -dot(v, up) < 0.5 * trunk_len {
                return Err(PoseFault::LegNotDown { end: self.name(l), pelvis: self.name(pelvis), deg: d });
            }
        }

        // Left-right pairs match in length (pose-independent: the offsets along each chain).
        let chain_len = |from: usize, end: usize| {
            let mut len = self.bvh.joints[end].end_site.map_or(0.0, norm);
            let mut j = end;
            while j != from {
                len += norm(self.bvh.joints[j].offset);
                let Some(p) = self.bvh.joints[j].parent else { break };
                j = p;
            }
            len
        };
        for (limbs, from, [a, b]) in [("legs", pelvis, self.leg_ends), ("arms", chest, arm_ends)] {
            let (la, lb) = (chain_len(from, a), chain_len(from, b));
            if la.max(lb) > PAIR_RATIO * la.min(lb) {
                return Err(PoseFault::Unpaired { limbs, a: self.name(a), b: self.name(b), la, lb });
            }
        }

        // The arms leave the trunk at one node.
        let trunk = self.chain(pelvis, head_end);
        let attach = arm_ends.map(|a| lca(self.bvh, a, head_end));
        let node_of = |j: usize| trunk.nodes.iter().position(|n| n.contains(&j));
        let chest_node = match (node_of(attach[0]), node_of(attach[1])) {
            (Some(a), Some(b)) if a == b => a,
            _ => return Err(PoseFault::ArmsApart { a: self.name(attach[0]), b: self.name(attach[1]) }),
        };

        let mut joints: [Option<usize>; NUM_SKELETON_JOINTS] = [None; NUM_SKELETON_JOINTS];
        let mut folded = Vec::new();
        joints[0] = Some(pelvis);
        self.read_trunk(&trunk, head_end, chest_node, (pose, up), &mut joints)?;

        let legs = self.leg_ends.map(|l| self.chain(pelvis, l));
        let arms = [0, 1].map(|k| self.chain(attach[k], arm_ends[k]));
        let mut fold = |chain: &Chain, keep: &[bool]| {
            folded.extend(chain.nodes.iter().zip(keep).filter(|(_, k)| !**k).flat_map(|(n, _)| n.iter().copied()));
        };
        let mut leg = Vec::new();
        for (chain, &end) in legs.iter().zip(&self.leg_ends) {
            let keep = self.keep_nodes(chain, end, poses);
            fold(chain, &keep);
            leg.push(self.read_leg(chain, end, &keep)?);
        }
        let mut arm = Vec::new();
        for (chain, &end) in arms.iter().zip(&arm_ends) {
            let keep = self.keep_nodes(chain, end, poses);
            fold(chain, &keep);
            arm.push(self.read_arm(chain, end, &keep)?);
        }

        // Left and right: the feet point forward, left = up x forward.
        let no_facing = || PoseFault::NoFacing { a: self.name(leg[0].ankle), b: self.name(leg[1].ankle) };
        let mut feet = Vec::new();
        for (l, &end) in leg.iter().zip(&self.leg_ends) {
            let v = sub(self.end_point(pose, end), pose.pos[l.ankle]);
            let h = sub(v, scale(up, dot(v, up)));
            if norm(v) <= self.eps || norm(h) < FOOT_FORWARD * norm(v) {
                return Err(no_facing());
            }
            feet.push(normalized(h).ok_or_else(no_facing)?);
        }
        if angle(feet[0], feet[1]) > FEET_AGREE_DEG {
            return Err(no_facing());
        }
        let forward = normalized(crate::rotation::add(feet[0], feet[1])).ok_or_else(no_facing)?;
        let left = cross(up, forward);
        let first_is_left = |a: usize, b: usize| {
            let v = sub(pose.pos[a], pose.pos[b]);
            let d = dot(v, left);
            if d.abs() < SIDE_BY_SIDE * norm(v) {
                Err(PoseFault::NoSides { a: self.name(a), b: self.name(b) })
            } else {
                Ok(d > 0.0)
            }
        };
        // Legs by their hips, arms by their shoulders (the upper arm's start): both pairs stand
        // apart across the body in any standing pose.
        let (ll, rl) = if first_is_left(leg[0].hip, leg[1].hip)? { (0, 1) } else { (1, 0) };
        let (la, ra) = if first_is_left(arm[0].shoulder, arm[1].shoulder)? { (0, 1) } else { (1, 0) };
        for (side, l, a) in [(0usize, &leg[ll], &arm[la]), (1, &leg[rl], &arm[ra])] {
            joints[1 + side] = Some(l.hip);
            joints[4 + side] = Some(l.knee);
            joints[7 + side] = Some(l.ankle);
            joints[10 + side] = l.toe;
            joints[13 + side] = a.collar;
            joints[16 + side] = Some(a.shoulder);
            joints[18 + side] = Some(a.elbow);
            joints[20 + side] = a.wrist;
        }
        folded.sort_unstable();
        Ok((joints, folded))
    }

    /// Spine1-3, neck and head along the trunk chain (module doc, step 4).
    fn read_trunk(&self, trunk: &Chain, head_end: usize, chest_node: usize, (pose, up): (&Pose, Vec3), joints: &mut [Option<usize>; NUM_SKELETON_JOINTS]) -> Result<(), PoseFault> {
        joints[9] = Some(trunk.deepest(chest_node));
        // Nodes 0 .. chest_node lie between the pelvis and the chest.
        if chest_node >= 1 {
            joints[3] = Some(trunk.deepest(0));
        }
        if chest_node >= 2 {
            joints[6] = Some(trunk.deepest(((chest_node - 1) as f64 / 2.0).round() as usize));
        }
        // The neck and head rise: a segment turning down (a jaw, the only child of the head) ends
        // them.
        let n = (chest_node + 1..trunk.nodes.len())
            .find(|&k| dot(sub(pose.pos[trunk.first(k)], pose.pos[trunk.first(k - 1)]), up) < 0.0)
            .unwrap_or(trunk.nodes.len());
        let has_tip = n == trunk.nodes.len() && self.bvh.joints[head_end].end_site.is_some_and(|e| norm(e) > self.eps);
        // The node before a jaw starts a segment too (to the jaw): it is the head.
        let starts_segment = |k: usize| k + 1 < trunk.nodes.len() || has_tip || trunk.nodes[k].iter().any(|&j| self.turns[j]);
        let branches = |k: usize| self.kids[trunk.deepest(k)].len() >= 2;
        let head = (chest_node + 1..n).find(|&k| branches(k)).or_else(|| (chest_node + 1..n).rev().find(|&k| starts_segment(k)));
        let Some(head) = head else {
            return Err(PoseFault::ShortChain { limb: "neck and head", joints: trunk.joints().map(|j| self.name(j)).collect() });
        };
        joints[15] = Some(trunk.first(head));
        if head > chest_node + 1 {
            joints[12] = Some(trunk.deepest(chest_node + 1));
        }
        Ok(())
    }

    /// Which nodes of a limb chain stay (module doc, step 3): `false` for twist bones.
    fn keep_nodes(&self, chain: &Chain, end: usize, poses: &[Pose]) -> Vec<bool> {
        let n = chain.nodes.len();
        let mut max_bend = vec![0.0f64; n];
        let mut min_bend = vec![f64::INFINITY; n];
        for pose in poses {
            let p = self.points(chain, end, pose);
            // Node k is point k + 1; its bend needs a point after it.
            for k in 0..n {
                if k + 2 < p.len() {
                    let (a, b) = (sub(p[k + 1], p[k]), sub(p[k + 2], p[k + 1]));
                    if let (Some(a), Some(b)) = (normalized(a), normalized(b)) {
                        let bend = dot(a, b).clamp(-1.0, 1.0).acos().to_degrees();
                        max_bend[k] = max_bend[k].max(bend);
                        min_bend[k] = min_bend[k].min(bend);
                    }
                }
            }
        }
        // The clip bends the limb somewhere (a bend that changes, not one the rest pose has): only
        // then does a node that stays straight tell a twist bone from a joint the clip never uses.
        let moves = poses.len() > 2 && (0..n).any(|k| max_bend[k] - min_bend[k] >= LIMB_MOVES_DEG);
        (0..n).map(|k| k == 0 || k + 1 == n || !moves || max_bend[k] >= IN_LINE_DEG).collect()
    }

    /// The kept nodes' segments, top first, lengths from the zero pose.
    fn segments(&self, chain: &Chain, end: usize, keep: &[bool]) -> Vec<Segment> {
        let p = self.points(chain, end, &Pose::zero(self.bvh));
        let n = chain.nodes.len();
        let kept: Vec<usize> = (0..n).filter(|&k| keep[k]).collect();
        let mut segs = Vec::new();
        for (i, &k) in kept.iter().enumerate() {
            // Node k is point k + 1; the End Site, when there is one, is point n + 1.
            match kept.get(i + 1) {
                Some(&next) => segs.push(Segment { start: k, end: Some(next), len: norm(sub(p[next + 1], p[k + 1])) }),
                None if p.len() > n + 1 => segs.push(Segment { start: k, end: None, len: norm(sub(p[n + 1], p[k + 1])) }),
                None => {}
            }
        }
        segs
    }

    /// Hip, knee, ankle and toe of a leg chain: thigh and shin are the adjacent segments of greatest
    /// length.
    fn read_leg(&self, chain: &Chain, end: usize, keep: &[bool]) -> Result<Leg, PoseFault> {
        let segs = self.segments(chain, end, keep);
        let short = || PoseFault::ShortChain { limb: "leg", joints: chain.joints().map(|j| self.name(j)).collect() };
        // The shin must end at a node: the ankle is a joint.
        let thigh = (0..segs.len().saturating_sub(1))
            .filter(|&i| segs[i + 1].end.is_some())
            .max_by(|&a, &b| (segs[a].len + segs[a + 1].len).total_cmp(&(segs[b].len + segs[b + 1].len)))
            .ok_or_else(short)?;
        let ankle = segs[thigh + 1].end.ok_or_else(short)?;
        let foot = segs.get(thigh + 2);
        // The toe is the node after the ankle. Where that is an end marker without a rotation of its
        // own (a `Toe_End`), the canonical foot keeps the ankle's direction either way.
        let toe = foot.and_then(|f| f.end).map(|k| chain.first(k));
        Ok(Leg {
            hip: chain.deepest(segs[thigh].start),
            knee: chain.deepest(segs[thigh + 1].start),
            // The ankle swings the foot where there is one; otherwise it ends the chain.
            ankle: if foot.is_some() { chain.deepest(ankle) } else { chain.first(ankle) },
            toe,
        })
    }

    /// Collar (if any), shoulder, elbow and wrist (if any) of an arm chain.
    fn read_arm(&self, chain: &Chain, end: usize, keep: &[bool]) -> Result<Arm, PoseFault> {
        let segs = self.segments(chain, end, keep);
        let short = || PoseFault::ShortChain { limb: "arm", joints: chain.joints().map(|j| self.name(j)).collect() };
        if segs.len() < 2 {
            return Err(short());
        }
        let (a, b) = (segs[0].len, segs[1].len);
        if a.max(b) < COLLAR_RATIO * a.min(b) {
            let node_name = |k: Option<usize>| k.map_or_else(|| format!("{} End Site", self.name(end)), |k| self.name(chain.first(k)));
            return Err(PoseFault::CollarOrUpperArm { a: node_name(Some(segs[0].start)), b: node_name(segs[0].end), c: node_name(segs[1].end) });
        }
        let collar = a < b;
        let upper = usize::from(collar);
        let forearm = segs.get(upper + 1).ok_or_else(short)?;
        Ok(Arm {
            collar: collar.then(|| chain.deepest(segs[0].start)),
            shoulder: chain.deepest(segs[upper].start),
            elbow: chain.deepest(forearm.start),
            wrist: forearm.end.map(|k| chain.first(k)),
        })
    }
}

/// A pose's reading: the source joint of each canonical joint, and the twist joints folded.
type Reading = ([Option<usize>; NUM_SKELETON_JOINTS], Vec<usize>);

/// A segment between two kept nodes of a chain (or from the last to the End Site).
struct Segment {
    /// Node index where it starts.
    start: usize,
    /// Node index where it ends; `None` at the chain's End Site.
    end: Option<usize>,
    /// Its length, source units.
    len: f64,
}

/// A leg's joints.
struct Leg {
    hip: usize,
    knee: usize,
    ankle: usize,
    toe: Option<usize>,
}

/// An arm's joints.
struct Arm {
    collar: Option<usize>,
    shoulder: usize,
    elbow: usize,
    wrist: Option<usize>,
}

/// The chain ends in the order pruning leaf branches shortest first would leave them, the
/// longest-lasting first (module doc, step 1): a leaf branch runs from a childless joint up to the
/// nearest joint with two or more children still standing.
fn prune_order(bvh: &Bvh, kids: &[Vec<usize>]) -> Vec<usize> {
    let n = bvh.joints.len();
    let p0 = bvh.zero_pose_positions();
    let mut alive = vec![true; n];
    let mut removed = Vec::new();
    // A leaf branch lying along a sibling's bone and ending short of its joint is a helper (a
    // twist or share bone hung beside the limb: Unreal's `thigh_twist_01_l`, cc's
    // `CC_Base_L_ThighTwist02`): it goes first, whatever its length.
    let helper = |top: usize, leaf: usize, p: usize, alive: &[bool]| {
        let v = sub(p0[leaf], p0[p]);
        kids[p].iter().filter(|&&c| c != top && alive[c]).any(|&c| {
            let w = sub(p0[c], p0[p]);
            norm(v) < norm(w) && normalized(v).zip(normalized(w)).is_some_and(|(a, b)| dot(a, b) > HELPER_DEG.to_radians().cos())
        })
    };
    loop {
        let alive_kids = |j: usize, alive: &[bool]| kids[j].iter().filter(|&&c| alive[c]).count();
        let leaves: Vec<usize> = (0..n).filter(|&j| alive[j] && alive_kids(j, &alive) == 0).collect();
        let mut shortest: Option<(f64, usize, Vec<usize>)> = None;
        for &leaf in &leaves {
            let mut len = bvh.joints[leaf].end_site.map_or(0.0, norm);
            let mut branch = vec![leaf];
            let mut j = leaf;
            while let Some(p) = bvh.joints[j].parent {
                len += norm(bvh.joints[j].offset);
                if alive_kids(p, &alive) >= 2 {
                    break;
                }
                branch.push(p);
                j = p;
            }
            // A branch that reaches the root holds the whole rest of the tree: the last one left.
            let Some(p) = bvh.joints[j].parent else { continue };
            if helper(j, leaf, p, &alive) {
                len = 0.0;
            }
            if shortest.as_ref().is_none_or(|(l, ..)| len < *l) {
                shortest = Some((len, leaf, branch));
            }
        }
        match shortest {
            Some((_, leaf, branch)) => {
                branch.into_iter().for_each(|j| alive[j] = false);
                removed.push(leaf);
            }
            None => {
                removed.extend(leaves);
                removed.reverse();
                return removed;
            }
        }
    }
}

/// The lowest common ancestor of two joints.
fn lca(bvh: &Bvh, a: usize, b: usize) -> usize {
    let ancestors = |mut j: usize| {
        let mut v = vec![j];
        while let Some(p) = bvh.joints[j].parent {
            v.push(p);
            j = p;
        }
        v
    };
    let above_b = ancestors(b);
    ancestors(a).into_iter().find(|j| above_b.contains(j)).unwrap_or(0)
}
