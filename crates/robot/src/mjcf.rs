//! MJCF (MuJoCo XML) loader: the kinematic part of a `<mujoco>` file as a [`RobotModel`].
//!
//! Read: `<mujoco model>`, `<compiler angle eulerseq autolimits>` (MuJoCo's defaults: degrees, `xyz`,
//! auto-limits), `<default>` classes with `class`/`childclass` (nested classes inherit, the element's
//! own attribute wins), the `<worldbody>` body tree with `pos` and any one of `quat`, `axisangle`,
//! `euler`, `xyaxes`, `zaxis`, `<frame>` (its pose is folded into the bodies and sites inside it),
//! hinge `<joint>`s (`axis`, `pos` as the anchor, `range`/`limited`, `ref` folded into the body pose so
//! that joint angle 0 is MuJoCo's `qpos = 0`), a `<freejoint>` (or `type="free"`) on the root, and
//! named `<site>`s, which become [`BodyKind::Site`] children of their body. The robot is the first
//! top-level body with a free joint (or the only top-level body); other top-level bodies are skipped
//! with a warning. A fixed-base robot whose top body has a hinge gets a fixed `world` root body.
//!
//! Refused with [`ModelError::Invalid`] naming the line: slide and ball joints, more than one hinge per
//! body, free joints below the root, `<include>`, and elements that generate bodies (`composite`,
//! `flexcomp`, `replicate`, `attach`). Geometry, inertia, actuators, sensors, assets and the other
//! standard elements are ignored silently; an element this loader does not know at all is ignored
//! with one warning per element name. MuJoCo keeps body and site names apart; here they share one
//! namespace, so a site named like a body is renamed `<name>_site`, with a warning (the GMR G1 has a
//! site and a body both named `imu_in_torso`).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use roxmltree::Node;
use wbwam_motion::rotation::{cross, dot, norm, normalized, scale, sub};
use wbwam_motion::{Axis, Quat, Vec3};

use crate::kinematics::Pose;
use crate::model::{Body, BodyKind, Joint, ModelError, RobotModel};
use crate::xml::{elements, file_stem, parse_xml, Unknown, Xml};

/// Loads an MJCF file.
pub fn load(path: &Path) -> Result<RobotModel, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.to_path_buf(), source })?;
    parse_str(&text, path)
}

