//! A hand-written test body: a Mixamo-named hierarchy of adult proportions (centimetres, Y up,
//! facing +Z, left +X) in a T- or A-pose, with the bones a real export carries besides the 22 the
//! canonical skeleton needs (an in-line forearm twist bone, three fingers, eyes, head-top and toe-end
//! joints), a clip that bends every limb, and the transforms the tests compare: renaming every
//! joint, turning the whole world (a Z-up file), turning only the zero pose (a body lying in its
//! zero pose that stands in the motion).

#![allow(dead_code)]

use std::path::Path;

use wbwam_motion::bvh::Bvh;
use wbwam_motion::rotation::{add, norm, scale, Vec3};
use wbwam_motion::{Axis, EulerOrder, Quat};

/// One bone: name, parent index, offset from the parent, End Site offset for leaves.
#[derive(Clone, Debug)]
pub struct Bone {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: Vec3,
    pub end_site: Option<Vec3>,
}

/// A hierarchy and its motion: per frame the root position and every bone's local rotation.
#[derive(Clone, Debug)]
pub struct Body {
    pub bones: Vec<Bone>,
    pub root_pos: Vec<Vec3>,
    pub local: Vec<Vec<Quat>>,
}

/// The arms' drop below horizontal in the zero pose: 0 for a T-pose, 45 degrees for an A-pose.
#[derive(Clone, Copy, Debug)]
pub enum Stance {
    T,
    A,
}

const ZXY: EulerOrder = EulerOrder([Axis::Z, Axis::X, Axis::Y]);

/// Adds a bone (name, parent, offset, End Site) and returns its index.
type AddBone<'a> = dyn FnMut(&str, Option<usize>, Vec3, Option<Vec3>) -> usize + 'a;

