//! Rig profiles: how a source skeleton's joints map onto the canonical skeleton.
//!
//! One TOML format serves the built-in profiles (under `profiles/` in this crate) and user mappings
//! (`--mapping FILE`):
//!
//! ```toml
//! name = "my-rig"
//! units_to_m = 0.01          # optional; inferred from the skeleton's height when absent
//! up = "y"                   # the source world's up axis, "y" (default) or "z"
//! zero_pose = "z:-y x:+x"    # optional: the zero pose's turn onto the standing T-pose (source
//!                            # world axis -> canonical axis), for a zero pose that does not stand
//!                            # upright in that world facing forward; default: `up` turned to Y
//! [joints]                   # canonical joint name -> source joint name (pelvis and any of the 21)
//! pelvis = "Hips"
//! left_knee = "LeftLeg"
//! [frames]                   # optional rest frames: source local axis -> canonical world axis in the
//! LeftLeg = "x:-y z:-x"      # T-pose, for rigs whose zero pose is far from a T-pose (see canonicalize);
//! Hips = "x:+y z:+x"         # the pelvis joint's entry gives the pelvis frame's up axis
//! ```
//!
//! Each canonical joint maps to the source joint whose rotation swings the same body segment; source
//! joints between two mapped joints (twist bones, extra spine segments) fold into the mapped joint
//! below them, and joints below the last mapped one (fingers, toe ends) are ignored.
//!
//! Without `--rig` or `--mapping`, [`detect_explained`] tries three rules in order: a built-in
//! profile whose joints all appear, the name heuristic ([`heuristic`]), then the skeleton alone
//! ([`crate::rig_geometry`]). For the last two the world's up axis, the zero pose's orientation and,
//! where needed, the pelvis frame are read from the file ([`crate::orientation`]); the result can be
//! written as a mapping file ([`Detection::mapping_file`]) that reproduces the same conversion.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::bvh::Bvh;
use crate::rotation::{Axis, Mat3};
use crate::skeleton::{joint_index, JOINT_NAMES, NUM_SKELETON_JOINTS};

/// Why a rig mapping could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// A built-in profile name that does not exist.
    #[error("unknown rig `{name}` (built in: {})", RigProfile::builtin_ref().iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", "))]
    UnknownRig {
        /// The name given.
        name: String,
    },
    /// A mapping file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// A mapping file is not valid TOML of the expected shape.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    /// A mapping names something that does not exist.
    #[error("rig `{rig}`: {message}")]
    Invalid { rig: String, message: String },
    /// No profile was named and none matched.
    #[error("no rig profile matches this skeleton and the name heuristic found no {missing}; give --rig NAME or --mapping FILE (joints: {joints})")]
    Undetected { missing: String, joints: String },
    /// No profile matched, the names gave no mapping and the skeleton alone gave no unambiguous one.
    #[error("no rig profile matches this skeleton, the name heuristic found no {missing}, and the skeleton alone does not map it: {skeleton}; give --rig NAME or --mapping FILE (joints: {joints})")]
    Unmapped {
        /// Canonical joints the name heuristic could not find.
        missing: String,
        /// Why the skeleton fallback failed, naming the joints (boxed: it is large and rare).
        skeleton: Box<crate::rig_geometry::GeometryError>,
        /// Every joint of the file.
        joints: String,
    },
    /// A mapping was found but no reading of the file's up axis or pelvis frame is consistent.
    #[error(transparent)]
    Orientation(#[from] crate::orientation::OrientationError),
}

/// A signed axis, e.g. `-y`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignedAxis {
    /// The axis.
    pub axis: Axis,
    /// +1 or -1.
    pub sign: f64,
}

impl SignedAxis {
    /// The six signed axes, +x first.
    pub const ALL: [SignedAxis; 6] = [
        SignedAxis { axis: Axis::X, sign: 1.0 },
        SignedAxis { axis: Axis::X, sign: -1.0 },
        SignedAxis { axis: Axis::Y, sign: 1.0 },
        SignedAxis { axis: Axis::Y, sign: -1.0 },
        SignedAxis { axis: Axis::Z, sign: 1.0 },
        SignedAxis { axis: Axis::Z, sign: -1.0 },
    ];

    /// The signed axis nearest to `v` (largest dot product), and the angle to it in degrees.
    pub fn nearest(v: [f64; 3]) -> (SignedAxis, f64) {
        let n = crate::rotation::norm(v).max(f64::MIN_POSITIVE);
        let (best, cos) = SignedAxis::ALL
            .iter()
            .map(|a| (*a, crate::rotation::dot(a.vector(), v) / n))
            .fold((SignedAxis::ALL[0], f64::NEG_INFINITY), |acc, x| if x.1 > acc.1 { x } else { acc });
        (best, cos.clamp(-1.0, 1.0).acos().to_degrees())
    }