/// Parses MJCF text; `origin` is the path errors and warnings name (the file it came from, or the
/// path of a built-in model).
pub fn parse_str(text: &str, origin: &Path) -> Result<RobotModel, ModelError> {
    let doc = parse_xml(text, origin)?;
    let xml = Xml { doc: &doc, path: origin };
    let root = doc.root_element();
    if root.tag_name().name() != "mujoco" {
        return Err(xml.invalid(root, format!("the root element is <{}>, expected <mujoco>", root.tag_name().name())));
    }
    let mut unknown = Unknown::default();
    let mut compiler = Compiler::default();
    let mut defaults = Defaults::default();
    let mut worldbodies = Vec::new();
    for c in elements(root) {
        match c.tag_name().name() {
            "compiler" => compiler.read(&xml, c)?,
            "default" => defaults.read(&xml, c, None)?,
            "worldbody" => worldbodies.push(c),
            "include" => return Err(xml.invalid(c, "<include> is not supported: inline the included file")),
            "option" | "size" | "visual" | "statistic" | "extension" | "custom" | "asset" | "contact" | "equality"
            | "tendon" | "actuator" | "sensor" | "keyframe" | "deformable" => {}
            _ => unknown.note(&xml, c),
        }
    }
    defaults.ensure_main();
    if worldbodies.is_empty() {
        return Err(xml.invalid(root, "no <worldbody>"));
    }

    let mut b = Builder {
        xml: &xml,
        compiler,
        defaults,
        bodies: Vec::new(),
        joints: Vec::new(),
        warnings: Vec::new(),
        unknown,
        body_names: HashSet::new(),
        site_names: HashSet::new(),
        joint_names: HashSet::new(),
        unnamed_sites: 0,
    };
    let mut tops = Vec::new();
    for w in worldbodies {
        b.collect_tops(w, Pose::IDENTITY, MAIN, &mut tops)?;
    }
    let mut with_free = Vec::new();
    for (i, t) in tops.iter().enumerate() {
        if b.has_free_joint(t.node, t.childclass)? {
            with_free.push(i);
        }
    }
    let chosen = match (with_free.first(), tops.len()) {
        (Some(&i), _) => i,
        (None, 0) => return Err(xml.invalid(root, "the <worldbody> has no <body>")),
        (None, 1) => 0,
        (None, n) => {
            return Err(xml.invalid(
                tops[0].node,
                format!("{n} top-level bodies and none has a free joint: which one is the robot is ambiguous"),
            ))
        }
    };
    let top = &tops[chosen];
    b.body_names = top
        .node
        .descendants()
        .filter(|n| n.has_tag_name("body"))
        .filter_map(|n| n.attribute("name"))
        .map(String::from)
        .collect();
    b.walk_body(top.node, None, top.offset, top.childclass)?;
    let root_name = b.bodies[0].name.clone();
    for (i, t) in tops.iter().enumerate() {
        if i != chosen {
            let name = t.node.attribute("name").unwrap_or("(unnamed)");
            b.warnings.push(format!(
                "line {}: top-level body `{name}` is not part of the robot rooted at `{root_name}`: skipped",
                xml.line(t.node)
            ));
        }
    }
    if b.unnamed_sites > 0 {
        b.warnings.push(format!("{} unnamed site(s) skipped (a site needs a name to be a target)", b.unnamed_sites));
    }
    let floating_base = b.has_free_joint(top.node, top.childclass)?;
    let mut warnings = b.warnings;
    warnings.extend(b.unknown.lines());
    let name = root.attribute("model").map(String::from).unwrap_or_else(|| file_stem(origin));
    let model = RobotModel { name, bodies: b.bodies, joints: b.joints, floating_base, warnings };
    model.validate().map_err(|m| xml.invalid(root, m.to_string()))?;
    Ok(model)
}

/// The default class every element falls back to.
const MAIN: &str = "main";

/// Orientation attributes; MuJoCo allows at most one per element.
const ORIENTATIONS: [&str; 5] = ["quat", "axisangle", "euler", "xyaxes", "zaxis"];

/// Elements that create bodies this loader cannot follow.
const GENERATORS: [&str; 4] = ["composite", "flexcomp", "replicate", "attach"];

/// `<compiler>` settings that change how numbers are read.
struct Compiler {
    /// Angles in degrees (MuJoCo's default) rather than radians.
    degrees: bool,
    /// Euler sequence: axis and whether it is intrinsic (lowercase: rotating axes) or extrinsic.
    eulerseq: [(Axis, bool); 3],
    /// A joint with a range and no `limited` is limited (MuJoCo >= 2.3.3 default).
    autolimits: bool,
}

impl Default for Compiler {
    fn default() -> Self {
        Compiler { degrees: true, eulerseq: [(Axis::X, true), (Axis::Y, true), (Axis::Z, true)], autolimits: true }
    }
}

impl Compiler {
    /// Applies one `<compiler>` element (later ones override earlier ones, as in MuJoCo).
    fn read(&mut self, xml: &Xml, node: Node) -> Result<(), ModelError> {
        if let Some(a) = node.attribute("angle") {
            self.degrees = match a {
                "degree" => true,
                "radian" => false,
                _ => return Err(xml.invalid_attr(node, "angle", format!("`{a}` is neither `degree` nor `radian`"))),
            };
        }
        if let Some(s) = node.attribute("eulerseq") {
            let parsed: Option<Vec<(Axis, bool)>> =
                s.chars().map(|c| Axis::parse(c).map(|a| (a, c.is_ascii_lowercase()))).collect();
            match parsed.as_deref() {
                Some(&[a, b, c]) => self.eulerseq = [a, b, c],
                _ => return Err(xml.invalid_attr(node, "eulerseq", format!("`{s}` is not three of x, y, z, X, Y, Z"))),
            }
        }
        if let Some(v) = node.attribute("autolimits") {
            self.autolimits = xml.boolean(node, "autolimits", v)?;
        }
        Ok(())
    }

