//! Quality filters on canonical 30 fps sequences. Each returns the reason and the offending value, so
//! the rejection report can name them.

use serde::Serialize;
use wbwam_motion::canonicalize::max_joint_step_deg;
use wbwam_motion::rotation::{norm, sub};
use wbwam_motion::skeleton::JOINT_NAMES;
use wbwam_motion::CanonicalMotion;

use crate::config::{Filters, OnDiscontinuity};

/// Why a sequence (or a piece of one) was rejected.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "reason")]
pub enum Rejection {
    /// The file could not be read or mapped.
    Unreadable { error: String },
    /// NaN or Inf somewhere in the output.
    NonFinite { frame: usize },
    /// A raw axis-angle component above the threshold.
    AxisAngleRange { value: f64 },
    /// A joint turned more than the threshold between two 30 fps frames.
    Discontinuity { frame: usize, joint: String, degrees: f64 },
    /// The root moved more than the threshold between two 30 fps frames.
    RootJump { frame: usize, meters: f64 },
    /// Fewer frames than the minimum.
    TooShort { frames: usize },
    /// A humanoid sequence lacks joints its adapter reads (model names, in the adapter's order);
    /// the joints are never zero-filled.
    MissingJoints { joints: Vec<String> },
    /// A humanoid sequence has no root (floating-base) pose, which the root metadata needs.
    NoRoot,
    /// The adapter could not map a humanoid sequence.
    Adapter { error: String },
}

impl Rejection {
    /// Short reason name for tables.
    pub fn reason(&self) -> &'static str {
        match self {
            Rejection::Unreadable { .. } => "unreadable",
            Rejection::NonFinite { .. } => "non-finite",
            Rejection::AxisAngleRange { .. } => "axis-angle>max",
            Rejection::Discontinuity { .. } => "discontinuity",
            Rejection::RootJump { .. } => "root-jump",
            Rejection::TooShort { .. } => "too-short",
            Rejection::MissingJoints { .. } => "missing-joints",
            Rejection::NoRoot => "no-root",
            Rejection::Adapter { .. } => "adapter",
        }
    }
}

/// The first discontinuity (pose or root) between frames t and t+1, if any.
fn discontinuity(m: &CanonicalMotion, t: usize, f: &Filters) -> Option<Rejection> {
    let step = max_joint_step_deg(m, t);
    if step > f.max_joint_step_deg {
        let joint = (0..21)
            .max_by(|&a, &b| {
                let d = |j| m.joint_quat(t, j).angle_to(m.joint_quat(t + 1, j));
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0);
        return Some(Rejection::Discontinuity { frame: t + 1, joint: JOINT_NAMES[joint + 1].into(), degrees: step });
    }
    let jump = norm(sub(m.root_trans(t + 1), m.root_trans(t)));
    (jump > f.max_root_step_m).then_some(Rejection::RootJump { frame: t + 1, meters: jump })
}

/// Apply the filters: the kept pieces (frame ranges) and every rejection.
pub fn apply(m: &CanonicalMotion, raw_max_abs_axis_angle: Option<f64>, f: &Filters) -> (Vec<std::ops::Range<usize>>, Vec<Rejection>) {
    let n = m.frames();
    let finite = |s: &[f32]| s.iter().all(|v| v.is_finite());
    if let Some(t) = (0..n).find(|&t| !finite(m.pose(t)) || !finite(&m.root_orient[3 * t..3 * t + 3]) || !finite(&m.trans[3 * t..3 * t + 3])) {
        return (vec![], vec![Rejection::NonFinite { frame: t }]);
    }
    if let Some(v) = raw_max_abs_axis_angle {
        if !v.is_finite() {
            return (vec![], vec![Rejection::NonFinite { frame: 0 }]);
        }
        if v > f.max_abs_axis_angle {
            return (vec![], vec![Rejection::AxisAngleRange { value: v }]);
        }
    }
    let mut pieces = Vec::new();
    let mut rejections = Vec::new();
    let mut start = 0;
    for t in 0..n.saturating_sub(1) {
        if let Some(r) = discontinuity(m, t, f) {
            match f.on_discontinuity {
                OnDiscontinuity::Drop => return (vec![], vec![r]),
                OnDiscontinuity::Split => {
                    rejections.push(r);
                    pieces.push(start..t + 1);
                    start = t + 1;
                }
            }
        }
    }
    pieces.push(start..n);
    let mut kept = Vec::new();
    for p in pieces {
        if p.len() >= f.min_frames {
            kept.push(p);
        } else {
            rejections.push(Rejection::TooShort { frames: p.len() });
        }
    }
    (kept, rejections)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wbwam_motion::skeleton::POSE_DIM;

    fn motion(n: usize, flip_at: Option<usize>, jump_at: Option<usize>) -> CanonicalMotion {
        let mut m = CanonicalMotion { fps: 30.0, poses: vec![], root_orient: vec![], trans: vec![] };
        for t in 0..n {
            let mut p = [0.0f32; POSE_DIM];
            p[0] = 0.01 * t as f32;
            if flip_at.is_some_and(|f| t >= f) {
                p[3] = 3.0; // left_hip... joint 1 turns by 3 rad (172 deg) at once
            }
            m.poses.extend(p);
            m.root_orient.extend([0.0; 3]);
            let z = if jump_at.is_some_and(|f| t >= f) { 2.0 } else { 0.0 };
            m.trans.extend([0.0, 0.9, z]);
        }
        m
    }

    #[test]
    fn clean_sequence_passes_whole() {
        let (kept, rej) = apply(&motion(40, None, None), None, &Filters::default());
        assert_eq!(kept, vec![0..40]);
        assert!(rej.is_empty());
    }

    #[test]
    fn thresholds_reject_with_values() {
        let f = Filters::default();
        let (k, r) = apply(&motion(10, None, None), None, &f);
        assert!(k.is_empty());
        assert_eq!(r, vec![Rejection::TooShort { frames: 10 }]);
        let (k, r) = apply(&motion(40, None, None), Some(5.5), &f);
        assert!(k.is_empty() && r == vec![Rejection::AxisAngleRange { value: 5.5 }]);
        let (_, r) = apply(&motion(40, Some(20), None), None, &f);
        match &r[0] {
            Rejection::Discontinuity { frame, joint, degrees } => {
                assert_eq!(*frame, 20);
                assert_eq!(joint, "right_hip");
                assert!((*degrees - 3.0f64.to_degrees()).abs() < 0.1);
            }
            other => panic!("{other:?}"),
        }
        let (_, r) = apply(&motion(40, None, Some(25)), None, &f);
        assert_eq!(r, vec![Rejection::RootJump { frame: 25, meters: 2.0 }]);
        let mut m = motion(40, None, None);
        m.poses[63 * 7 + 5] = f32::NAN;
        assert_eq!(apply(&m, None, &f).1, vec![Rejection::NonFinite { frame: 7 }]);
    }

    #[test]
    fn split_keeps_long_pieces() {
        let f = Filters { on_discontinuity: OnDiscontinuity::Split, ..Filters::default() };
        let (kept, rej) = apply(&motion(60, Some(10), Some(30)), None, &f);
        assert_eq!(kept, vec![10..30, 30..60]);
        assert_eq!(rej.len(), 3, "two cuts and the 10-frame head: {rej:?}");
    }
}