    fn parse(s: &str) -> Option<SignedAxis> {
        let (sign, rest) = match s.as_bytes().first()? {
            b'-' => (-1.0, &s[1..]),
            b'+' => (1.0, &s[1..]),
            _ => (1.0, s),
        };
        let mut c = rest.chars();
        let axis = Axis::parse(c.next()?)?;
        c.next().is_none().then_some(SignedAxis { axis, sign })
    }
    /// The signed unit vector.
    pub fn vector(self) -> [f64; 3] {
        crate::rotation::scale(self.axis.unit(), self.sign)
    }
}

impl std::fmt::Display for SignedAxis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let axis = match self.axis {
            Axis::X => 'x',
            Axis::Y => 'y',
            Axis::Z => 'z',
        };
        write!(f, "{}{axis}", if self.sign < 0.0 { '-' } else { '+' })
    }
}

/// A rig profile: the mapping of canonical joints to source joints, with units and rest frames.
#[derive(Clone, Debug, PartialEq)]
pub struct RigProfile {
    /// Profile name (`cmu-mb31`, ...), or `heuristic` / a user name.
    pub name: String,
    /// Meters per source unit, if known.
    pub units_to_m: Option<f64>,
    /// The source world's up axis (Y or Z).
    pub up: Axis,
    /// The turn taking the zero pose onto the standing canonical T-pose (source world axes ->
    /// canonical axes), for a zero pose that lies or faces another way; `None`: the zero pose stands
    /// upright in the world (`up`) and faces forward (+Z when Y is up, -Y when Z is up).
    pub zero_pose: Option<Mat3>,
    /// Source joint name for each canonical skeleton joint (index 0 = pelvis); `None` = missing.
    pub joints: [Option<String>; NUM_SKELETON_JOINTS],
    /// Rest frames given by the profile: source joint name -> rotation taking source local axes to
    /// canonical world axes in the T-pose.
    pub frames: BTreeMap<String, Mat3>,
    /// Root joint name this profile requires, to tell apart rigs that share joint names.
    pub root: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    name: String,
    units_to_m: Option<f64>,
    up: Option<String>,
    zero_pose: Option<String>,
    root: Option<String>,
    joints: BTreeMap<String, String>,
    #[serde(default)]
    frames: BTreeMap<String, String>,
}

/// The built-in profiles, one per rig in `../shared/data`, under the names its `MANIFEST.tsv` uses.
const BUILTIN: &[&str] = &[
    include_str!("profiles/cmu-mb31.toml"),
    include_str!("profiles/cmu-max31.toml"),
    include_str!("profiles/cmu-daz43.toml"),
    include_str!("profiles/cmu-cc-hiproot.toml"),
    include_str!("profiles/cmu-cc-boneroot.toml"),
    include_str!("profiles/bandai22.toml"),
    include_str!("profiles/lafan1.toml"),
    include_str!("profiles/wbwam-synth.toml"),
];

