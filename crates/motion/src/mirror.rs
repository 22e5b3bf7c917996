//! Left-right mirroring through the body's sagittal plane: the motion a person would make in a
//! mirror, used as a training augmentation (it adds no hours of capture).
//!
//! The canonical world has the body's left along +X ([`crate::skeleton`]), so the sagittal plane
//! is x = 0 and the reflection is `M = diag(-1, 1, 1)`. A rotation `R` becomes `M R M`; for an
//! axis-angle vector `r` that is `det(M) M r = (r_x, -r_y, -r_z)` (a reflection flips the sense of
//! rotation). Every local rotation is mirrored so and moved to its joint's partner (`left_hip` <->
//! `right_hip`, ...; the spine, neck and head are their own partners). The rest skeleton is
//! symmetric under `M`, so forward kinematics of the mirrored clip gives the original's joint
//! positions reflected, left and right swapped. Root orientation is mirrored like a local rotation
//! and root translation becomes `(-x, y, z)`. Mirroring twice is the identity, exactly: it only
//! permutes floats and flips signs.

use crate::motion::CanonicalMotion;
use crate::skeleton::{NUM_SKELETON_JOINTS, POSE_DIM};

/// Each skeleton joint's mirror partner (pelvis first, [`crate::skeleton::JOINT_NAMES`] order).
pub const MIRROR_PARTNER: [usize; NUM_SKELETON_JOINTS] = [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20];

/// The mirror image of one axis-angle rotation: `(x, -y, -z)`.
#[inline]
pub fn mirror_rotation(r: [f32; 3]) -> [f32; 3] {
    [r[0], -r[1], -r[2]]
}

/// Where dimension `k` of the 63-D goes in the mirror image, and its sign there: joint `k / 3`
/// moves to its partner, component x keeps its sign, y and z flip.
#[inline]
pub fn mirrored_dim(k: usize) -> (usize, f32) {
    let (j, c) = (k / 3, k % 3);
    (3 * (MIRROR_PARTNER[j + 1] - 1) + c, if c == 0 { 1.0 } else { -1.0 })
}

/// Writes the mirror image of one frame's 63-D `pose` into `out` (both 63 floats).
pub fn mirror_pose(pose: &[f32], out: &mut [f32]) {
    assert!(pose.len() == POSE_DIM && out.len() == POSE_DIM, "a pose is {POSE_DIM} floats");
    for (k, &v) in pose.iter().enumerate() {
        let (to, sign) = mirrored_dim(k);
        out[to] = sign * v;
    }
}

/// Mirrors frames `(T, 63)` in place.
pub fn mirror_poses_in_place(poses: &mut [f32]) {
    let mut frame = [0.0f32; POSE_DIM];
    for f in poses.chunks_exact_mut(POSE_DIM) {
        frame.copy_from_slice(f);
        mirror_pose(&frame, f);
    }
}

impl CanonicalMotion {
    /// The mirror image of the whole motion: poses, root orientation and root translation.
    pub fn mirrored(&self) -> CanonicalMotion {
        let mut poses = self.poses.clone();
        mirror_poses_in_place(&mut poses);
        let root_orient = self.root_orient.chunks_exact(3).flat_map(|r| mirror_rotation([r[0], r[1], r[2]])).collect();
        let trans = self.trans.chunks_exact(3).flat_map(|t| [-t[0], t[1], t[2]]).collect();
        CanonicalMotion { fps: self.fps, poses, root_orient, trans }
    }
}

/// The text of a mirrored clip: `left` and `right` swapped (as words and as the head of words
/// such as `leftward`, `right-hand`, `walk_left`), `clockwise` and `counterclockwise` (or
/// `anti-clockwise`) swapped; case is kept (`Left` -> `Right`, `LEFT` -> `RIGHT`).
pub fn mirror_text(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 8);
    let mut rest = text;
    while let Some(start) = rest.find(|c: char| c.is_ascii_alphabetic()) {
        out.push_str(&rest[..start]);
        let word_len = rest[start..].find(|c: char| !c.is_ascii_alphabetic()).unwrap_or(rest.len() - start);
        let word = &rest[start..start + word_len];
        let mirrored = mirror_word(word, &mut out);
        out.push_str(&mirrored);
        rest = &rest[start + word_len..];
    }
    out.push_str(rest);
    out
}

/// Endings after `left`/`right` that keep the word a side (`leftward`, `righthanded`, ...).
const SIDE_ENDINGS: [&str; 9] = ["", "s", "ward", "wards", "hand", "handed", "most", "side", "foot"];

/// One run of ASCII letters mirrored; `before` is the text written so far (a `counter-` or
/// `anti-` in front of `clockwise` is taken back out of it).
fn mirror_word(word: &str, before: &mut String) -> String {
    let lower = word.to_ascii_lowercase();
    for (side, other) in [("left", "right"), ("right", "left")] {
        if let Some(ending) = lower.strip_prefix(side) {
            if SIDE_ENDINGS.contains(&ending) {
                return same_case(word, &format!("{other}{}", &word[side.len()..]));
            }
        }
    }
    match lower.as_str() {
        "counterclockwise" | "anticlockwise" => same_case(word, "clockwise"),
        "clockwise" => {
            let b = before.as_bytes();
            for prefix in ["counter-", "anti-"] {
                if b.len() >= prefix.len() && b[b.len() - prefix.len()..].eq_ignore_ascii_case(prefix.as_bytes()) {
                    before.truncate(before.len() - prefix.len());
                    return word.to_string();
                }
            }
            same_case(word, "counterclockwise")
        }
        _ => word.to_string(),
    }
}

