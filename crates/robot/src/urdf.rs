//! URDF loader: `<robot>` links and joints as a [`RobotModel`].
//!
//! Each `<link>` becomes a body; the joint whose `<child>` it is gives its pose in the parent link
//! (`<origin xyz rpy>`, rpy = fixed-axis roll, pitch, yaw: `R = Rz(yaw) Ry(pitch) Rx(roll)`) and, for
//! `revolute` and `continuous` joints, its hinge (`<axis xyz>`, default `1 0 0`, in the child frame;
//! `<limit lower upper>` for revolute, none for continuous). `fixed` joints make jointless bodies.
//! The tree is built from the root link (the one link that is no joint's child), depth-first, each
//! link's children in the order their joints appear in the file: for Unitree's files this is the
//! MJCF depth-first order, so joint `i` is MuJoCo `qpos[7 + i]`.
//!
//! A URDF has no free joint element. Humanoid URDFs describe a floating-base robot, so the model is
//! always `floating_base = true` with the root link at the identity pose; a `floating` joint from the
//! root link (the `world` link some exporters add) says so explicitly, and that link is dropped.
//! `prismatic` and `planar` joints are refused with [`ModelError::Invalid`]; `<mimic>` is read as an
//! independent joint, with a warning. Unknown elements are ignored with one warning per element name.

use std::collections::HashMap;
use std::path::Path;

use roxmltree::Node;
use wbwam_motion::rotation::normalized;
use wbwam_motion::{Axis, EulerOrder, Quat, Vec3};

use crate::model::{Body, BodyKind, Joint, ModelError, RobotModel};
use crate::xml::{elements, file_stem, parse_xml, Unknown, Xml};

/// Loads a URDF file.
pub fn load(path: &Path) -> Result<RobotModel, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.to_path_buf(), source })?;
    parse_str(&text, path)
}

/// The kind of a URDF joint this loader accepts.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Hinge,
    Fixed,
    Floating,
}

/// A parsed `<joint>`.
struct UJoint<'a, 'i> {
    node: Node<'a, 'i>,
    name: &'a str,
    kind: Kind,
    parent: usize,
    child: usize,
    pos: Vec3,
    quat: Quat,
    axis: Vec3,
    range: Option<[f64; 2]>,
}

