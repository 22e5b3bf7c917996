//! Synthetic pairs for the tests: smooth joint trajectories and a fixed random smooth map to 63-D.

#![allow(dead_code)] // each test file uses part of this module

use std::f32::consts::TAU;

use wbwam_adapter::pairs::PairSequence;
use wbwam_corpus::split::{is_heldout, HELDOUT_FRACTION};
use wbwam_models::init::InitRng;
use wbwam_motion::skeleton::POSE_DIM;

/// Joints of the synthetic robot (the G1's count).
pub const D_E: usize = 29;

/// `j00 .. j28`.
pub fn joint_names() -> Vec<String> {
    (0..D_E).map(|j| format!("j{j:02}")).collect()
}

/// The "truth" map: `y = 0.8 tanh(A q + b)` per output component, A (63, 29), b (63), fixed.
pub struct SmoothMap {
    a: Vec<f32>,
    b: Vec<f32>,
}

impl SmoothMap {
    pub fn new(seed: u64) -> SmoothMap {
        let mut rng = InitRng::new(seed);
        let mut a = vec![0.0f32; POSE_DIM * D_E];
        rng.normal(&mut a, 1.5 / (D_E as f32).sqrt());
        let mut b = vec![0.0f32; POSE_DIM];
        rng.normal(&mut b, 0.5);
        SmoothMap { a, b }
    }

    /// One frame `q (29)` to its pose `(63)`.
    pub fn pose(&self, q: &[f32]) -> Vec<f32> {
        (0..POSE_DIM)
            .map(|i| {
                let z: f32 = self.a[i * D_E..(i + 1) * D_E].iter().zip(q).map(|(a, q)| a * q).sum::<f32>() + self.b[i];
                0.8 * z.tanh()
            })
            .collect()
    }
}

/// Capture ids `cap-0, cap-1, ...` until there are at least `train` training and `heldout`
/// held-out ones by the corpus's split rule.
pub fn captures(train: usize, heldout: usize) -> Vec<String> {
    let (mut t, mut h, mut out) = (0, 0, vec![]);
    let mut i = 0;
    while t < train || h < heldout {
        let c = format!("cap-{i}");
        if is_heldout(&c, HELDOUT_FRACTION) {
            if h < heldout {
                h += 1;
                out.push(c);
            }
        } else if t < train {
            t += 1;
            out.push(c);
        }
        i += 1;
    }
    out
}

/// One sequence per capture, `frames` frames each: every joint a sum of two sinusoids with
/// per-sequence phases and rates (about +-1 rad), the pose from `map`.
pub fn sequences(captures: &[String], frames: usize, map: &SmoothMap, seed: u64) -> Vec<PairSequence> {
    let mut rng = InitRng::new(seed);
    captures
        .iter()
        .enumerate()
        .map(|(s, cap)| {
            let mut params = vec![0.0f32; D_E * 4];
            params.iter_mut().for_each(|v| *v = rng.unit());
            let mut dof = Vec::with_capacity(frames * D_E);
            let mut poses = Vec::with_capacity(frames * POSE_DIM);
            for t in 0..frames {
                let time = t as f32 / 30.0;
                let q: Vec<f32> = (0..D_E)
                    .map(|j| {
                        let p = &params[j * 4..j * 4 + 4];
                        0.7 * (time * (0.5 + 2.0 * p[0]) + TAU * p[1]).sin() + 0.4 * (time * (1.0 + 3.0 * p[2]) + TAU * p[3]).sin()
                    })
                    .collect();
                poses.extend(map.pose(&q));
                dof.extend(q);
            }
            let root_orient: Vec<f32> = (0..frames * 3).map(|i| 0.01 * (i % 7) as f32).collect();
            let trans: Vec<f32> = (0..frames * 3).map(|i| 0.1 * (i % 5) as f32).collect();
            PairSequence {
                id: format!("synthetic/{s:03}"),
                source: "synthetic".into(),
                file: format!("synthetic/{s:03}.bvh"),
                capture: cap.clone(),
                texts: if s % 2 == 0 { vec![format!("motion {s}")] } else { vec![] },
                fps: 30.0,
                dof,
                poses,
                root_orient,
                trans,
            }
        })
        .collect()
}
