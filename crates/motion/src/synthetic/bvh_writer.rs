//! BVH output: the rig's hierarchy and a plan sampled frame by frame, root placed on the ground.

use std::f64::consts::{PI, TAU};

use super::anatomy::Side;
use super::plan::{Ground, Plan, Sample};
use super::rig::*;
use crate::rotation::{add, EulerOrder, Quat, Vec3};

/// Euler angles (radians) of `q` in a Tait-Bryan `order`, chosen among the equivalent triples to be
/// closest to `prev`: both decompositions `(a, b, c)` and `(a + pi, pi - b, c + pi)`, each angle
/// shifted by whole turns. Channel curves then stay continuous through +/-180 degrees and past the
/// middle angle's +/-90, which matters to anything interpolating channels directly.
pub(super) fn euler_near(q: Quat, order: EulerOrder, prev: Option<Vec3>) -> Vec3 {
    let e = q.to_euler(order);
    let Some(prev) = prev else { return e };
    let unwrap = |a: f64, near: f64| a + TAU * ((near - a) / TAU).round();
    let candidates = [e, [e[0] + PI, PI - e[1], e[2] + PI]].map(|c| {
        let u = [unwrap(c[0], prev[0]), unwrap(c[1], prev[1]), unwrap(c[2], prev[2])];
        let cost: f64 = (0..3).map(|k| (u[k] - prev[k]).abs()).sum();
        (cost, u)
    });
    if candidates[1].0 < candidates[0].0 {
        candidates[1].1
    } else {
        candidates[0].1
    }
}

/// `{:.6}`, with negative zero written as zero.
pub(super) fn num(v: f64) -> String {
    let s = format!("{v:.6}");
    if s == "-0.000000" {
        "0.000000".to_string()
    } else {
        s
    }
}

/// Append the BVH hierarchy block of joint `j` and everything below it, indented by `depth` tabs.
pub(super) fn write_hierarchy(rig: &[JointDef], j: usize, depth: usize, out: &mut String) {
    let pad = "\t".repeat(depth);
    let def = &rig[j];
    let offset = def.offset.map(num).join(" ");
    if def.parent.is_none() {
        out.push_str(&format!("{pad}ROOT {}\n{pad}{{\n", def.name));
        out.push_str(&format!("{pad}\tOFFSET {offset}\n"));
        out.push_str(&format!("{pad}\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n"));
    } else {
        out.push_str(&format!("{pad}JOINT {}\n{pad}{{\n", def.name));
        out.push_str(&format!("{pad}\tOFFSET {offset}\n"));
        out.push_str(&format!("{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation\n"));
    }
    for c in (0..rig.len()).filter(|&c| rig[c].parent == Some(j)) {
        write_hierarchy(rig, c, depth + 1, out);
    }
    if let Some(end) = def.end_site {
        out.push_str(&format!("{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {}\n{pad}\t}}\n", end.map(num).join(" ")));
    }
    out.push_str(&format!("{pad}}}\n"));
}

/// Sample `plan` at `fps` for `seconds` (at least one frame), place the root and write the BVH.
pub(super) fn render(rig: &[JointDef], plan: &Plan, seconds: f64, fps: f64) -> String {
    let frames = ((seconds * fps).round() as usize).max(1);
    let mut out = String::from("HIERARCHY\n");
    write_hierarchy(rig, ROOT, 0, &mut out);
    out.push_str(&format!("MOTION\nFrames: {frames}\nFrame Time: {:.7}\n", 1.0 / fps));
    let mut prev: Vec<Option<Vec3>> = vec![None; N_JOINTS];
    for f in 0..frames {
        let Sample { pose, ground } = plan.at(f as f64 / fps);
        let (rot, pos) = forward(rig, &pose, [0.0; 3]);
        // Lowest foot point (heel, ball, toe tip) of either foot rests on the ground.
        let floor = Side::BOTH
            .iter()
            .flat_map(|s| {
                let (foot, toe) = (FOOT[s.i()], TOE[s.i()]);
                let tip = rig[toe].end_site.unwrap_or([0.0; 3]);
                [add(pos[foot], rot[foot].rotate(HEEL)), pos[toe], add(pos[toe], rot[toe].rotate(tip))]
            })
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min);
        let [x, z] = match ground {
            Ground::Travel(xz) => xz,
            Ground::Anchor([ax, az]) => {
                let (l, r) = (pos[FOOT[0]], pos[FOOT[1]]);
                [ax - 0.5 * (l[0] + r[0]), az - 0.5 * (l[2] + r[2])]
            }
        };
        let mut line = vec![num(x), num(-floor), num(z)];
        for (j, q) in pose.iter().enumerate() {
            let order = if j == ROOT { ROOT_ORDER } else { JOINT_ORDER };
            let e = euler_near(*q, order, prev[j]);
            prev[j] = Some(e);
            line.extend(e.iter().map(|a| num(a.to_degrees())));
        }
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    out
}
