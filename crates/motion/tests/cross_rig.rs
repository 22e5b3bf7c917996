//! Cross-rig agreement on real data: the same CMU captures in the mb31, daz and cc rigs.
//!
//! Two figures per pair of rigs (issue 19). *Raw*: MPJRE between the two conversions' local rotations
//! at the best lag. *Offset-removed*: the same after removing, per joint, one constant rotation applied
//! on the right, `L_b(t) ~ L_a(t) C_j`, with `C_j` the rotation nearest (in the Frobenius norm) the
//! mean of `L_a(t)^T L_b(t)` over the clip. The rigs' rest skeletons point some segments away from
//! each other by a constant (daz's forearm about 20 deg from mb31's), which a segment-preserving
//! conversion keeps; `C_j` absorbs that constant, so what remains is the conversion's disagreement.

mod common;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::canonicalize_bvh;
use wbwam_motion::rig::detect;
use wbwam_motion::rotation::{mat_mul, transpose, Mat3};
use wbwam_motion::{mpjre_degrees, CanonicalMotion, Quat};

/// The rotation nearest `m` (the orthogonal factor of its polar decomposition), by Newton's
/// iteration `X <- (X + X^-T) / 2`, which converges quadratically from `m` scaled to unit norm.
fn nearest_rotation(m: Mat3) -> Quat {
    let frob = m.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    let mut x = m.map(|r| r.map(|v| v / frob));
    for _ in 0..50 {
        let inv_t = transpose(inverse(x));
        let next: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| 0.5 * (x[i][j] + inv_t[i][j])));
        let change: f64 = next.iter().flatten().zip(x.iter().flatten()).map(|(a, b)| (a - b).abs()).sum();
        x = next;
        if change < 1e-14 {
            break;
        }
    }
    Quat::from_matrix(x)
}

fn inverse(m: Mat3) -> Mat3 {
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    // The adjugate is the transposed cofactor matrix.
    std::array::from_fn(|i| std::array::from_fn(|j| c(j, i) / det))
}

/// Per joint (21), mean geodesic angle in degrees between `a` (from frame `sa`) and `b` (from `sb`)
/// over `n` frames: raw, and with the per-joint constant `C_j` removed.
fn per_joint(a: &CanonicalMotion, b: &CanonicalMotion, sa: usize, sb: usize, n: usize) -> ([f64; 21], [f64; 21]) {
    let (mut raw, mut removed) = ([0.0; 21], [0.0; 21]);
    for j in 0..21 {
        let mut mean = [[0.0; 3]; 3];
        for k in 0..n {
            let p = mat_mul(transpose(a.joint_quat(sa + k, j).to_matrix()), b.joint_quat(sb + k, j).to_matrix());
            for (row, prow) in mean.iter_mut().zip(p) {
                for (v, pv) in row.iter_mut().zip(prow) {
                    *v += pv / n as f64;
                }
            }
        }
        let c = nearest_rotation(mean);
        for k in 0..n {
            let (qa, qb) = (a.joint_quat(sa + k, j), b.joint_quat(sb + k, j));
            raw[j] += qa.angle_to(qb).to_degrees() / n as f64;
            removed[j] += (qa * c).angle_to(qb).to_degrees() / n as f64;
        }
    }
    (raw, removed)
}

/// Frames of `a` and `b` overlapping at `lag` (b shifted against a): `(start in a, start in b, n)`.
fn overlap(a: &CanonicalMotion, b: &CanonicalMotion, lag: i64) -> (usize, usize, usize) {
    let (sa, sb) = if lag >= 0 { (0usize, lag as usize) } else { ((-lag) as usize, 0usize) };
    (sa, sb, (a.frames().saturating_sub(sa)).min(b.frames().saturating_sub(sb)))
}

#[test]
fn nearest_rotation_recovers_a_rotation_from_a_noisy_mean() {
    let c = Quat::from_axis_angle([0.3, -0.8, 0.5]);
    let mut mean = [[0.0; 3]; 3];
    // The mean of c turned by +-0.2 rad about x: c R_x(0.2) and c R_x(-0.2) average to c times a
    // matrix that is not a rotation (shrunk in y and z); its nearest rotation is c.
    for s in [0.2, -0.2] {
        let m = (c * Quat::from_axis_angle([s, 0.0, 0.0])).to_matrix();
        for (row, mrow) in mean.iter_mut().zip(m) {
            for (v, mv) in row.iter_mut().zip(mrow) {
                *v += mv / 2.0;
            }
        }
    }
    assert!(nearest_rotation(mean).angle_to(c) < 1e-9);
}

