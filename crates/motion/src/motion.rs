//! A canonical motion: T frames of the 63-D pose with root motion beside it, plus forward kinematics,
//! resampling and the MPJRE metric.
//!
//! Time runs forward with the frame index; frame `t` is at `t / fps` seconds.

use crate::rotation::{add, Quat, Vec3};
use crate::skeleton::{rest_offsets, NUM_SKELETON_JOINTS, PARENTS, POSE_DIM};

/// Frame rate of the motion space.
pub const CANONICAL_FPS: f64 = 30.0;

/// Frame times a file may state, seconds (10 kHz to 0.1 Hz); anything else is a typo or a lie.
/// Every reader checks its frame rate against it (resampling to [`CANONICAL_FPS`] then grows a
/// clip at most 300-fold).
pub const FRAME_TIME_RANGE_S: (f64, f64) = (1e-4, 10.0);

/// Whether `fps` frames per second is a frame rate a file may state ([`FRAME_TIME_RANGE_S`]).
pub fn fps_is_plausible(fps: f64) -> bool {
    let (lo, hi) = FRAME_TIME_RANGE_S;
    (1.0 / hi..=1.0 / lo).contains(&fps)
}

/// A motion in the unified space.
#[derive(Clone, Debug, PartialEq)]
pub struct CanonicalMotion {
    /// Frames per second.
    pub fps: f64,
    /// (T, 63) local axis-angle rotations of joints 1-21 in SMPL order, radians, in the pi-ball.
    pub poses: Vec<f32>,
    /// (T, 3) pelvis orientation in the canonical world (Y up), axis-angle. Metadata, not in the 63-D.
    pub root_orient: Vec<f32>,
    /// (T, 3) pelvis position in meters in the canonical world. Metadata, not in the 63-D.
    pub trans: Vec<f32>,
}

impl CanonicalMotion {
    /// An empty motion at `fps` with room for `frames` frames.
    pub fn with_capacity(fps: f64, frames: usize) -> Self {
        CanonicalMotion {
            fps,
            poses: Vec::with_capacity(frames * POSE_DIM),
            root_orient: Vec::with_capacity(frames * 3),
            trans: Vec::with_capacity(frames * 3),
        }
    }

    /// Append one frame, converting its rotations to axis-angle.
    pub fn push_frame(&mut self, f: &CanonicalFrame) {
        for q in &f.local[1..] {
            self.poses.extend(q.to_axis_angle().map(|v| v as f32));
        }
        self.root_orient.extend(f.local[0].to_axis_angle().map(|v| v as f32));
        self.trans.extend(f.trans.map(|v| v as f32));
    }

    /// Append the frame at fraction `a` of the way from `f0` to `f1`: slerp per joint and for the
    /// root orientation, linear for the translation.
    pub fn push_interpolated(&mut self, f0: &CanonicalFrame, f1: &CanonicalFrame, a: f64) {
        let mut f = CanonicalFrame { local: [Quat::IDENTITY; NUM_SKELETON_JOINTS], trans: [0.0; 3] };
        for (q, (q0, q1)) in f.local.iter_mut().zip(f0.local.iter().zip(&f1.local)) {
            *q = q0.slerp(*q1, a);
        }
        let (p0, p1) = (f0.trans, f1.trans);
        f.trans = [0, 1, 2].map(|c| p0[c] + a * (p1[c] - p0[c]));
        self.push_frame(&f);
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.poses.len() / POSE_DIM
    }

    /// Duration in seconds.
    pub fn seconds(&self) -> f64 {
        self.frames() as f64 / self.fps
    }

    /// The 63 floats of frame `t`.
    pub fn pose(&self, t: usize) -> &[f32] {
        &self.poses[t * POSE_DIM..(t + 1) * POSE_DIM]
    }

    /// Local rotation of 63-D joint `j` (0..21) at frame `t`.
    pub fn joint_quat(&self, t: usize, j: usize) -> Quat {
        aa_quat(&self.poses[t * POSE_DIM + 3 * j..])
    }

    /// Root orientation at frame `t`.
    pub fn root_quat(&self, t: usize) -> Quat {
        aa_quat(&self.root_orient[3 * t..])
    }

    /// Root translation at frame `t` (meters).
    pub fn root_trans(&self, t: usize) -> Vec3 {
        let s = &self.trans[3 * t..3 * t + 3];
        [s[0] as f64, s[1] as f64, s[2] as f64]
    }