impl RigProfile {
    /// Name, joints mapped, units and rest-frame entries, in one line (`wbwam motion rigs`).
    pub fn summary(&self) -> String {
        let units = self.units_to_m.map_or("inferred".to_string(), |u| format!("{u} m/unit"));
        let mapped = self.joints.iter().flatten().count();
        format!("{:<18} {:>2}/22 joints mapped, {units}, {} rest-frame entries", self.name, mapped, self.frames.len())
    }
    /// Parse a profile from TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<RigProfile, RigError> {
        let f: ProfileFile =
            toml::from_str(text).map_err(|e| RigError::Parse { path: origin.to_owned(), message: e.to_string() })?;
        let invalid = |message: String| RigError::Invalid { rig: f.name.clone(), message };
        let up = match f.up.as_deref().unwrap_or("y") {
            "y" | "Y" => Axis::Y,
            "z" | "Z" => Axis::Z,
            other => return Err(invalid(format!("up must be \"y\" or \"z\", not {other:?}"))),
        };
        if let Some(u) = f.units_to_m {
            if !(u > 0.0 && u.is_finite()) {
                return Err(invalid(format!("units_to_m must be a positive number, not {u}")));
            }
        }
        let mut joints: [Option<String>; NUM_SKELETON_JOINTS] = Default::default();
        for (canon, source) in &f.joints {
            let j = joint_index(canon)
                .ok_or_else(|| invalid(format!("unknown canonical joint `{canon}` (expected one of {})", JOINT_NAMES.join(", "))))?;
            joints[j] = Some(source.clone());
        }
        if joints[0].is_none() {
            return Err(invalid("the mapping must name the pelvis".into()));
        }
        let mut frames = BTreeMap::new();
        for (joint, spec) in &f.frames {
            frames.insert(joint.clone(), parse_frame(spec).ok_or_else(|| invalid(format!("bad frame spec {spec:?} for {joint}: expected two `local:canonical` pairs like \"x:-y z:-x\" that form a rotation")))?);
        }
        let zero_pose = match &f.zero_pose {
            Some(spec) => Some(parse_frame(spec).ok_or_else(|| invalid(format!("bad zero_pose spec {spec:?}: expected two `source:canonical` axis pairs like \"z:-y x:+x\" that form a rotation")))?),
            None => None,
        };
        Ok(RigProfile { name: f.name, units_to_m: f.units_to_m, up, zero_pose, joints, frames, root: f.root })
    }

    /// The profile as mapping-file TOML, `header` lines first as comments: [`RigProfile::from_toml`]
    /// of the text gives this profile back. `None` where a rest frame or the zero-pose turn is not
    /// a signed permutation of axes, which the `x:-y` notation cannot write.
    pub fn to_toml(&self, header: &[String]) -> Option<String> {
        let quoted = |s: &str| toml::Value::String(s.to_string()).to_string();
        let mut out = String::new();
        for line in header {
            for l in line.lines() {
                out.push_str(&format!("# {l}\n"));
            }
        }
        out.push_str(&format!("name = {}\n", quoted(&self.name)));
        if let Some(u) = self.units_to_m {
            out.push_str(&format!("units_to_m = {u:?}\n"));
        }
        out.push_str(&format!("up = \"{}\"\n", if self.up == Axis::Z { "z" } else { "y" }));
        if let Some(m) = &self.zero_pose {
            out.push_str(&format!("zero_pose = {}\n", quoted(&frame_spec(m)?)));
        }
        if let Some(r) = &self.root {
            out.push_str(&format!("root = {}\n", quoted(r)));
        }
        out.push_str("\n[joints]\n");
        for (c, name) in self.joints.iter().enumerate() {
            match name {
                Some(n) => out.push_str(&format!("{} = {}\n", JOINT_NAMES[c], quoted(n))),
                // Written as a comment so the user sees what is missing and can fill it in.
                None => out.push_str(&format!("# {} = \"\"   (not found: its segment continues its parent's)\n", JOINT_NAMES[c])),
            }
        }
        if !self.frames.is_empty() {
            out.push_str("\n[frames]\n");
            // Mapped joints in canonical order, each named; then any other entries.
            let canonical = |joint: &str| self.joints.iter().position(|n| n.as_deref() == Some(joint));
            let mut entries: Vec<(&String, &Mat3)> = self.frames.iter().collect();
            entries.sort_by_key(|(joint, _)| canonical(joint).unwrap_or(NUM_SKELETON_JOINTS));
            for (joint, m) in entries {
                let line = format!("{} = {}", quoted(joint), quoted(&frame_spec(m)?));
                match canonical(joint) {
                    Some(c) => out.push_str(&format!("{line:<28} # {}\n", JOINT_NAMES[c])),
                    None => out.push_str(&format!("{line}\n")),
                }
            }
        }
        Some(out)
    }

    /// Read a user mapping file.
    pub fn from_file(path: &Path) -> Result<RigProfile, RigError> {
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io { path: path.to_owned(), source })?;
        RigProfile::from_toml(&text, path)
    }

    /// All built-in profiles.
    pub fn builtin() -> Vec<RigProfile> {
        Self::builtin_ref().to_vec()
    }

    /// The built-in profiles, parsed once per process: detection runs per file, and re-parsing
    /// the TOML each time cost 40 % of what a corpus build adds over parsing (callgrind).
    pub fn builtin_ref() -> &'static [RigProfile] {
        static PROFILES: std::sync::OnceLock<Vec<RigProfile>> = std::sync::OnceLock::new();
        PROFILES.get_or_init(|| {
            BUILTIN
                .iter()
                .map(|t| RigProfile::from_toml(t, Path::new("<built-in>")).expect("built-in profiles are valid (tested)"))
                .collect()
        })
    }

    /// A built-in profile by name.
    pub fn by_name(name: &str) -> Option<RigProfile> {
        RigProfile::builtin_ref().iter().find(|p| p.name == name).cloned()
    }

    /// The profile a user chose: a built-in one by name, else a mapping file, else `None` (detect
    /// per file).
    pub fn chosen(rig: Option<&str>, mapping: Option<&Path>) -> Result<Option<RigProfile>, RigError> {
        match (rig, mapping) {
            (Some(r), _) => Ok(Some(RigProfile::by_name(r).ok_or_else(|| RigError::UnknownRig { name: r.to_string() })?)),
            (None, Some(m)) => Ok(Some(RigProfile::from_file(m)?)),
            (None, None) => Ok(None),
        }
    }

    /// Whether every joint this profile names exists in `bvh` (and its root matches, if required).
    pub fn matches(&self, bvh: &Bvh) -> bool {
        let root_ok = self.root.as_ref().is_none_or(|r| bvh.joints.first().is_some_and(|j| &j.name == r));
        root_ok && self.joints.iter().flatten().all(|n| bvh.joint(n).is_some())
    }

    /// Check that every named joint exists in `bvh`.
    pub fn validate(&self, bvh: &Bvh) -> Result<(), RigError> {
        for (c, n) in self.joints.iter().enumerate() {
            if let Some(n) = n {
                if bvh.joint(n).is_none() {
                    return Err(RigError::Invalid {
                        rig: self.name.clone(),
                        message: format!("maps {} to `{n}`, which this file does not have", JOINT_NAMES[c]),
                    });
                }
            }
        }
        Ok(())
    }
}