impl Body {
    /// The Mixamo-named body in `stance`, with a `frames`-frame clip: hips and knees flex, elbows
    /// and wrists bend, the forearm twist bone turns about its bone only, the spine, neck and head
    /// nod, the root walks forward and turns.
    pub fn mixamo(stance: Stance, frames: usize) -> Body {
        let drop = match stance {
            Stance::T => 0.0f64,
            Stance::A => 45f64.to_radians(),
        };
        let mut bones: Vec<Bone> = Vec::new();
        let mut add_bone = |name: &str, parent: Option<usize>, offset: Vec3, end_site: Option<Vec3>| {
            bones.push(Bone { name: format!("mixamorig:{name}"), parent, offset, end_site });
            bones.len() - 1
        };
        let hips = add_bone("Hips", None, [0.0, 95.0, 0.0], None);
        let spine = add_bone("Spine", Some(hips), [0.0, 9.0, -1.0], None);
        let spine1 = add_bone("Spine1", Some(spine), [0.0, 11.0, 0.0], None);
        let spine2 = add_bone("Spine2", Some(spine1), [0.0, 12.0, 1.0], None);
        let neck = add_bone("Neck", Some(spine2), [0.0, 14.0, -1.0], None);
        let head = add_bone("Head", Some(neck), [0.0, 10.0, 1.5], None);
        add_bone("HeadTop_End", Some(head), [0.0, 18.0, 1.0], Some([0.0, 0.0, 0.0]));
        for (side, s) in [("Left", 1.0), ("Right", -1.0)] {
            add_bone(&format!("{side}Eye"), Some(head), [3.0 * s, 6.0, 8.0], Some([0.0, 0.0, 2.0]));
        }
        for (side, s) in [("Left", 1.0f64), ("Right", -1.0)] {
            // Along the arm: x out to the side, dropped by `drop`.
            let arm = |len: f64| [s * len * drop.cos(), -len * drop.sin(), 0.0];
            let shoulder = add_bone(&format!("{side}Shoulder"), Some(spine2), [4.0 * s, 11.0, 0.0], None);
            let upper = add_bone(&format!("{side}Arm"), Some(shoulder), [12.0 * s, 0.0, 0.0], None);
            let fore = add_bone(&format!("{side}ForeArm"), Some(upper), arm(27.0), None);
            let roll = add_bone(&format!("{side}ForeArmRoll"), Some(fore), arm(12.0), None);
            let hand = add_bone(&format!("{side}Hand"), Some(roll), arm(13.0), None);
            let finger = |name: &str, first: Vec3, lens: [f64; 2], add_bone: &mut AddBone| {
                let a = add_bone(&format!("{side}Hand{name}1"), Some(hand), first, None);
                let b = add_bone(&format!("{side}Hand{name}2"), Some(a), arm(lens[0]), None);
                add_bone(&format!("{side}Hand{name}3"), Some(b), arm(lens[1]), Some(arm(2.0)));
            };
            let along = |len: f64, side_z: f64| add(arm(len), [0.0, 0.0, side_z]);
            finger("Thumb", add(arm(3.0), [0.0, -1.0, 3.0]), [3.0, 2.5], &mut add_bone);
            finger("Index", along(9.0, 2.0), [3.5, 2.5], &mut add_bone);
            finger("Middle", along(9.5, 0.0), [3.7, 2.6], &mut add_bone);
            let up_leg = add_bone(&format!("{side}UpLeg"), Some(hips), [9.0 * s, -6.0, 0.0], None);
            let leg = add_bone(&format!("{side}Leg"), Some(up_leg), [0.0, -42.0, 0.5], None);
            let foot = add_bone(&format!("{side}Foot"), Some(leg), [0.0, -41.0, -1.0], None);
            let toe = add_bone(&format!("{side}ToeBase"), Some(foot), [0.0, -6.0, 12.0], None);
            add_bone(&format!("{side}Toe_End"), Some(toe), [0.0, 0.0, 6.0], Some([0.0, 0.0, 0.0]));
        }
        let idx = |name: &str| bones.iter().position(|b| b.name == format!("mixamorig:{name}")).expect("bone");
        let mut root_pos = Vec::new();
        let mut local = Vec::new();
        for t in 0..frames {
            let ph = t as f64 / frames.max(1) as f64 * std::f64::consts::TAU;
            let about = |axis: Vec3, deg: f64| Quat::from_axis_angle(scale(axis, deg.to_radians() / norm(axis)));
            let mut q = vec![Quat::IDENTITY; bones.len()];
            q[hips] = about([0.0, 1.0, 0.0], 20.0 * ph.sin()) * about([1.0, 0.0, 0.0], 5.0);
            q[idx("Spine")] = about([1.0, 0.0, 0.0], 6.0 * ph.cos());
            q[idx("Spine1")] = about([0.0, 0.0, 1.0], 4.0 * ph.sin());
            q[idx("Spine2")] = about([0.0, 1.0, 0.0], 8.0 * ph.sin());
            q[idx("Neck")] = about([1.0, 0.0, 0.0], 10.0 * ph.sin());
            q[idx("Head")] = about([0.0, 1.0, 0.0], 15.0 * ph.cos());
            for (side, s) in [("Left", 1.0f64), ("Right", -1.0)] {
                let k = if s > 0.0 { ph } else { ph + std::f64::consts::PI };
                q[idx(&format!("{side}UpLeg"))] = about([1.0, 0.0, 0.0], -25.0 * k.sin()) * about([0.0, 0.0, 1.0], 3.0 * s);
                q[idx(&format!("{side}Leg"))] = about([1.0, 0.0, 0.0], 30.0 + 25.0 * k.cos());
                q[idx(&format!("{side}Foot"))] = about([1.0, 0.0, 0.0], -10.0 * k.sin());
                q[idx(&format!("{side}ToeBase"))] = about([1.0, 0.0, 0.0], 8.0 * k.cos());
                q[idx(&format!("{side}Shoulder"))] = about([0.0, 0.0, 1.0], 5.0 * s);
                q[idx(&format!("{side}Arm"))] = about([0.0, 0.0, 1.0], -s * (40.0 + 10.0 * k.sin())) * about([0.0, 1.0, 0.0], 20.0 * k.sin());
                // Elbows flex forward: about -Y on the left, +Y on the right.
                q[idx(&format!("{side}ForeArm"))] = about([0.0, 1.0, 0.0], -s * (25.0 + 15.0 * k.cos()));
                // The twist bone turns about its own bone (the offset of its child) only.
                let bone = bones[idx(&format!("{side}Hand"))].offset;
                q[idx(&format!("{side}ForeArmRoll"))] = about(bone, 30.0 * k.sin());
                q[idx(&format!("{side}Hand"))] = about([0.0, 0.0, 1.0], 15.0 * k.cos()) * about([0.0, 1.0, 0.0], 10.0);
            }
            root_pos.push([3.0 * ph.sin(), 95.0 + 2.0 * (2.0 * ph).cos(), 40.0 * t as f64 / frames.max(1) as f64]);
            local.push(q);
        }
        Body { bones, root_pos, local }
    }