/// Parses URDF text; `origin` is the path errors and warnings name.
pub fn parse_str(text: &str, origin: &Path) -> Result<RobotModel, ModelError> {
    let doc = parse_xml(text, origin)?;
    let xml = Xml { doc: &doc, path: origin };
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(xml.invalid(root, format!("the root element is <{}>, expected <robot>", root.tag_name().name())));
    }
    let mut warnings = Vec::new();
    let mut unknown = Unknown::default();

    // Links first: joints may name links defined after them.
    let mut links: Vec<(&str, Node)> = Vec::new();
    let mut link_index = HashMap::new();
    let mut joint_nodes = Vec::new();
    for c in elements(root) {
        match c.tag_name().name() {
            "link" => {
                let name = c.attribute("name").ok_or_else(|| xml.invalid(c, "<link> without a `name`"))?;
                if link_index.insert(name, links.len()).is_some() {
                    return Err(xml.invalid(c, format!("link name `{name}` is used twice")));
                }
                links.push((name, c));
                for e in elements(c) {
                    if !matches!(e.tag_name().name(), "inertial" | "visual" | "collision") {
                        unknown.note(&xml, e);
                    }
                }
            }
            "joint" => joint_nodes.push(c),
            "material" | "transmission" | "gazebo" | "mujoco" => {}
            _ => unknown.note(&xml, c),
        }
    }

    let mut joints: Vec<UJoint> = Vec::new();
    let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
    for j in joint_nodes {
        let name = j.attribute("name").ok_or_else(|| xml.invalid(j, "<joint> without a `name`"))?;
        if joints.iter().any(|o| o.name == name) {
            return Err(xml.invalid(j, format!("joint name `{name}` is used twice")));
        }
        let ty = j.attribute("type").ok_or_else(|| xml.invalid(j, format!("joint `{name}` has no `type`")))?;
        let kind = match ty {
            "revolute" | "continuous" => Kind::Hinge,
            "fixed" => Kind::Fixed,
            "floating" => Kind::Floating,
            "prismatic" | "planar" => {
                return Err(xml.invalid(
                    j,
                    format!(
                    "joint `{name}` is {ty}: only revolute, continuous, fixed and a floating root joint are supported"
                ),
                ))
            }
            _ => return Err(xml.invalid_attr(j, "type", format!("unknown joint type `{ty}`"))),
        };
        let mut ends = [None, None];
        let (mut pos, mut quat, mut axis, mut range) = ([0.0; 3], Quat::IDENTITY, [1.0, 0.0, 0.0], None);
        let mut has_limit = false;
        for e in elements(j) {
            match e.tag_name().name() {
                end @ ("parent" | "child") => {
                    let link =
                        e.attribute("link").ok_or_else(|| xml.invalid(e, format!("<{end}> without a `link`")))?;
                    let &k = link_index.get(link).ok_or_else(|| {
                        xml.invalid(e, format!("joint `{name}` names {end} link `{link}`, which is not defined"))
                    })?;
                    ends[usize::from(end == "child")] = Some(k);
                }
                "origin" => {
                    if e.has_attribute("xyz") {
                        pos = xml.numbers::<3>(e, "xyz")?;
                    }
                    if e.has_attribute("rpy") {
                        let [roll, pitch, yaw] = xml.numbers::<3>(e, "rpy")?;
                        quat = Quat::from_euler(EulerOrder([Axis::Z, Axis::Y, Axis::X]), [yaw, pitch, roll]);
                    }
                }
                // Exporters write `0 0 0` axes on fixed joints, where the axis means nothing.
                "axis" if kind == Kind::Hinge => {
                    if e.has_attribute("xyz") {
                        axis = normalized(xml.numbers::<3>(e, "xyz")?)
                            .ok_or_else(|| xml.invalid_attr(e, "xyz", "the joint axis is zero"))?;
                    }
                }
                "axis" => {}
                "limit" => {
                    has_limit = true;
                    let read = |attr: &str| -> Result<f64, ModelError> {
                        if e.has_attribute(attr) {
                            Ok(xml.numbers::<1>(e, attr)?[0])
                        } else {
                            Ok(0.0)
                        }
                    };
                    let (lo, hi) = (read("lower")?, read("upper")?);
                    if lo > hi {
                        return Err(xml.invalid(e, format!("joint `{name}` limit {lo} .. {hi} is empty")));
                    }
                    if ty == "revolute" {
                        range = Some([lo, hi]);
                    }
                }
                "mimic" => warnings
                    .push(format!("line {}: joint `{name}` mimics another joint: read as independent", xml.line(e))),
                "dynamics" | "calibration" | "safety_controller" => {}
                _ => unknown.note(&xml, e),
            }
        }
        if ty == "revolute" && !has_limit {
            return Err(xml.invalid(j, format!("revolute joint `{name}` has no <limit> (URDF requires one)")));
        }
        let [Some(parent), Some(child)] = ends else {
            return Err(xml.invalid(j, format!("joint `{name}` needs a <parent> and a <child> link")));
        };
        if parent == child {
            return Err(xml.invalid(j, format!("joint `{name}` connects link `{}` to itself", links[child].0)));
        }
        if let Some(other) = parent_joint[child] {
            return Err(xml.invalid(
                j,
                format!("link `{}` is the child of two joints, `{}` and `{name}`", links[child].0, joints[other].name),
            ));
        }
        parent_joint[child] = Some(joints.len());
        joints.push(UJoint { node: j, name, kind, parent, child, pos, quat, axis, range });
    }

    let roots: Vec<usize> = (0..links.len()).filter(|&l| parent_joint[l].is_none()).collect();
    let root_link = match roots.as_slice() {
        [r] => *r,
        [] if links.is_empty() => return Err(xml.invalid(root, "the robot has no <link>")),
        [] => return Err(xml.invalid(root, "every link is some joint's child: the joints form a cycle")),
        several => {
            let names: Vec<String> =
                several.iter().map(|&l| format!("`{}` (line {})", links[l].0, xml.line(links[l].1))).collect();
            return Err(xml.invalid(root, format!("several root links (no joint's child): {}", names.join(", "))));
        }
    };
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for (k, jt) in joints.iter().enumerate() {
        children[jt.parent].push(k);
    }

    // A floating joint is allowed only as the root link's one joint; its child is the robot's base.
    let mut base = root_link;
    for jt in &joints {
        if jt.kind == Kind::Floating {
            if jt.parent != root_link || children[root_link].len() != 1 {
                return Err(xml.invalid(
                    jt.node,
                    format!("floating joint `{}` is supported only as the single joint of the root link", jt.name),
                ));
            }
            base = jt.child;
        }
    }

    let mut bodies = vec![Body {
        name: links[base].0.to_string(),
        parent: None,
        pos: [0.0; 3],
        quat: Quat::IDENTITY,
        joint: None,
        kind: BodyKind::Link,
    }];
    let mut model_joints = Vec::new();
    let mut reached = vec![false; links.len()];
    reached[root_link] = true;
    reached[base] = true;
    // Depth-first with an explicit stack of (joint, parent body); children pushed in reverse so they
    // come off the stack in file order.
    let mut stack: Vec<(usize, usize)> = children[base].iter().rev().map(|&k| (k, 0)).collect();
    while let Some((k, parent_body)) = stack.pop() {
        let jt = &joints[k];
        let index = bodies.len();
        let joint = (jt.kind == Kind::Hinge).then(|| {
            model_joints.push(Joint {
                name: jt.name.to_string(),
                body: index,
                axis: jt.axis,
                anchor: [0.0; 3],
                range: jt.range,
            });
            model_joints.len() - 1
        });
        bodies.push(Body {
            name: links[jt.child].0.to_string(),
            parent: Some(parent_body),
            pos: jt.pos,
            quat: jt.quat,
            joint,
            kind: BodyKind::Link,
        });
        reached[jt.child] = true;
        stack.extend(children[jt.child].iter().rev().map(|&c| (c, index)));
    }
    if let Some(l) = (0..links.len()).find(|&l| !reached[l]) {
        return Err(xml.invalid(links[l].1, format!("link `{}` is not connected to the root link", links[l].0)));
    }

    warnings.extend(unknown.lines());
    let name = root.attribute("name").map(String::from).unwrap_or_else(|| file_stem(origin));
    let model = RobotModel { name, bodies, joints: model_joints, floating_base: true, warnings };
    model.validate().map_err(|m| xml.invalid(root, m.to_string()))?;
    Ok(model)
}