/// Pick a profile for `bvh`: the built-in profile whose joints are all present (the one naming the
/// most joints wins), else the name-alias heuristic, else the skeleton alone (see
/// [`detect_explained`], which also says which rule it was).
pub fn detect(bvh: &Bvh) -> Result<RigProfile, RigError> {
    detect_explained(bvh).map(|d| d.profile)
}

/// The rule that mapped a file.
#[derive(Clone, Debug, PartialEq)]
pub enum MappingRule {
    /// A profile the user named (`--rig NAME` or `--mapping FILE`).
    Chosen,
    /// A built-in profile whose joints all appear in the file.
    Profile,
    /// The name heuristic ([`heuristic`]).
    Names,
    /// The skeleton alone ([`crate::rig_geometry`]), read in this pose.
    Skeleton(crate::rig_geometry::ReadPose),
}

/// A file's mapping, the rule that found it and what was read from the file on the way.
#[derive(Clone, Debug)]
pub struct Detection {
    /// The profile to convert with.
    pub profile: RigProfile,
    /// Which rule found it.
    pub rule: MappingRule,
    /// What the rule read from the file (up axis, zero pose, pelvis frame, folded twist joints),
    /// one sentence each, for the user.
    pub notes: Vec<String>,
}

impl Detection {
    /// One line naming the rule, then the notes, then (for the name heuristic and the skeleton
    /// fallback, whose result the user has not seen) the mapping, one canonical joint a line.
    pub fn report(&self) -> String {
        let p = &self.profile;
        let mut s = match &self.rule {
            MappingRule::Chosen => format!("mapped by the profile `{}` the command line names (--rig or --mapping)", p.name),
            MappingRule::Profile => format!("mapped by the built-in profile `{}` (all {} of its joints present)", p.name, p.joints.iter().flatten().count()),
            MappingRule::Names => "mapped by the name heuristic (no built-in profile matches)".to_string(),
            MappingRule::Skeleton(pose) => format!("mapped from the skeleton alone, read in {pose} (no built-in profile matches and the joint names say nothing)"),
        };
        for n in &self.notes {
            s += &format!("\n  {n}");
        }
        if matches!(self.rule, MappingRule::Names | MappingRule::Skeleton(_)) {
            for (c, name) in p.joints.iter().enumerate() {
                s += &format!("\n  {:<15} <- {}", JOINT_NAMES[c], name.as_deref().unwrap_or("(missing: identity)"));
            }
        }
        s
    }

    /// The mapping as a mapping file for `--mapping`, headed by comments naming `source` and the rule
    /// (see [`RigProfile::to_toml`]).
    pub fn mapping_file(&self, source: &Path) -> Option<String> {
        let mut header = vec![
            format!("Mapping of {} onto the canonical skeleton, written by `wbwam motion map`.", source.display()),
            "Edit it and pass it back with `--mapping FILE`; the format is described in the README.".to_string(),
        ];
        header.extend(self.report().lines().map(str::to_string).take(1 + self.notes.len()));
        self.profile.to_toml(&header)
    }
}

/// The mapping of `bvh` by the first rule that maps it: a built-in profile whose joints all appear
/// (the one naming the most joints wins), the name heuristic, the skeleton alone. For the last two
/// the world's up axis, the zero pose's orientation and, for a zero pose that does not stand, the
/// pelvis and limb frames are read from the file ([`crate::orientation::read_orientation`]); a
/// built-in profile states them.
pub fn detect_explained(bvh: &Bvh) -> Result<Detection, RigError> {
    let best = RigProfile::builtin_ref()
        .iter()
        .filter(|p| p.matches(bvh))
        .max_by_key(|p| (p.root.is_some(), p.joints.iter().flatten().count()));
    if let Some(p) = best {
        return Ok(Detection { profile: p.clone(), rule: MappingRule::Profile, notes: vec![] });
    }
    let (mut profile, rule, mut notes) = match heuristic(bvh) {
        Ok(p) => (p, MappingRule::Names, vec![]),
        Err(RigError::Undetected { missing, joints }) => match crate::rig_geometry::read_skeleton(bvh) {
            Ok(reading) => {
                let notes = reading.notes(bvh);
                (reading.profile(bvh), MappingRule::Skeleton(reading.pose), notes)
            }
            Err(skeleton) => return Err(RigError::Unmapped { missing, skeleton: Box::new(skeleton), joints }),
        },
        Err(e) => return Err(e),
    };
    notes.extend(crate::orientation::read_orientation(bvh, &mut profile)?);
    Ok(Detection { profile, rule, notes })
}