    /// An angle attribute value in radians.
    fn angle(&self, v: f64) -> f64 {
        if self.degrees {
            v.to_radians()
        } else {
            v
        }
    }
}

/// One `<default>` class: its parent and, per element name, the element holding its defaults.
struct Class<'a, 'i> {
    parent: Option<&'a str>,
    elems: HashMap<&'a str, Node<'a, 'i>>,
}

/// All default classes by name.
#[derive(Default)]
struct Defaults<'a, 'i> {
    classes: HashMap<&'a str, Class<'a, 'i>>,
}

impl<'a, 'i> Defaults<'a, 'i> {
    /// Reads a `<default>` element and its nested classes.
    fn read(&mut self, xml: &Xml, node: Node<'a, 'i>, parent: Option<&'a str>) -> Result<(), ModelError> {
        let name = match (node.attribute("class"), parent) {
            (Some(c), _) => c,
            (None, None) => MAIN,
            (None, Some(_)) => return Err(xml.invalid(node, "a nested <default> needs a `class`")),
        };
        if parent.is_none() && name != MAIN {
            return Err(xml.invalid(node, format!("the top-level <default> is the `main` class, not `{name}`")));
        }
        if self.classes.contains_key(name) {
            return Err(xml.invalid(node, format!("default class `{name}` is defined twice")));
        }
        let mut elems = HashMap::new();
        let mut nested = Vec::new();
        for c in elements(node) {
            if c.has_tag_name("default") {
                nested.push(c);
            } else {
                elems.insert(c.tag_name().name(), c);
            }
        }
        self.classes.insert(name, Class { parent, elems });
        for c in nested {
            self.read(xml, c, Some(name))?;
        }
        Ok(())
    }

    /// A model without `<default>` still has the (empty) main class.
    fn ensure_main(&mut self) {
        self.classes.entry(MAIN).or_insert_with(|| Class { parent: None, elems: HashMap::new() });
    }

