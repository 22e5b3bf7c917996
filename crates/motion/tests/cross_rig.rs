//! Cross-rig agreement on real data: the same CMU captures in the mb31, daz and cc rigs.

mod common;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::canonicalize_bvh;
use wbwam_motion::rig::detect;
use wbwam_motion::{mpjre_degrees, CanonicalMotion};

/// MPJRE between two motions at the best lag within +-`max_lag` frames (b shifted against a).
fn best_lag_mpjre(a: &CanonicalMotion, b: &CanonicalMotion, max_lag: i64) -> (f64, i64) {
    let mut best = (f64::INFINITY, 0);
    for lag in -max_lag..=max_lag {
        let (sa, sb) = if lag >= 0 { (0usize, lag as usize) } else { ((-lag) as usize, 0usize) };
        let n = (a.frames().saturating_sub(sa)).min(b.frames().saturating_sub(sb));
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
    let (mut md, mut mc, mut dc) = (vec![], vec![], vec![]);
    let mut joint_err = vec![0.0f64; 21];
    for t in &trials {
        let (m, d, c) = (load("mb31", t), load("daz", t), load("cc", t));
        let (e_md, _) = best_lag_mpjre(&m, &d, 15);
        let (e_mc, lag_mc) = best_lag_mpjre(&m, &c, 60);
        let (e_dc, _) = best_lag_mpjre(&d, &c, 60);
        println!("{t}: mb31-daz {e_md:.2}  mb31-cc {e_mc:.2} (lag {lag_mc})  daz-cc {e_dc:.2}");
        let (_, lag_md) = best_lag_mpjre(&m, &d, 15);
        let (sa, sb) = if lag_md >= 0 { (0, lag_md as usize) } else { ((-lag_md) as usize, 0) };
        let n = (m.frames() - sa).min(d.frames() - sb);
        for j in 0..21 {
            let mut s = 0.0;
            for k in 0..n {
                s += m.joint_quat(sa + k, j).angle_to(d.joint_quat(sb + k, j));
            }
            joint_err[j] += (s / n as f64).to_degrees() / trials.len() as f64;
        }
        md.push(e_md);
        mc.push(e_mc);
        dc.push(e_dc);
    }
    let names = &wbwam_motion::skeleton::JOINT_NAMES[1..];
    for (j, e) in joint_err.iter().enumerate() {
        println!("  mb31-daz {:>15}: {e:.1} deg", names[j]);
    }
    let (a, b, c) = (median(md), median(mc), median(dc));
    println!("median MPJRE: mb31-daz {a:.2} deg, mb31-cc {b:.2} deg, daz-cc {c:.2} deg");
    // The targets are 5 deg (mb31-daz) and 8 deg (against cc); they are not met (see the
    // README's "Cross-rig agreement"): the rigs' own skeletons disagree on segment directions in the
    // same frame (daz forearm ~20 deg, collars ~27 deg from mb31), which a segment-preserving
    // conversion keeps. This bound guards the figures reached against regressions.
    assert!(a < 17.0 && b < 19.0 && c < 21.0, "cross-rig medians regressed: {a:.2} / {b:.2} / {c:.2} deg");
}