    /// Keep frames `range`.
    pub fn slice(&self, range: std::ops::Range<usize>) -> CanonicalMotion {
        CanonicalMotion {
            fps: self.fps,
            poses: self.poses[range.start * POSE_DIM..range.end * POSE_DIM].to_vec(),
            root_orient: self.root_orient[range.start * 3..range.end * 3].to_vec(),
            trans: self.trans[range.start * 3..range.end * 3].to_vec(),
        }
    }

    /// Frame `t` as quaternions (root orientation in `local[0]`) and the root translation.
    pub fn quat_frame(&self, t: usize) -> CanonicalFrame {
        let mut local = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
        local[0] = self.root_quat(t);
        for (j, q) in local.iter_mut().enumerate().skip(1) {
            *q = self.joint_quat(t, j - 1);
        }
        CanonicalFrame { local, trans: self.root_trans(t) }
    }

    /// World positions of the 22 skeleton joints at frame `t` on the canonical rest skeleton.
    pub fn joint_positions(&self, t: usize) -> [Vec3; NUM_SKELETON_JOINTS] {
        let f = self.quat_frame(t);
        forward_kinematics(&f.local, f.trans).1
    }

    /// Resample to `fps` (slerp per joint and for the root orientation, linear for the translation).
    /// The output covers the same time span: frame k is at `k / fps` seconds, for every k whose time
    /// falls within the source's last frame. See [`resample_frames`].
    pub fn resample(&self, fps: f64) -> CanonicalMotion {
        if self.frames() == 0 || (fps - self.fps).abs() < 1e-9 {
            return CanonicalMotion { fps, ..self.clone() };
        }
        resample_frames(&mut FramePair::new(|t| self.quat_frame(t)), self.frames(), self.fps, fps)
    }
}

/// One frame on the canonical skeleton, as rotations: the form in which frames are converted and
/// resampled before they are stored as axis-angle.
#[derive(Clone, Copy, Debug)]
pub struct CanonicalFrame {
    /// `local[0]` is the root orientation, `local[c]` the local rotation of canonical joint c.
    pub local: [Quat; NUM_SKELETON_JOINTS],
    /// Pelvis position, meters.
    pub trans: Vec3,
}

/// Resample `n` frames at `from` fps, read from `frames`, to `to` fps: slerp per joint and for the
/// root orientation, linear for the translation. Output frame k is at `k / to` seconds, for every k
/// whose time falls within the last source frame; equal rates copy the frames.
///
/// Working on [`CanonicalFrame`]s lets a caller that has rotations (BVH canonicalization) resample
/// them before they become axis-angle, and make only the source frames that are read.
pub fn resample_frames<F>(frames: &mut FramePair<F>, n: usize, from: f64, to: f64) -> CanonicalMotion
where
    F: FnMut(usize) -> CanonicalFrame,
{
    if n == 0 || (to - from).abs() < 1e-9 {
        let mut out = CanonicalMotion::with_capacity(to, n);
        for t in 0..n {
            out.push_frame(frames.get(t, t).0);
        }
        return out;
    }
    let span = (n - 1) as f64 / from;
    let m = (span * to + 1e-6).floor() as usize + 1;
    let mut out = CanonicalMotion::with_capacity(to, m);
    for k in 0..m {
        let x = k as f64 / to * from;
        let i = (x.floor() as usize).min(n - 1);
        let i1 = (i + 1).min(n - 1);
        let (f0, f1) = frames.get(i, i1);
        out.push_interpolated(f0, f1, x - i as f64);
    }
    out
}

/// Frames produced on demand by `make`, remembering the last two: resampling and the leading-frame
/// scan read frames in pairs (t, t + 1) with t non-decreasing, so each frame is made at most once
/// and frames that resampling steps over (half of them from 120 to 30 fps) are never made at all.
pub struct FramePair<F> {
    make: F,
    slots: [(usize, CanonicalFrame); 2],
}

impl<F: FnMut(usize) -> CanonicalFrame> FramePair<F> {
    /// Wrap a frame maker.
    pub fn new(make: F) -> Self {
        let empty = (usize::MAX, CanonicalFrame { local: [Quat::IDENTITY; NUM_SKELETON_JOINTS], trans: [0.0; 3] });
        FramePair { make, slots: [empty, empty] }
    }

    /// Frames `i` and `j`, made if not remembered.
    pub fn get(&mut self, i: usize, j: usize) -> (&CanonicalFrame, &CanonicalFrame) {
        let si = self.slot(i, j);
        let sj = self.slot(j, i);
        (&self.slots[si].1, &self.slots[sj].1)
    }