/// The mapping of `bvh` with the profile the user chose, if any (checked against the file), else
/// [`detect_explained`].
pub fn resolve(bvh: &Bvh, chosen: Option<RigProfile>) -> Result<Detection, RigError> {
    match chosen {
        Some(p) => {
            p.validate(bvh)?;
            Ok(Detection { profile: p, rule: MappingRule::Chosen, notes: vec![] })
        }
        None => detect_explained(bvh),
    }
}

/// A rest-frame rotation from `local:canonical` signed-axis pairs (see the module doc), or `None`
/// unless exactly two pairs form a rotation.
pub fn frame_from_pairs(pairs: &[(SignedAxis, SignedAxis)]) -> Option<Mat3> {
    let mut cols: [Option<[f64; 3]>; 3] = [None; 3];
    for (local, canon) in pairs {
        // Column `local.axis` of the matrix is where that local axis goes.
        cols[local.axis.index()] = Some(crate::rotation::scale(canon.vector(), local.sign));
    }
    let given: Vec<usize> = (0..3).filter(|&i| cols[i].is_some()).collect();
    if given.len() != 2 {
        return None;
    }
    let missing = 3 - given[0] - given[1];
    let (a, b) = (cols[(missing + 1) % 3]?, cols[(missing + 2) % 3]?);
    cols[missing] = Some(crate::rotation::cross(a, b));
    let c = [cols[0]?, cols[1]?, cols[2]?];
    let m = [[c[0][0], c[1][0], c[2][0]], [c[0][1], c[1][1], c[2][1]], [c[0][2], c[1][2], c[2][2]]];
    let det = crate::rotation::dot(c[0], crate::rotation::cross(c[1], c[2]));
    (det - 1.0).abs().lt(&1e-9).then_some(m)
}

fn parse_frame(spec: &str) -> Option<Mat3> {
    let mut pairs = Vec::new();
    for pair in spec.split_whitespace() {
        let (l, c) = pair.split_once(':')?;
        pairs.push((SignedAxis::parse(l)?, SignedAxis::parse(c)?));
    }
    frame_from_pairs(&pairs)
}

/// The `x:+y y:-x` notation of a rest frame whose columns are signed axes (the inverse of the
/// parser), or `None` for any other rotation.
pub fn frame_spec(m: &Mat3) -> Option<String> {
    let mut parts = Vec::new();
    for (local, name) in [(0usize, 'x'), (1, 'y')] {
        let col = [m[0][local], m[1][local], m[2][local]];
        let canon = SignedAxis::ALL.iter().find(|a| a.vector() == col)?;
        parts.push(format!("{name}:{canon}"));
    }
    Some(parts.join(" "))
}

/// Stems that a lower-case side letter may prefix, as the CMU ASF/AMC skeleton names its bones
/// (`lfemur`, `rhumerus`); only these, so that `lowerback` is not a left `owerback`.
const ASF_SIDED_STEMS: [&str; 12] = ["hipjoint", "femur", "tibia", "foot", "toes", "clavicle", "humerus", "radius", "wrist", "hand", "fingers", "thumb"];

/// `name` without a Mixamo prefix: `mixamorig`, any digits (`mixamorig1`, `mixamorig12`), then
/// `:` or `_` or nothing.
fn strip_mixamo(name: &str) -> &str {
    if !name.get(..9).is_some_and(|h| h.eq_ignore_ascii_case("mixamorig")) {
        return name;
    }
    let rest = name[9..].trim_start_matches(|c: char| c.is_ascii_digit());
    rest.strip_prefix([':', '_']).unwrap_or(rest)
}

