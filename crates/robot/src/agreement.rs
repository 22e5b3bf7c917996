//! Agreement of two joint trajectories of the same robot, per joint group: how a retarget compares
//! with another retarget of the same clip (Unitree's own, GMR's).

/// Joint groups, by joint name: legs (hip, knee, ankle), waist (waist, torso), arms (the rest).
pub fn joint_group(name: &str) -> &'static str {
    if ["hip", "knee", "ankle"].iter().any(|k| name.contains(k)) {
        "legs"
    } else if name.contains("waist") || name.contains("torso") {
        "waist"
    } else {
        "arms"
    }
}

/// The groups in report order.
pub const GROUPS: [&str; 3] = ["legs", "waist", "arms"];

/// Agreement of one joint group.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GroupAgreement {
    /// Group name.
    pub group: String,
    /// Joints in the group.
    pub joints: usize,
    /// Mean absolute joint-angle difference over frames and joints, degrees.
    pub mean_abs_deg: f64,
    /// Pearson correlation per joint over time, averaged over the group's joints (joints constant
    /// in either trajectory are left out; NaN if all are).
    pub correlation: f64,
}

/// The groups as a text table (two-space indent), for reports.
pub fn agreement_table(groups: &[GroupAgreement]) -> String {
    let mut s = format!("  {:<6} {:>6} {:>10} {:>12}\n", "group", "joints", "|diff| deg", "correlation");
    for g in groups {
        s += &format!("  {:<6} {:>6} {:>10.2} {:>12.3}\n", g.group, g.joints, g.mean_abs_deg, g.correlation);
    }
    s
}

/// Pearson correlation of two equally long series; `None` when either is constant.
pub fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len().min(b.len());
    if n < 2 {
        return None;
    }
    let (ma, mb) = (a[..n].iter().sum::<f64>() / n as f64, b[..n].iter().sum::<f64>() / n as f64);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (x, y) = (a[i] - ma, b[i] - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa < 1e-18 || sbb < 1e-18 {
        return None;
    }
    Some(sab / (saa * sbb).sqrt())
}

/// Per-group agreement of `ours` and `theirs`, both `[frame][joint]` in the order of `names`
/// (radians). Uses the first `min(len)` frames.
pub fn agreement(names: &[String], ours: &[Vec<f64>], theirs: &[Vec<f64>]) -> Vec<GroupAgreement> {
    let n = ours.len().min(theirs.len());
    GROUPS
        .iter()
        .map(|group| {
            let joints: Vec<usize> = (0..names.len()).filter(|&j| joint_group(&names[j]) == *group).collect();
            let mut abs = 0.0;
            let mut corr = Vec::new();
            for &j in &joints {
                let a: Vec<f64> = ours[..n].iter().map(|f| f[j]).collect();
                let b: Vec<f64> = theirs[..n].iter().map(|f| f[j]).collect();
                abs += a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f64>();
                corr.extend(pearson(&a, &b));
            }
            GroupAgreement {
                group: group.to_string(),
                joints: joints.len(),
                mean_abs_deg: (abs / (n * joints.len()).max(1) as f64).to_degrees(),
                correlation: if corr.is_empty() { f64::NAN } else { corr.iter().sum::<f64>() / corr.len() as f64 },
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearson_of_known_series() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((pearson(&a, &[2.0, 4.0, 6.0, 8.0]).unwrap() - 1.0).abs() < 1e-12);
        assert!((pearson(&a, &[4.0, 3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        // Independently: r of (1,2,3,4) and (1,3,2,4) is 0.8.
        assert!((pearson(&a, &[1.0, 3.0, 2.0, 4.0]).unwrap() - 0.8).abs() < 1e-12);
        assert_eq!(pearson(&a, &[1.0; 4]), None);
    }

    #[test]
    fn groups_and_offsets() {
        let names: Vec<String> = ["left_knee_joint", "waist_yaw_joint", "left_elbow_joint"].iter().map(|s| s.to_string()).collect();
        let ours: Vec<Vec<f64>> = (0..10).map(|t| vec![t as f64 * 0.1, 0.0, (t as f64).sin()]).collect();
        // Theirs: knee offset by 0.1 rad, elbow equal.
        let theirs: Vec<Vec<f64>> = ours.iter().map(|f| vec![f[0] + 0.1, f[1], f[2]]).collect();
        let g = agreement(&names, &ours, &theirs);
        assert_eq!(g[0].group, "legs");
        assert!((g[0].mean_abs_deg - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((g[0].correlation - 1.0).abs() < 1e-12);
        assert!(g[1].correlation.is_nan(), "a constant joint has no correlation");
        assert_eq!(g[2].mean_abs_deg, 0.0);
    }
}