    /// The slot holding frame `t`, making it into the slot that does not hold `keep`.
    fn slot(&mut self, t: usize, keep: usize) -> usize {
        if let Some(k) = (0..2).find(|&k| self.slots[k].0 == t) {
            return k;
        }
        let k = if self.slots[0].0 == keep { 1 } else { 0 };
        self.slots[k] = (t, (self.make)(t));
        k
    }
}

/// Quaternion of the axis-angle stored at `s[0..3]`.
pub fn aa_quat(s: &[f32]) -> Quat {
    Quat::from_axis_angle([s[0] as f64, s[1] as f64, s[2] as f64])
}

/// Forward kinematics on the canonical rest skeleton: `local[0]` is the root orientation, `local[j]`
/// the local rotation of joint j. Returns (global rotations, world positions).
pub fn forward_kinematics(
    local: &[Quat; NUM_SKELETON_JOINTS],
    root_trans: Vec3,
) -> ([Quat; NUM_SKELETON_JOINTS], [Vec3; NUM_SKELETON_JOINTS]) {
    let offsets = rest_offsets();
    let mut global = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
    let mut pos = [[0.0; 3]; NUM_SKELETON_JOINTS];
    global[0] = local[0];
    pos[0] = root_trans;
    for j in 1..NUM_SKELETON_JOINTS {
        let p = PARENTS[j] as usize;
        global[j] = global[p] * local[j];
        pos[j] = add(pos[p], global[p].rotate(offsets[j]));
    }
    (global, pos)
}

/// MPJRE in degrees: the geodesic angle between predicted and true local rotations, averaged over
/// the 21 joints and all frames (the WholeBodyWAM paper's definition).
///
/// Not to be confused with the AGRoL-style "MPJRE", which averages absolute component-wise
/// differences of axis-angle vectors; that number depends on the parametrisation and is not a
/// rotation angle. Both inputs are (T, 63) with the same T.
pub fn mpjre_degrees(pred: &[f32], truth: &[f32]) -> f64 {
    assert_eq!(pred.len(), truth.len(), "MPJRE needs equal shapes");
    let n = pred.len() / 3;
    if n == 0 {
        return 0.0;
    }
    let sum: f64 = (0..n).map(|k| aa_quat(&pred[3 * k..]).angle_to(aa_quat(&truth[3 * k..]))).sum();
    (sum / n as f64).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::norm;

    fn ramp(fps: f64, n: usize) -> CanonicalMotion {
        // Joint 3 (left knee) turns at 1 rad/s about X; root moves 1 m/s along Z.
        let mut m = CanonicalMotion { fps, poses: vec![], root_orient: vec![], trans: vec![] };
        for t in 0..n {
            let time = t as f64 / fps;
            let mut p = [0.0f32; POSE_DIM];
            p[9] = time as f32;
            m.poses.extend(p);
            m.root_orient.extend([0.0, 0.0, 0.0]);
            m.trans.extend([0.0, 0.9, time as f32]);
        }
        m
    }

    #[test]
    fn resample_120_to_30_keeps_rates() {
        let m = ramp(120.0, 121).resample(30.0);
        assert_eq!(m.frames(), 31);
        for t in 0..31 {
            let expected = t as f64 / 30.0;
            assert!((m.pose(t)[9] as f64 - expected).abs() < 1e-5);
            assert!((m.root_trans(t)[2] - expected).abs() < 1e-5);
        }
    }

    #[test]
    fn resample_upsamples_by_slerp() {
        let m = ramp(24.0, 25).resample(30.0);
        assert_eq!(m.frames(), 31);
        assert!((m.pose(15)[9] - 0.5).abs() < 1e-5);
    }

    #[test]
    fn mpjre_golden() {
        // One joint off by 30 degrees about any axis, 20 exact: 30/21 degrees.
        let truth = vec![0.0f32; POSE_DIM];
        let mut pred = truth.clone();
        pred[6] = 30f32.to_radians();
        assert!((mpjre_degrees(&pred, &truth) - 30.0 / 21.0).abs() < 1e-4);
        // Component-wise AGRoL-style error would differ for the same rotation written two ways.
        let a = [std::f32::consts::PI, 0.0, 0.0];
        let b = [-std::f32::consts::PI, 0.0, 0.0];
        assert!(mpjre_degrees(&a, &b) < 1e-3);
    }

    #[test]
    fn fk_rest_pose_is_t_pose() {
        let m = ramp(30.0, 1);
        let p = m.joint_positions(0);
        // Knee rotated 0 rad at t = 0: shin straight down.
        assert!(norm([p[7][0] - p[4][0], 0.0, p[7][2] - p[4][2]]) < 1e-6);
    }
}
