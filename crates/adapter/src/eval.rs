//! Evaluation of G_e on the held-out pairs: geodesic MPJRE (degrees; the angle between predicted
//! and true local rotation, averaged over joints and frames, `wbwam_motion::mpjre_degrees`)
//! beside two baselines that use the same training pairs:
//!
//! - **mean pose**: one pose for every frame, per joint the rotation mean of the training frames:
//!   the normalized sum of their quaternions, each sign-aligned (q or -q) to a reference, first
//!   the first training frame's rotation, then, in a second pass, the first pass's mean (the
//!   chordal L2 mean; alignment makes it independent of each quaternion's sign).
//! - **nearest neighbour**: the 63-D pose of the training frame nearest in normalized joint
//!   space (the z-scored input G_e sees; squared Euclidean distance, brute force over at most
//!   [`MAX_NEIGHBOURS`] training frames spread evenly, one gemm per block of queries).
//!
//! Per-joint numbers are kept, so joints the robot cannot express (see [`crate::joints`]) are
//! reported apart from the rest.

use rayon::prelude::*;
use serde::Serialize;
use wbwam_corpus::split::Split;
use wbwam_engine::matmul::{matmul_nt, pool_threads};
use wbwam_motion::skeleton::{NUM_JOINTS, POSE_DIM};
use wbwam_motion::{mpjre_degrees, Quat};

use crate::checkpoint::AdapterCheckpoint;
use crate::joints::{pose_joint_names, BODY_GROUPS};
use crate::pairs::{FrameRef, PairSet, PAIRS_FILE};
use crate::{AdapterError, Result};

/// Default cap on the training frames the nearest-neighbour baseline searches.
pub const MAX_NEIGHBOURS: usize = 50_000;
/// Method name of the adapter's row.
pub const ADAPTER: &str = "G_e (adapter)";
/// Method name of the nearest-neighbour baseline.
pub const NEAREST: &str = "nearest neighbour";
/// Method name of the mean-pose baseline.
pub const MEAN_POSE: &str = "mean pose";
/// Queries per distance block: the block of distances is `QUERY_BLOCK x neighbours` floats.
const QUERY_BLOCK: usize = 256;

/// What to score.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Most training frames searched by the nearest-neighbour baseline.
    pub max_neighbours: usize,
    /// Score at most this many held-out frames, spread evenly (default: all).
    pub max_heldout_frames: Option<usize>,
}

impl Default for EvalOptions {
    fn default() -> EvalOptions {
        EvalOptions { max_neighbours: MAX_NEIGHBOURS, max_heldout_frames: None }
    }
}

/// MPJRE of one joint.
#[derive(Clone, Debug, Serialize)]
pub struct JointScore {
    /// Canonical joint name.
    pub joint: String,
    /// Degrees, mean over the held-out frames.
    pub mpjre_deg: f64,
}

/// MPJRE of a group of joints (the mean of its joints' MPJRE: every joint has the same frames).
#[derive(Clone, Debug, Serialize)]
pub struct GroupScore {
    /// Group name.
    pub group: String,
    /// Its joints.
    pub joints: Vec<String>,
    /// Degrees.
    pub mpjre_deg: f64,
}

/// One method's scores.
#[derive(Clone, Debug, Serialize)]
pub struct MethodScore {
    /// [`ADAPTER`], [`NEAREST`] or [`MEAN_POSE`].
    pub method: String,
    /// Over all 21 joints, degrees.
    pub mpjre_all_deg: f64,
    /// Over the joints the robot can express, degrees.
    pub mpjre_expressed_deg: f64,
    /// Over the joints it cannot (none when it lacks none).
    pub mpjre_lacking_deg: Option<f64>,
    /// Each of the 21 joints, slot order.
    pub per_joint: Vec<JointScore>,
    /// `expressed`, `lacking` (if any), then the body parts of [`BODY_GROUPS`].
    pub groups: Vec<GroupScore>,
}