    /// Index of a bone by its full name.
    pub fn index(&self, name: &str) -> usize {
        self.bones.iter().position(|b| b.name == name).unwrap_or_else(|| panic!("no bone {name}"))
    }

    /// Every bone named `j0`, `j1`, ... in file order: nothing left for a name rule.
    pub fn renamed(&self) -> Body {
        let mut b = self.clone();
        for (i, bone) in b.bones.iter_mut().enumerate() {
            bone.name = format!("j{i}");
        }
        b
    }

    /// The same body and motion in a world turned by `m` (e.g. Y up -> Z up): every offset and
    /// position turned, every local rotation conjugated, so each global rotation is `m G m^-1`.
    pub fn turned_world(&self, m: Quat) -> Body {
        let mut b = self.clone();
        for bone in &mut b.bones {
            bone.offset = m.rotate(bone.offset);
            bone.end_site = bone.end_site.map(|e| m.rotate(e));
        }
        b.root_pos = self.root_pos.iter().map(|p| m.rotate(*p)).collect();
        for q in &mut b.local {
            for r in q.iter_mut() {
                *r = m * *r * m.conj();
            }
        }
        b
    }

    /// The same motion in the same world from a zero pose turned by `l` (lying on its back for a
    /// -90 degree turn about X): offsets turned, every global rotation `G l^-1`, so every frame
    /// stands exactly where it stood.
    pub fn turned_zero_pose(&self, l: Quat) -> Body {
        let mut b = self.clone();
        for bone in &mut b.bones {
            bone.offset = l.rotate(bone.offset);
            bone.end_site = bone.end_site.map(|e| l.rotate(e));
        }
        for q in &mut b.local {
            for (j, r) in q.iter_mut().enumerate() {
                *r = if self.bones[j].parent.is_none() { *r * l.conj() } else { l * *r * l.conj() };
            }
        }
        b
    }

    /// The body as BVH text: root channels `Xposition Yposition Zposition Zrotation Xrotation
    /// Yrotation`, every other joint `Zrotation Xrotation Yrotation`.
    pub fn bvh_text(&self) -> String {
        let mut text = String::from("HIERARCHY\n");
        let mut order = Vec::new();
        let roots: Vec<usize> = (0..self.bones.len()).filter(|&i| self.bones[i].parent.is_none()).collect();
        assert_eq!(roots.len(), 1, "one root");
        self.emit(roots[0], 0, &mut text, &mut order);
        text.push_str(&format!("MOTION\nFrames: {}\nFrame Time: 0.0333333\n", self.local.len()));
        for (t, q) in self.local.iter().enumerate() {
            let mut row: Vec<f64> = self.root_pos[t].to_vec();
            for &j in &order {
                let e = q[j].to_euler(ZXY);
                row.extend(e.iter().map(|a| a.to_degrees()));
            }
            text.push_str(&row.iter().map(|v| format!("{v:.7}")).collect::<Vec<_>>().join(" "));
            text.push('\n');
        }
        text
    }

    fn emit(&self, i: usize, depth: usize, text: &mut String, order: &mut Vec<usize>) {
        let b = &self.bones[i];
        let ind = "  ".repeat(depth);
        let (kw, ch) = if b.parent.is_none() {
            ("ROOT", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        } else {
            ("JOINT", "CHANNELS 3 Zrotation Xrotation Yrotation")
        };
        let o = b.offset;
        text.push_str(&format!("{ind}{kw} {}\n{ind}{{\n{ind}  OFFSET {:.7} {:.7} {:.7}\n{ind}  {ch}\n", b.name, o[0], o[1], o[2]));
        order.push(i);
        let kids: Vec<usize> = (0..self.bones.len()).filter(|&k| self.bones[k].parent == Some(i)).collect();
        if kids.is_empty() {
            let e = b.end_site.unwrap_or([0.0; 3]);
            text.push_str(&format!("{ind}  End Site\n{ind}  {{\n{ind}    OFFSET {:.7} {:.7} {:.7}\n{ind}  }}\n", e[0], e[1], e[2]));
        }
        for k in kids {
            self.emit(k, depth + 1, text, order);
        }
        text.push_str(&format!("{ind}}}\n"));
    }

    /// The body parsed as a BVH file.
    pub fn bvh(&self, name: &str) -> Bvh {
        Bvh::parse(&self.bvh_text(), Path::new(name)).unwrap_or_else(|e| panic!("{name}: the test body does not parse: {e}"))
    }
}