/// `to` in the case pattern of `like`: all upper, capitalized, or as written.
fn same_case(like: &str, to: &str) -> String {
    let upper = like.len() > 1 && like.chars().all(|c| c.is_ascii_uppercase());
    if upper {
        return to.to_ascii_uppercase();
    }
    let mut out = to.to_ascii_lowercase();
    if like.starts_with(|c: char| c.is_ascii_uppercase()) {
        out[..1].make_ascii_uppercase();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::{Quat, Vec3};
    use crate::skeleton::JOINT_NAMES;

    /// A clip of 40 frames with large rotations on every joint and a moving, turning root.
    fn clip() -> CanonicalMotion {
        let frames = 40;
        let mut m = CanonicalMotion::with_capacity(30.0, frames);
        for t in 0..frames {
            for k in 0..POSE_DIM {
                m.poses.push(0.9 * ((t * 7 + k * 13) as f32 * 0.11).sin());
            }
            let s = t as f32 * 0.05;
            m.root_orient.extend([0.3 * s.sin(), 1.2 * s, 0.2 * s.cos()]);
            m.trans.extend([0.4 * s, 0.9 + 0.05 * s.sin(), -0.7 * s]);
        }
        m
    }

    #[test]
    fn partners_swap_left_and_right_by_name() {
        for (j, name) in JOINT_NAMES.iter().enumerate() {
            let swapped = if let Some(r) = name.strip_prefix("left_") {
                format!("right_{r}")
            } else if let Some(r) = name.strip_prefix("right_") {
                format!("left_{r}")
            } else {
                name.to_string()
            };
            assert_eq!(JOINT_NAMES[MIRROR_PARTNER[j]], swapped, "partner of {name}");
        }
    }

    #[test]
    fn mirroring_twice_is_the_identity() {
        let m = clip();
        let twice = m.mirrored().mirrored();
        for (a, b) in m.poses.iter().chain(&m.root_orient).chain(&m.trans).zip(twice.poses.iter().chain(&twice.root_orient).chain(&twice.trans)) {
            assert!((a - b).abs() <= 1e-6, "{a} vs {b}");
        }
        assert_ne!(m.mirrored(), m, "mirroring changes an asymmetric clip");
    }

    #[test]
    fn mirrored_joint_positions_are_the_originals_reflected_with_sides_swapped() {
        let m = clip();
        let mirrored = m.mirrored();
        let reflect = |p: Vec3| [-p[0], p[1], p[2]];
        let mut worst = 0.0f64;
        for t in 0..m.frames() {
            let (orig, mir) = (m.joint_positions(t), mirrored.joint_positions(t));
            for j in 0..NUM_SKELETON_JOINTS {
                let want = reflect(orig[MIRROR_PARTNER[j]]);
                for k in 0..3 {
                    worst = worst.max((mir[j][k] - want[k]).abs());
                }
            }
        }
        assert!(worst < 1e-5, "worst joint position difference {worst} m");
        // Mirroring is not a no-op on positions either: the left wrist leaves its place.
        let (a, b) = (m.joint_positions(5)[20], mirrored.joint_positions(5)[20]);
        assert!((a[0] - b[0]).abs() + (a[2] - b[2]).abs() > 0.05, "{a:?} vs {b:?}");
    }

    #[test]
    fn a_mirrored_rotation_is_the_reflection_conjugate() {
        // M R M for M = diag(-1, 1, 1), built from matrices, equals the axis-angle rule.
        let r = [0.4f32, -1.1, 0.7];
        let q = Quat::from_axis_angle(r.map(f64::from)).to_matrix();
        let mut want = q;
        for i in 0..3 {
            for j in 0..3 {
                let s = if (i == 0) != (j == 0) { -1.0 } else { 1.0 };
                want[i][j] = s * q[i][j];
            }
        }
        let got = Quat::from_axis_angle(mirror_rotation(r).map(f64::from)).to_matrix();
        for i in 0..3 {
            for j in 0..3 {
                assert!((got[i][j] - want[i][j]).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn a_texts_sides_are_swapped() {
        assert_eq!(mirror_text("walk left, happy style"), "walk right, happy style");
        assert_eq!(mirror_text("Right hand waves, then the LEFT"), "Left hand waves, then the RIGHT");
        assert_eq!(mirror_text("turn_right to the leftward side"), "turn_left to the rightward side");
        assert_eq!(mirror_text("spin clockwise, then counter-clockwise"), "spin counterclockwise, then clockwise");
        assert_eq!(mirror_text("anticlockwise"), "clockwise");
        assert_eq!(mirror_text("a bright frightening leftover"), "a bright frightening leftover");
        assert_eq!(mirror_text(""), "");
        for t in ["walk left, happy style", "kick with the right foot", "turn counterclockwise"] {
            assert_eq!(mirror_text(&mirror_text(t)), t, "{t}");
        }
    }
}