/// The evaluation of one checkpoint on one pair store.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Robot.
    pub robot: String,
    /// Steps the checkpoint was trained.
    pub checkpoint_step: u64,
    /// Held-out frames scored.
    pub heldout_frames: usize,
    /// Held-out sequences they come from.
    pub heldout_sequences: usize,
    /// Training frames (the mean pose uses all).
    pub train_frames: usize,
    /// Training frames the nearest neighbour searched.
    pub neighbour_frames: usize,
    /// Joints the robot cannot express (from `pairs.json`).
    pub lacking_joints: Vec<String>,
    /// Rows: adapter, nearest neighbour, mean pose.
    pub rows: Vec<MethodScore>,
}

/// Per-joint MPJRE (degrees) of `pred` against `truth`, both `(n, 63)`.
fn per_joint_mpjre(pred: &[f32], truth: &[f32]) -> [f64; NUM_JOINTS] {
    let n = truth.len() / POSE_DIM;
    let sums = pred
        .par_chunks(POSE_DIM)
        .zip(truth.par_chunks(POSE_DIM))
        .fold(
            || [0.0f64; NUM_JOINTS],
            |mut acc, (p, t)| {
                for (j, a) in acc.iter_mut().enumerate() {
                    *a += mpjre_degrees(&p[3 * j..3 * j + 3], &t[3 * j..3 * j + 3]);
                }
                acc
            },
        )
        .reduce(|| [0.0; NUM_JOINTS], |mut a, b| {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
            a
        });
    sums.map(|s| s / n.max(1) as f64)
}