    /// The class of `elem`: its `class` attribute, else the `childclass` in force around it.
    fn class_of(&self, xml: &Xml, elem: Node<'a, 'i>, inherited: &'a str) -> Result<&'a str, ModelError> {
        match elem.attribute("class") {
            Some(c) => self.check(xml, elem, "class", c),
            None => Ok(inherited),
        }
    }

    /// `name` if it is a defined class, else an error on `elem`'s attribute `attr`.
    fn check(&self, xml: &Xml, elem: Node, attr: &str, name: &'a str) -> Result<&'a str, ModelError> {
        if self.classes.contains_key(name) {
            Ok(name)
        } else {
            Err(xml.invalid_attr(elem, attr, format!("no default class `{name}`")))
        }
    }

    /// Where `elem`'s attributes can come from, in priority order: the element itself, then the
    /// `<tag>` defaults of `class` and its ancestors.
    fn sources(&self, elem: Node<'a, 'i>, tag: &str, class: &str) -> Vec<Node<'a, 'i>> {
        let mut out = vec![elem];
        let mut c = Some(class);
        while let Some(name) = c {
            let Some(cls) = self.classes.get(name) else { break };
            out.extend(cls.elems.get(tag).copied());
            c = cls.parent;
        }
        out
    }

    /// The node supplying attribute `attr` of `elem` (itself or a default), if any does.
    fn find(&self, elem: Node<'a, 'i>, tag: &str, class: &str, attr: &str) -> Option<Node<'a, 'i>> {
        self.sources(elem, tag, class).into_iter().find(|n| n.has_attribute(attr))
    }
}

/// A top-level body of a `<worldbody>`, with the pose of the frames around it.
struct Top<'a, 'i> {
    node: Node<'a, 'i>,
    offset: Pose,
    childclass: &'a str,
}

/// The tree under construction.
struct Builder<'x, 'a, 'i> {
    xml: &'x Xml<'a, 'i>,
    compiler: Compiler,
    defaults: Defaults<'a, 'i>,
    bodies: Vec<Body>,
    joints: Vec<Joint>,
    warnings: Vec<String>,
    unknown: Unknown,
    /// Every body name of the robot's subtree, known before the walk so a site named like a later
    /// body is renamed, not the body.
    body_names: HashSet<String>,
    site_names: HashSet<String>,
    joint_names: HashSet<String>,
    unnamed_sites: usize,
}

impl<'x, 'a, 'i> Builder<'x, 'a, 'i> {
    /// Collects the top-level bodies under `node` (a `<worldbody>` or a `<frame>` in it).
    fn collect_tops(
        &mut self,
        node: Node<'a, 'i>,
        offset: Pose,
        childclass: &'a str,
        out: &mut Vec<Top<'a, 'i>>,
    ) -> Result<(), ModelError> {
        for c in elements(node) {
            match c.tag_name().name() {
                "body" => {
                    let cc = self.childclass(c, childclass)?;
                    out.push(Top { node: c, offset, childclass: cc });
                }
                "frame" => {
                    let cc = self.childclass(c, childclass)?;
                    let pose = compose(offset, self.pose(c, None)?);
                    self.collect_tops(c, pose, cc, out)?;
                }
                // Fixed to the world, not to the robot.
                "geom" | "site" | "camera" | "light" | "plugin" => {}
                t if GENERATORS.contains(&t) => self.warnings.push(format!(
                    "line {}: <{t}> in the worldbody is not part of the robot: skipped",
                    self.xml.line(c)
                )),
                _ => self.unknown.note(self.xml, c),
            }
        }
        Ok(())
    }

    /// The `childclass` of a body or frame, else the inherited one.
    fn childclass(&self, node: Node<'a, 'i>, inherited: &'a str) -> Result<&'a str, ModelError> {
        match node.attribute("childclass") {
            Some(c) => self.defaults.check(self.xml, node, "childclass", c),
            None => Ok(inherited),
        }
    }

    /// The type of a `<joint>` (defaults included; MuJoCo's default is hinge).
    fn joint_type(&self, joint: Node<'a, 'i>, class: &str) -> &'a str {
        self.defaults.find(joint, "joint", class, "type").and_then(|n| n.attribute("type")).unwrap_or("hinge")
    }

    /// Whether `body` has a free joint of its own. `childclass` is the class in force inside it.
    fn has_free_joint(&self, body: Node<'a, 'i>, childclass: &'a str) -> Result<bool, ModelError> {
        for c in elements(body) {
            match c.tag_name().name() {
                "freejoint" => return Ok(true),
                "joint" => {
                    let class = self.defaults.class_of(self.xml, c, childclass)?;
                    if self.joint_type(c, class) == "free" {
                        return Ok(true);
                    }
                }
                _ => {}
            }
        }
        Ok(false)
    }