/// MPJRE between two motions at the best lag within +-`max_lag` frames (b shifted against a).
fn best_lag_mpjre(a: &CanonicalMotion, b: &CanonicalMotion, max_lag: i64) -> (f64, i64) {
    let mut best = (f64::INFINITY, 0);
    for lag in -max_lag..=max_lag {
        let (sa, sb, n) = overlap(a, b, lag);
        if n < 30 {
            continue;
        }
        let e = mpjre_degrees(&a.poses[sa * 63..(sa + n) * 63], &b.poses[sb * 63..(sb + n) * 63]);
        if e < best.0 {
            best = (e, lag);
        }
    }
    best
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn same_capture_agrees_across_rigs() {
    let Some(root) = common::shared_data() else { return };
    let list = std::fs::read_to_string(root.join("cmu/shared_trials_mb31_daz_cc.txt")).unwrap();
    let trials: Vec<&str> = list.split_whitespace().filter(|t| t.contains('_')).collect();
    assert_eq!(trials.len(), 20);
    let load = |rig: &str, t: &str| {
        let bvh = Bvh::read(&root.join(format!("cmu/{rig}/{t}.bvh.gz"))).unwrap();
        let profile = detect(&bvh).unwrap();
        canonicalize_bvh(&bvh, profile, 30.0).unwrap().motion
    };
    // Pairs (a, b, largest lag searched): cc's takes are cut differently, hence its wider search.
    const PAIRS: [(&str, usize, usize, i64); 3] = [("mb31-daz", 0, 1, 15), ("mb31-cc", 0, 2, 60), ("daz-cc", 1, 2, 60)];
    let mut raw = vec![vec![]; 3];
    let mut removed = vec![vec![]; 3];
    let mut joints = [[[0.0f64; 21]; 2]; 3];
    for t in &trials {
        let motions = [load("mb31", t), load("daz", t), load("cc", t)];
        let mut line = format!("{t}:");
        for (p, &(name, ia, ib, max_lag)) in PAIRS.iter().enumerate() {
            let (a, b) = (&motions[ia], &motions[ib]);
            let (e, lag) = best_lag_mpjre(a, b, max_lag);
            let (sa, sb, n) = overlap(a, b, lag);
            let (r, o) = per_joint(a, b, sa, sb, n);
            let (mr, mo) = (r.iter().sum::<f64>() / 21.0, o.iter().sum::<f64>() / 21.0);
            // The per-joint means average to the MPJRE at that lag (a check of `per_joint`).
            assert!((mr - e).abs() < 1e-3, "{t} {name}: {mr} vs {e}");
            for j in 0..21 {
                joints[p][0][j] += r[j] / trials.len() as f64;
                joints[p][1][j] += o[j] / trials.len() as f64;
            }
            raw[p].push(mr);
            removed[p].push(mo);
            line += &format!("  {name} {mr:.2} -> {mo:.2} (lag {lag})");
        }
        println!("{line}");
    }
    let names = &wbwam_motion::skeleton::JOINT_NAMES[1..];
    println!("{:>15}  {:>17}  {:>17}  {:>17}", "joint, deg", "mb31-daz raw/rem", "mb31-cc raw/rem", "daz-cc raw/rem");
    for j in 0..21 {
        let cells: Vec<String> = (0..3).map(|p| format!("{:>8.2} {:>8.2}", joints[p][0][j], joints[p][1][j])).collect();
        println!("{:>15}  {}", names[j], cells.join("  "));
    }
    let medians: Vec<(f64, f64)> = (0..3).map(|p| (median(raw[p].clone()), median(removed[p].clone()))).collect();
    for (p, (r, o)) in medians.iter().enumerate() {
        println!("median MPJRE {}: raw {r:.2} deg, offset-removed {o:.2} deg", PAIRS[p].0);
    }
    let [(md, md_o), (mc, mc_o), (dc, dc_o)] = [medians[0], medians[1], medians[2]];
    // Raw: the rigs' own skeletons disagree on segment directions in the same frame (daz forearm
    // ~20 deg, collars ~27 deg from mb31), which a segment-preserving conversion keeps; this bound
    // guards the figures reached (README, "Cross-rig agreement").
    assert!(md < 17.0 && mc < 19.0 && dc < 21.0, "cross-rig raw medians regressed: {md:.2} / {mc:.2} / {dc:.2} deg");
    // Offset-removed: the targets.
    assert!(md_o < 5.0 && mc_o < 7.0, "offset-removed medians {md_o:.2} (mb31-daz, target 5) / {mc_o:.2} (mb31-cc, target 7) deg; daz-cc {dc_o:.2}");
}