/// A method's row from its per-joint MPJRE.
fn score(method: &str, per_joint: [f64; NUM_JOINTS], lacking: &[String]) -> MethodScore {
    let names = pose_joint_names();
    let mean_of = |pick: &dyn Fn(&str) -> bool| -> Option<f64> {
        let v: Vec<f64> = names.iter().zip(per_joint).filter(|(n, _)| pick(n)).map(|(_, m)| m).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let is_lacking = |n: &str| lacking.iter().any(|l| l == n);
    let group = |name: &str, pick: &dyn Fn(&str) -> bool| -> Option<GroupScore> {
        Some(GroupScore { group: name.into(), joints: names.iter().filter(|n| pick(n)).map(|n| n.to_string()).collect(), mpjre_deg: mean_of(pick)? })
    };
    let mut groups: Vec<GroupScore> = [group("expressed", &|n| !is_lacking(n)), group("lacking", &|n| is_lacking(n))].into_iter().flatten().collect();
    for (name, joints) in BODY_GROUPS {
        groups.extend(group(name, &|n| joints.contains(&n)));
    }
    MethodScore {
        method: method.into(),
        mpjre_all_deg: mean_of(&|_| true).unwrap_or(0.0),
        // A robot that lacked all 21 joints would have nothing expressed: report NaN, not 0.
        mpjre_expressed_deg: mean_of(&|n| !is_lacking(n)).unwrap_or(f64::NAN),
        mpjre_lacking_deg: mean_of(&|n| is_lacking(n)),
        per_joint: names.iter().zip(per_joint).map(|(n, m)| JointScore { joint: n.to_string(), mpjre_deg: m }).collect(),
        groups,
    }
}

fn aa_quat(aa: &[f32]) -> Quat {
    Quat::from_axis_angle([aa[0] as f64, aa[1] as f64, aa[2] as f64])
}

/// Per joint, the normalized sum of the training rotations, each sign-aligned to `reference`.
fn aligned_quat_sum(pairs: &PairSet, seqs: &[usize], reference: &[Quat; NUM_JOINTS]) -> [Quat; NUM_JOINTS] {
    let sums = seqs
        .par_iter()
        .fold(
            || [[0.0f64; 4]; NUM_JOINTS],
            |mut acc, &i| {
                for f in pairs.poses(i).chunks_exact(POSE_DIM) {
                    for (j, a) in acc.iter_mut().enumerate() {
                        let q = aa_quat(&f[3 * j..]);
                        let q = if q.dot(reference[j]) < 0.0 { -q } else { q };
                        a[0] += q.w;
                        a[1] += q.x;
                        a[2] += q.y;
                        a[3] += q.z;
                    }
                }
                acc
            },
        )
        .reduce(|| [[0.0; 4]; NUM_JOINTS], |mut a, b| {
            for (x, y) in a.iter_mut().zip(b) {
                x.iter_mut().zip(y).for_each(|(u, v)| *u += v);
            }
            a
        });
    sums.map(|s| Quat { w: s[0], x: s[1], y: s[2], z: s[3] }.normalize())
}

/// The mean-pose baseline's pose `(63)`: per-joint rotation mean of the training frames.
pub fn mean_pose(pairs: &PairSet, train_seqs: &[usize]) -> Vec<f32> {
    let first = train_seqs.first().map(|&i| pairs.poses(i)).filter(|p| !p.is_empty());
    let reference: [Quat; NUM_JOINTS] = std::array::from_fn(|j| first.map_or(Quat::IDENTITY, |p| aa_quat(&p[3 * j..])));
    let pass1 = aligned_quat_sum(pairs, train_seqs, &reference);
    let mean = aligned_quat_sum(pairs, train_seqs, &pass1);
    mean.iter().flat_map(|q| q.to_axis_angle().map(|v| v as f32)).collect()
}

/// Joint states of `frames` in the checkpoint's order, z-scored with its normalizer `(n, d_e)`.
fn normalized_dof(ck: &AdapterCheckpoint, pairs: &PairSet, frames: &[FrameRef]) -> Result<Vec<f32>> {
    let raw: Vec<f32> = frames.iter().flat_map(|&r| pairs.dof_frame(r).iter().copied()).collect();
    let mut x = ck.reorder(&pairs.info().joint_names, &raw)?;
    ck.normalizer.normalize_input(&mut x);
    Ok(x)
}

/// Index of the nearest row of `base (m, d)` for every row of `queries (n, d)`.
fn nearest_rows(queries: &[f32], base: &[f32], d: usize) -> Vec<usize> {
    let m = base.len() / d;
    // |q - b|^2 = |q|^2 - 2 q.b + |b|^2; |q|^2 is the same for every b, so it is left out.
    let norms: Vec<f32> = base.par_chunks(d).map(|b| b.iter().map(|v| v * v).sum()).collect();
    let mut out = Vec::with_capacity(queries.len() / d);
    let mut dots = vec![0.0f32; QUERY_BLOCK * m];
    for block in queries.chunks(QUERY_BLOCK * d) {
        let rows = block.len() / d;
        let dots = &mut dots[..rows * m];
        matmul_nt(rows, d, m, block, base, None, dots, false, pool_threads());
        let best: Vec<usize> = dots
            .par_chunks(m)
            .map(|row| {
                let mut best = (f32::INFINITY, 0usize);
                for (k, (&dot, &nb)) in row.iter().zip(&norms).enumerate() {
                    let dist = nb - 2.0 * dot;
                    if dist < best.0 {
                        best = (dist, k);
                    }
                }
                best.1
            })
            .collect();
        out.extend(best);
    }
    out
}

/// Scores the checkpoint and both baselines on the held-out side of `pairs`.
pub fn evaluate(ck: &AdapterCheckpoint, pairs: &PairSet, opts: &EvalOptions) -> Result<EvalReport> {
    let info = pairs.info();
    if !info.robot.eq_ignore_ascii_case(&ck.config.robot) {
        return Err(AdapterError::RobotMismatch { expected: ck.config.robot.clone(), found: info.robot.clone(), path: pairs.dir().join(PAIRS_FILE) });
    }
    let heldout_set = pairs.nonempty_frames(Split::Heldout)?;
    let train_set = pairs.nonempty_frames(Split::Train)?;
    let heldout = heldout_set.evenly(opts.max_heldout_frames.unwrap_or(usize::MAX).max(1));
    let truth: Vec<f32> = heldout.iter().flat_map(|&r| pairs.pose_frame(r).iter().copied()).collect();
    let n = heldout.len();
    let lacking = info.lacking_joints.clone();

    // G_e.
    let raw: Vec<f32> = heldout.iter().flat_map(|&r| pairs.dof_frame(r).iter().copied()).collect();
    let adapter = ck.apply_named(&info.joint_names, &raw)?;

    // Nearest neighbour in normalized joint space.
    let neighbours = train_set.evenly(opts.max_neighbours.max(1));
    let base = normalized_dof(ck, pairs, &neighbours)?;
    let queries = normalized_dof(ck, pairs, &heldout)?;
    let nearest: Vec<f32> = nearest_rows(&queries, &base, ck.model.config.d_in).into_iter().flat_map(|k| pairs.pose_frame(neighbours[k]).iter().copied()).collect();

    // Mean pose.
    let mean = mean_pose(pairs, train_set.sequences());
    let mean_rows: Vec<f32> = mean.iter().copied().cycle().take(n * POSE_DIM).collect();

    let rows = vec![
        score(ADAPTER, per_joint_mpjre(&adapter, &truth), &lacking),
        score(NEAREST, per_joint_mpjre(&nearest, &truth), &lacking),
        score(MEAN_POSE, per_joint_mpjre(&mean_rows, &truth), &lacking),
    ];
    let heldout_sequences = {
        let mut s: Vec<usize> = heldout.iter().map(|r| r.seq).collect();
        s.dedup();
        s.len()
    };
    Ok(EvalReport {
        robot: info.robot.clone(),
        checkpoint_step: ck.config.step,
        heldout_frames: n,
        heldout_sequences,
        train_frames: train_set.len(),
        neighbour_frames: neighbours.len(),
        lacking_joints: lacking,
        rows,
    })
}

impl EvalReport {
    /// The row of `method`.
    pub fn row(&self, method: &str) -> Option<&MethodScore> {
        self.rows.iter().find(|r| r.method == method)
    }

    /// The headline table: method, MPJRE over all 21 joints, MPJRE without the lacking joints.
    pub fn table(&self) -> String {
        let expressed = NUM_JOINTS - self.lacking_joints.len();
        let lacking = if self.lacking_joints.is_empty() { "none".to_string() } else { self.lacking_joints.join(", ") };
        let mut s = format!(
            "held-out: {} frames of {} sequences; nearest neighbour searched {} of {} training frames\nrobot {} lacks: {lacking}\n\n",
            self.heldout_frames, self.heldout_sequences, self.neighbour_frames, self.train_frames, self.robot
        );
        let without = format!("w/o lacking ({expressed} joints)");
        s += &format!("{:<20} {:>22} {:>26}\n", "method", "MPJRE all 21 joints", without);
        for r in &self.rows {
            s += &format!("{:<20} {:>18.2} deg {:>22.2} deg\n", r.method, r.mpjre_all_deg, r.mpjre_expressed_deg);
        }
        s
    }

    /// Per-joint MPJRE (degrees) of every method; lacking joints are marked `*`.
    pub fn joint_table(&self) -> String {
        let mut s = format!("{:<16}", "joint");
        for r in &self.rows {
            s += &format!(" {:>18}", r.method);
        }
        s.push('\n');
        for (j, name) in pose_joint_names().iter().enumerate() {
            let mark = if self.lacking_joints.iter().any(|l| l == name) { "*" } else { " " };
            s += &format!("{:<15}{mark}", name);
            for r in &self.rows {
                s += &format!(" {:>18.2}", r.per_joint[j].mpjre_deg);
            }
            s.push('\n');
        }
        s
    }
}