    /// Adds `node` (a `<body>`) and its subtree. `offset` is the pose of the frames between it and
    /// its parent body; `parent` is `None` for the root.
    fn walk_body(
        &mut self,
        node: Node<'a, 'i>,
        parent: Option<usize>,
        offset: Pose,
        inherited: &'a str,
    ) -> Result<(), ModelError> {
        let childclass = self.childclass(node, inherited)?;
        let name = match node.attribute("name") {
            Some(n) => n.to_string(),
            None => {
                let generated = format!("body{}", self.bodies.len());
                self.warnings.push(format!("line {}: unnamed body named `{generated}`", self.xml.line(node)));
                generated
            }
        };
        let mut pose = compose(offset, self.pose(node, None)?);

        let mut free = Vec::new();
        let mut hinges = Vec::new();
        for c in elements(node) {
            match c.tag_name().name() {
                "freejoint" => free.push(c),
                "joint" => {
                    let class = self.defaults.class_of(self.xml, c, childclass)?;
                    match self.joint_type(c, class) {
                        "free" => free.push(c),
                        "hinge" => hinges.push((c, class)),
                        t @ ("slide" | "ball") => {
                            return Err(self.xml.invalid(
                                c,
                                format!(
                                "joint `{}` is a {t} joint: only hinge joints (and a free root joint) are supported",
                                c.attribute("name").unwrap_or("(unnamed)")
                            ),
                            ))
                        }
                        t => return Err(self.xml.invalid_attr(c, "type", format!("unknown joint type `{t}`"))),
                    }
                }
                _ => {}
            }
        }
        if let Some(&f) = free.first() {
            if parent.is_some() {
                return Err(self.xml.invalid(f, format!("free joint on body `{name}`, which is not the root")));
            }
            if free.len() > 1 || !hinges.is_empty() {
                return Err(self.xml.invalid(f, format!("the root body `{name}` has a free joint and other joints")));
            }
        }
        if let Some(&(extra, _)) = hinges.get(1) {
            return Err(self
                .xml
                .invalid(extra, format!("body `{name}` has several hinge joints: one per body is supported")));
        }

        // A fixed-base robot whose top body already moves needs a fixed root to move against.
        let mut parent = parent;
        if parent.is_none() && !hinges.is_empty() {
            self.bodies.push(Body {
                name: "world".into(),
                parent: None,
                pos: [0.0; 3],
                quat: Quat::IDENTITY,
                joint: None,
                kind: BodyKind::Link,
            });
            parent = Some(0);
        }

        let index = self.bodies.len();
        let joint = match hinges.first() {
            Some(&(j, class)) => {
                let (joint, reference) = self.hinge(j, class, index, &name)?;
                if reference != 0.0 {
                    // MuJoCo moves the body by (qpos - ref): fold the rotation by -ref about the axis
                    // through the anchor into the body pose, so that angle 0 here is qpos 0 there.
                    let r = Quat::from_axis_angle_parts(joint.axis, -reference);
                    let shift = sub(joint.anchor, r.rotate(joint.anchor));
                    pose = compose(pose, Pose { pos: shift, quat: r });
                }
                self.joints.push(joint);
                Some(self.joints.len() - 1)
            }
            None => None,
        };
        self.bodies.push(Body { name, parent, pos: pose.pos, quat: pose.quat, joint, kind: BodyKind::Link });
        self.children(node, index, Pose::IDENTITY, childclass)
    }

    /// Adds the bodies and sites inside `node` (a body or a frame in it) to body `body`.
    fn children(
        &mut self,
        node: Node<'a, 'i>,
        body: usize,
        offset: Pose,
        childclass: &'a str,
    ) -> Result<(), ModelError> {
        let in_frame = node.has_tag_name("frame");
        for c in elements(node) {
            match c.tag_name().name() {
                "joint" | "freejoint" if in_frame => {
                    return Err(self.xml.invalid(c, "joints inside a <frame> are not supported"));
                }
                "joint" | "freejoint" | "inertial" | "geom" | "camera" | "light" | "plugin" => {}
                "body" => self.walk_body(c, Some(body), offset, childclass)?,
                "site" => self.site(c, body, offset, childclass)?,
                "frame" => {
                    let cc = self.childclass(c, childclass)?;
                    let pose = compose(offset, self.pose(c, None)?);
                    self.children(c, body, pose, cc)?;
                }
                t if GENERATORS.contains(&t) => {
                    return Err(self.xml.invalid(c, format!("<{t}> is not supported (it generates bodies)")));
                }
                _ => self.unknown.note(self.xml, c),
            }
        }
        Ok(())
    }