/// Side of a joint name after its prefix is stripped: `Some(true)` left, `Some(false)` right.
fn side_and_stem(name: &str) -> (Option<bool>, String) {
    let mut n = strip_mixamo(name).to_string();
    for p in ["Bip01 ", "Bip001 ", "CC_Base_", "DEF-", "ORG-", "b_", "J_Bip_"] {
        if let Some(rest) = n.strip_prefix(p) {
            n = rest.to_string();
        }
    }
    let lower = n.to_ascii_lowercase();
    let tokens_l = ["left", "l_", "l.", "l "];
    let tokens_r = ["right", "r_", "r.", "r "];
    let suffix_l = ["_l", ".l", " l", "left", "-l"];
    let suffix_r = ["_r", ".r", " r", "right", "-r"];
    let strip = |s: &str, t: &str| -> String { s.replacen(t, "", 1) };
    for t in tokens_l {
        if lower.starts_with(t) {
            return (Some(true), strip(&lower, t));
        }
    }
    for t in tokens_r {
        if lower.starts_with(t) {
            return (Some(false), strip(&lower, t));
        }
    }
    for t in suffix_l {
        if lower.ends_with(t) {
            return (Some(true), lower[..lower.len() - t.len()].to_string());
        }
    }
    for t in suffix_r {
        if lower.ends_with(t) {
            return (Some(false), lower[..lower.len() - t.len()].to_string());
        }
    }
    // CMU ASF: a lower-case side letter before a known bone (`lfemur`, `rclavicle`).
    if let Some(side @ ('l' | 'r')) = lower.chars().next() {
        if ASF_SIDED_STEMS.contains(&&lower[1..]) {
            return (Some(side == 'l'), lower[1..].to_string());
        }
    }
    // CamelCase single-letter side: `LHand`, `RThigh`, or lowercase `lshldr`.
    let b = n.as_bytes();
    if b.len() > 2 && (b[0] == b'L' || b[0] == b'R' || b[0] == b'l' || b[0] == b'r') && b[1].is_ascii_uppercase() {
        return (Some(b[0].eq_ignore_ascii_case(&b'L')), lower[1..].to_string());
    }
    (None, lower)
}