    /// Reads a hinge joint of body `body`; returns it and its `ref` angle (radians).
    fn hinge(
        &mut self,
        j: Node<'a, 'i>,
        class: &str,
        body: usize,
        body_name: &str,
    ) -> Result<(Joint, f64), ModelError> {
        let xml = self.xml;
        let d = &self.defaults;
        let vec3 = |attr: &str, default: Vec3| -> Result<Vec3, ModelError> {
            match d.find(j, "joint", class, attr) {
                Some(src) => xml.numbers::<3>(src, attr),
                None => Ok(default),
            }
        };
        let raw_axis = vec3("axis", [0.0, 0.0, 1.0])?;
        let axis = normalized(raw_axis).ok_or_else(|| {
            xml.invalid_attr(d.find(j, "joint", class, "axis").unwrap_or(j), "axis", "the joint axis is zero")
        })?;
        let anchor = vec3("pos", [0.0; 3])?;
        let range_src = d.find(j, "joint", class, "range");
        let limited = match d.find(j, "joint", class, "limited") {
            Some(src) => match src.attribute("limited").unwrap_or_default() {
                "auto" => self.compiler.autolimits && range_src.is_some(),
                v => xml.boolean(src, "limited", v)?,
            },
            None => self.compiler.autolimits && range_src.is_some(),
        };
        let range = match (limited, range_src) {
            (false, _) => None,
            (true, None) => return Err(xml.invalid(j, "the joint is limited but has no range")),
            (true, Some(src)) => {
                let [lo, hi] = xml.numbers::<2>(src, "range")?;
                if lo > hi {
                    return Err(xml.invalid_attr(src, "range", format!("range {lo} .. {hi} is empty")));
                }
                Some([self.compiler.angle(lo), self.compiler.angle(hi)])
            }
        };
        let reference = match d.find(j, "joint", class, "ref") {
            Some(src) => self.compiler.angle(xml.numbers::<1>(src, "ref")?[0]),
            None => 0.0,
        };
        let name = match j.attribute("name") {
            Some(n) => n.to_string(),
            None => {
                let generated = format!("{body_name}_joint");
                self.warnings.push(format!("line {}: unnamed joint named `{generated}`", xml.line(j)));
                generated
            }
        };
        if !self.joint_names.insert(name.clone()) {
            return Err(xml.invalid(j, format!("joint name `{name}` is used twice")));
        }
        Ok((Joint { name, body, axis, anchor, range }, reference))
    }

    /// Adds a named `<site>` as a site body on `body`.
    fn site(&mut self, node: Node<'a, 'i>, body: usize, offset: Pose, childclass: &'a str) -> Result<(), ModelError> {
        let class = self.defaults.class_of(self.xml, node, childclass)?;
        let Some(name) = node.attribute("name") else {
            self.unnamed_sites += 1;
            return Ok(());
        };
        if !self.site_names.insert(name.to_string()) {
            return Err(self.xml.invalid(node, format!("site name `{name}` is used twice")));
        }
        let mut unique = name.to_string();
        if self.body_names.contains(name) {
            unique = format!("{name}_site");
            let mut k = 2;
            while self.body_names.contains(&unique) || self.site_names.contains(&unique) {
                unique = format!("{name}_site{k}");
                k += 1;
            }
            self.warnings.push(format!(
                "line {}: site `{name}` has the name of a body: loaded as `{unique}`",
                self.xml.line(node)
            ));
            self.site_names.insert(unique.clone());
        }
        if self.defaults.find(node, "site", class, "fromto").is_some() {
            self.warnings
                .push(format!("line {}: site `{name}`: `fromto` is not supported, `pos` is used", self.xml.line(node)));
        }
        let pose = compose(offset, self.pose(node, Some(("site", class)))?);
        self.bodies.push(Body {
            name: unique,
            parent: Some(body),
            pos: pose.pos,
            quat: pose.quat,
            joint: None,
            kind: BodyKind::Site,
        });
        Ok(())
    }

    /// The pose of a body, frame or site in its parent: `pos` and its one orientation. `defaults`
    /// (element name and class) lets a site take them from its default class.
    fn pose(&self, node: Node<'a, 'i>, defaults: Option<(&str, &str)>) -> Result<Pose, ModelError> {
        let sources = match defaults {
            Some((tag, class)) => self.defaults.sources(node, tag, class),
            None => vec![node],
        };
        let pos = match sources.iter().find(|n| n.has_attribute("pos")) {
            Some(&src) => self.xml.numbers::<3>(src, "pos")?,
            None => [0.0; 3],
        };
        let quat = match sources.iter().find(|n| ORIENTATIONS.iter().any(|a| n.has_attribute(*a))) {
            Some(&src) => self.orientation(src)?,
            None => Quat::IDENTITY,
        };
        Ok(Pose { pos, quat })
    }

    /// The rotation given by `node`'s one orientation attribute, as MuJoCo's compiler reads it.
    fn orientation(&self, node: Node) -> Result<Quat, ModelError> {
        let xml = self.xml;
        let given: Vec<&str> = ORIENTATIONS.iter().copied().filter(|a| node.has_attribute(*a)).collect();
        if given.len() > 1 {
            return Err(
                xml.invalid(node, format!("several orientations given ({}): MuJoCo allows one", given.join(", ")))
            );
        }
        let attr = given[0];
        let degenerate = || xml.invalid_attr(node, attr, "degenerate orientation");
        match attr {
            "quat" => {
                let [w, x, y, z] = xml.numbers::<4>(node, attr)?;
                if norm([w, x, y]).hypot(z) < 1e-12 {
                    return Err(degenerate());
                }
                Ok(Quat { w, x, y, z }.normalize())
            }
            "axisangle" => {
                let [x, y, z, a] = xml.numbers::<4>(node, attr)?;
                let axis = normalized([x, y, z]).ok_or_else(degenerate)?;
                Ok(Quat::from_axis_angle_parts(axis, self.compiler.angle(a)))
            }
            "euler" => {
                let e = xml.numbers::<3>(node, attr)?;
                let mut q = Quat::IDENTITY;
                for (&(axis, intrinsic), &a) in self.compiler.eulerseq.iter().zip(&e) {
                    let r = Quat::from_axis_angle_parts(axis.unit(), self.compiler.angle(a));
                    // Rotating axes compose on the right, fixed axes on the left.
                    q = if intrinsic { q * r } else { r * q };
                }
                Ok(q)
            }
            "xyaxes" => {
                let v = xml.numbers::<6>(node, attr)?;
                let x = normalized([v[0], v[1], v[2]]).ok_or_else(degenerate)?;
                let y0 = [v[3], v[4], v[5]];
                let y = normalized(sub(y0, scale(x, dot(x, y0)))).ok_or_else(degenerate)?;
                let z = cross(x, y);
                Ok(Quat::from_matrix([[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]))
            }
            _ => {
                // zaxis: the smallest rotation taking +z to the vector; for -z MuJoCo turns about x.
                let z = normalized(xml.numbers::<3>(node, attr)?).ok_or_else(degenerate)?;
                let c = cross([0.0, 0.0, 1.0], z);
                let s = norm(c);
                let axis = if s < 1e-10 { [1.0, 0.0, 0.0] } else { scale(c, 1.0 / s) };
                Ok(Quat::from_axis_angle_parts(axis, s.atan2(z[2])))
            }
        }
    }
}

/// `a` then `b`: the pose of frame `b` (given in `a`) in `a`'s parent.
fn compose(a: Pose, b: Pose) -> Pose {
    Pose { pos: a.transform(b.pos), quat: a.quat * b.quat }
}