/// The name-alias heuristic for rigs without a profile: strip known prefixes, find the side from
/// L/R, Left/Right, l/r, _L/_R, .l/.r, and match body-part words; the spine chain between the pelvis
/// and the neck is split into spine1-3 by position along the chain.
pub fn heuristic(bvh: &Bvh) -> Result<RigProfile, RigError> {
    // (canonical suffix, words in priority order)
    let limb: &[(&str, &[&str])] = &[
        ("hip", &["upleg", "upperleg", "thigh", "femur", "hip"]),
        ("knee", &["leg", "lowerleg", "calf", "shin", "tibia", "knee"]),
        ("ankle", &["foot", "ankle"]),
        ("foot", &["toebase", "toe", "toes", "ball"]),
        ("collar", &["collar", "clavicle", "shoulder"]),
        ("shoulder", &["arm", "upperarm", "shldr", "humerus", "shoulder"]),
        ("elbow", &["forearm", "lowerarm", "radius", "elbow"]),
        // `wrist` first: where a rig has both (CMU ASF: `lradius`, `lwrist`, `lhand`), the wrist
        // bone is the one that turns at the wrist.
        ("wrist", &["wrist", "hand"]),
    ];
    let mut joints: [Option<String>; NUM_SKELETON_JOINTS] = Default::default();
    let parsed: Vec<(Option<bool>, String)> = bvh.joints.iter().map(|j| side_and_stem(&j.name)).collect();
    // Stems compare without separators and without a trailing number (`upperleg01`, `neck_01`,
    // `toe1-1` are `upperleg`, `neck`, `toe`).
    let raw_clean = |s: &str| s.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>();
    let stem_clean = |s: &str| raw_clean(s).trim_end_matches(|c: char| c.is_ascii_digit()).to_string();
    for (suffix, words) in limb {
        for left in [true, false] {
            let canon = format!("{}_{suffix}", if left { "left" } else { "right" });
            let Some(ci) = joint_index(&canon) else { continue };
            'words: for w in *words {
                for (k, (side, stem)) in parsed.iter().enumerate() {
                    let taken = joints.iter().flatten().any(|n| *n == bvh.joints[k].name);
                    if *side == Some(left) && stem_clean(stem) == *w && !taken {
                        joints[ci] = Some(bvh.joints[k].name.clone());
                        break 'words;
                    }
                }
            }
        }
    }
    let find = |words: &[&str]| -> Option<usize> {
        words.iter().find_map(|w| parsed.iter().position(|(side, stem)| side.is_none() && stem_clean(stem) == *w))
    };
    // Blender's Rigify metarig numbers its trunk `spine`, `spine.001` .. `spine.006`: the pelvis,
    // three spine bones, two neck bones and the head.
    let rigify = |stem: &str| parsed.iter().position(|(side, s)| side.is_none() && raw_clean(s) == stem);
    let rigify_trunk = rigify("spine001").is_some();
    let pelvis = find(&["hips", "pelvis", "hip"]).or_else(|| if rigify_trunk { rigify("spine") } else { None }).or_else(|| find(&["root"])).or(Some(0));
    joints[0] = pelvis.map(|p| bvh.joints[p].name.clone());
    joints[15] = find(&["head"]).or_else(|| rigify("spine006")).map(|h| bvh.joints[h].name.clone());
    let neck = find(&["neck", "lowerneck"]).or_else(|| rigify("spine004"));
    joints[12] = neck.map(|n| bvh.joints[n].name.clone());
    // Spine: the chain of ancestors of the neck strictly below it and above the pelvis.
    if let (Some(p), Some(n)) = (pelvis, neck) {
        let mut chain = Vec::new();
        let mut k = bvh.joints[n].parent;
        while let Some(j) = k {
            if j == p {
                break;
            }
            chain.push(j);
            k = bvh.joints[j].parent;
        }
        chain.reverse();
        if !chain.is_empty() {
            let pick = |f: f64| chain[((chain.len() - 1) as f64 * f).round() as usize];
            let picks = [pick(0.0), pick(0.5), pick(1.0)];
            for (slot, &j) in [3usize, 6, 9].iter().zip(picks.iter()) {
                if !joints.iter().flatten().any(|n| *n == bvh.joints[j].name) {
                    joints[*slot] = Some(bvh.joints[j].name.clone());
                }
            }
        }
    }
    let essential = [1usize, 2, 4, 5, 16, 17, 18, 19];
    let missing: Vec<&str> = essential.iter().filter(|&&j| joints[j].is_none()).map(|&j| JOINT_NAMES[j]).collect();
    if !missing.is_empty() {
        return Err(RigError::Undetected {
            missing: missing.join(", "),
            joints: bvh.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(" "),
        });
    }
    Ok(RigProfile { name: "heuristic".into(), units_to_m: None, up: Axis::Y, zero_pose: None, joints, frames: BTreeMap::new(), root: None })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::Quat;

    #[test]
    fn builtin_profiles_parse_and_have_unique_names() {
        let all = RigProfile::builtin();
        assert_eq!(all.len(), BUILTIN.len());
        let mut names: Vec<_> = all.iter().map(|p| p.name.clone()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), all.len());
        for p in &all {
            assert!(p.joints[0].is_some(), "{} has a pelvis", p.name);
        }
    }

    #[test]
    fn synthetic_profile_matches_the_generator() {
        let p = RigProfile::by_name(crate::synthetic::SYNTH_RIG).unwrap();
        for (canon, source) in crate::synthetic::rig_mapping() {
            assert_eq!(p.joints[joint_index(canon).unwrap()].as_deref(), Some(source), "{canon}");
        }
        let clip = &crate::synthetic::generate(0, 1, 1.0, 30.0)[0];
        let bvh = Bvh::parse(&clip.bvh, Path::new("synthetic.bvh")).unwrap();
        assert_eq!(detect(&bvh).unwrap().name, crate::synthetic::SYNTH_RIG);
    }

    #[test]
    fn heuristic_maps_a_mixamo_style_rig() {
        let mut bvh = Bvh { joints: vec![], frame_time: 1.0 / 30.0, values: vec![], channels: 0 };
        let mut add = |name: &str, parent: Option<usize>, offset: [f64; 3]| {
            bvh.joints.push(crate::bvh::BvhJoint {
                name: name.to_string(),
                parent,
                offset,
                channels: vec![],
                channel_start: 0,
                end_site: None,
                rotation_order: None,
                position_channels: [None; 3],
            });
            bvh.joints.len() - 1
        };
        let hips = add("mixamorig:Hips", None, [0.0, 100.0, 0.0]);
        let mut p = hips;
        for n in ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"] {
            p = add(n, Some(p), [0.0, 10.0, 0.0]);
        }
        let chest = p;
        let neck = add("mixamorig:Neck", Some(chest), [0.0, 10.0, 0.0]);
        add("mixamorig:Head", Some(neck), [0.0, 10.0, 0.0]);
        for (side, sx) in [("Left", 1.0), ("Right", -1.0)] {
            let s = add(&format!("mixamorig:{side}Shoulder"), Some(chest), [sx * 5.0, 8.0, 0.0]);
            let a = add(&format!("mixamorig:{side}Arm"), Some(s), [sx * 10.0, 0.0, 0.0]);
            let f = add(&format!("mixamorig:{side}ForeArm"), Some(a), [sx * 25.0, 0.0, 0.0]);
            add(&format!("mixamorig:{side}Hand"), Some(f), [sx * 25.0, 0.0, 0.0]);
            let u = add(&format!("mixamorig:{side}UpLeg"), Some(hips), [sx * 9.0, -5.0, 0.0]);
            let l = add(&format!("mixamorig:{side}Leg"), Some(u), [0.0, -40.0, 0.0]);
            let ft = add(&format!("mixamorig:{side}Foot"), Some(l), [0.0, -40.0, 0.0]);
            add(&format!("mixamorig:{side}ToeBase"), Some(ft), [0.0, -5.0, 12.0]);
        }
        let p = heuristic(&bvh).unwrap();
        let get = |c: &str| p.joints[joint_index(c).unwrap()].clone().unwrap_or_default();
        assert_eq!(get("left_hip"), "mixamorig:LeftUpLeg");
        assert_eq!(get("right_knee"), "mixamorig:RightLeg");
        assert_eq!(get("left_foot"), "mixamorig:LeftToeBase");
        assert_eq!(get("left_collar"), "mixamorig:LeftShoulder");
        assert_eq!(get("left_shoulder"), "mixamorig:LeftArm");
        assert_eq!(get("right_elbow"), "mixamorig:RightForeArm");
        assert_eq!(get("spine1"), "mixamorig:Spine");
        assert_eq!(get("spine3"), "mixamorig:Spine2");
        assert_eq!(get("pelvis"), "mixamorig:Hips");
    }

    #[test]
    fn every_builtin_profile_survives_the_mapping_file_round_trip() {
        for p in RigProfile::builtin() {
            let text = p.to_toml(&["a header line".to_string()]).unwrap_or_else(|| panic!("{} cannot be written", p.name));
            assert!(text.starts_with("# a header line\n"), "{text}");
            let back = RigProfile::from_toml(&text, Path::new("round-trip.toml")).unwrap_or_else(|e| panic!("{}: {e}\n{text}", p.name));
            assert_eq!(back, p, "{}", p.name);
        }
    }

    #[test]
    fn zero_pose_and_odd_names_round_trip() {
        let mut p = RigProfile::by_name("cmu-mb31").unwrap();
        p.zero_pose = parse_frame("z:-y x:+x");
        p.up = Axis::Z;
        p.joints[0] = Some("mixamorig:Hips \"quoted\"".to_string());
        p.joints[12] = None;
        p.frames.insert("mixamorig:Hips \"quoted\"".to_string(), parse_frame("x:+y z:+x").unwrap());
        let text = p.to_toml(&[]).unwrap();
        assert_eq!(RigProfile::from_toml(&text, Path::new("x.toml")).unwrap(), p, "{text}");
        assert!(text.contains("# neck = "), "a missing joint is written as a comment: {text}");
        // Not a signed permutation: the notation cannot write it.
        p.zero_pose = Some(Quat::from_axis_angle([0.1, 0.0, 0.0]).to_matrix());
        assert!(p.to_toml(&[]).is_none());
    }

    #[test]
    fn frame_spec_inverts_the_parser() {
        for spec in ["x:-y z:-x", "x:+y z:+x", "x:+x y:+y", "y:-z z:+x", "x:-x y:-y"] {
            let m = parse_frame(spec).unwrap();
            assert_eq!(parse_frame(&frame_spec(&m).unwrap()), Some(m), "{spec}");
        }
    }

    #[test]
    fn frame_spec_builds_a_rotation() {
        let m = parse_frame("x:-y z:-x").unwrap();
        // Local X goes to canonical -Y, local Z to -X, so local Y goes to Z (right-handed).
        assert_eq!([m[0][0], m[1][0], m[2][0]], [0.0, -1.0, 0.0]);
        assert_eq!([m[0][2], m[1][2], m[2][2]], [-1.0, 0.0, 0.0]);
        assert_eq!([m[0][1], m[1][1], m[2][1]], [0.0, 0.0, 1.0]);
        assert!(parse_frame("x:y y:y").is_none());
        assert!(parse_frame("x:y").is_none());
    }

    #[test]
    fn side_spellings() {
        for (name, side, stem) in [
            ("mixamorig:LeftForeArm", Some(true), "forearm"),
            ("RightUpLeg", Some(false), "upleg"),
            ("Hand_L", Some(true), "hand"),
            ("thigh.r", Some(false), "thigh"),
            ("l_shin", Some(true), "shin"),
            ("LThigh", Some(true), "thigh"),
            ("Hips", None, "hips"),
            ("mixamorig1:LeftArm", Some(true), "arm"),
            ("mixamorigRightLeg", Some(false), "leg"),
            ("lfemur", Some(true), "femur"),
            ("rclavicle", Some(false), "clavicle"),
            ("lowerback", None, "lowerback"),
            ("upperleg01.l", Some(true), "upperleg01"),
            ("thigh_twist_01_r", Some(false), "thightwist01"),
        ] {
            let (s, st) = side_and_stem(name);
            assert_eq!(s, side, "{name}");
            assert_eq!(st.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>(), stem, "{name}");
        }
    }
}
