//! Robot joint-state motion (a floating-base pose plus joint positions per frame), its two file
//! layouts, and the joint-name alias rule that maps SDK and LeRobot names onto model joint names.
//!
//! **Unitree CSV** ([`read_unitree_csv`], [`write_unitree_csv`]): no header, one row per frame,
//! comma separated: root position x, y, z (m, world Z up), root quaternion **x, y, z, w (scalar
//! last)**, then one joint position per column (rad) in the model's joint order. A name ending in
//! `.gz` is gzip, anything else plain text.
//!
//! **npz** ([`read_joint_npz`], [`write_joint_npz`]), arrays by name:
//!
//! | array         | shape  | dtype | meaning |
//! |---------------|--------|-------|---------|
//! | `fps`         | ()     | `<f8` | frames per second |
//! | `joint_names` | (d,)   | `<U`  | model joint names, column order of `dof_pos` |
//! | `dof_pos`     | (T, d) | `<f8` | joint positions, rad |
//! | `root_pos`    | (T, 3) | `<f8` | root position, m, world Z up (absent for fixed-base data) |
//! | `root_rot`    | (T, 4) | `<f8` | root quaternion x, y, z, w as in the CSV (absent with `root_pos`) |
//!
//! The reader accepts any numeric dtype (via [`wbwam_motion::npz::NpzReader`]); the writer uses
//! `<f8` so a round trip is exact.

use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use flate2::write::GzEncoder;
use npyz::npz::NpzWriter;
use wbwam_motion::npz::{unicode_descr, write_array, NpzError, NpzReader};
use wbwam_motion::Quat;

/// Columns before the joints in a Unitree CSV row: root position (3) and quaternion x, y, z, w (4).
pub const ROOT_COLUMNS: usize = 7;

/// How far a stored quaternion's norm may be from 1 before it is rejected rather than normalized.
/// The Unitree files are unit to 1e-6; a norm off by more than this is a wrong column or corruption.
pub const QUAT_NORM_TOLERANCE: f64 = 1e-3;

/// The largest joint value any reader accepts (rad for hinges): no humanoid joint turns more than a
/// turn or two, so a value beyond +-100 is a wrong column, a unit mix-up or corruption.
pub const MAX_JOINT_VALUE: f64 = 100.0;

/// The largest root coordinate any reader accepts, m.
pub const MAX_ROOT_POSITION: f64 = 1e6;

/// Errors of the joint-state readers, writers and joint selection; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum HumanoidError {
    /// Opening, reading, creating, writing or renaming the file failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// A `.gz` file is not gzip, its compressed stream is corrupt, or it inflates past the cap of
    /// `wbwam_motion::gzip`.
    #[error("{}: cannot inflate: {reason}", .path.display())]
    Gzip {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// A CSV row has the wrong number of columns.
    #[error("{}:{line}: {found} columns, expected {expected}", .path.display())]
    ColumnCount {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Columns on that line.
        found: usize,
        /// Columns the layout needs (7 root columns plus one per joint).
        expected: usize,
    },
    /// A CSV field is not a finite number, or a root quaternion is not unit.
    #[error("{}:{line}: column {column}: `{value}`: {reason}", .path.display())]
    Value {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column (field) number; for a quaternion, its first column (4).
        column: usize,
        /// The offending text.
        value: String,
        /// Why it was rejected.
        reason: String,
    },
    /// An npz array is missing, misshaped, of the wrong dtype or has invalid values.
    #[error(transparent)]
    Npz(#[from] NpzError),
    /// A LeRobot dataset could not be read (its `info.json`, listing or episode file).
    #[error(transparent)]
    Lerobot(#[from] wbwam_lerobot::LerobotReadError),
    /// The motion's arrays disagree with each other (lengths, frame rate, duplicate names).
    #[error("{}: {reason}", shown(.path))]
    Invalid {
        /// The file the motion came from or goes to (empty for an in-memory motion).
        path: PathBuf,
        /// What was inconsistent.
        reason: String,
    },
    /// Joints a consumer requires are not in the motion: the motion is rejected, never zero-filled.
    #[error("{}: missing {} required joint(s): {}", shown(.path), .missing.len(), .missing.join(", "))]
    MissingJoints {
        /// The file the motion came from (empty for an in-memory motion).
        path: PathBuf,
        /// The missing joints, by model name, in the order they were required.
        missing: Vec<String>,
    },
    /// A consumer requires the root (floating-base) pose and the motion has none.
    #[error("{}: no root pose (position and orientation), which is required here", shown(.path))]
    MissingRoot {
        /// The file the motion came from or goes to (empty for an in-memory motion).
        path: PathBuf,
    },
}

/// A path for an error message; an in-memory motion has an empty source path.
fn shown(path: &Path) -> String {
    if path.as_os_str().is_empty() {
        "<in-memory motion>".to_owned()
    } else {
        path.display().to_string()
    }
}

/// A robot motion as joint states: per frame an optional root pose and one position per joint.
#[derive(Clone, Debug, PartialEq)]
pub struct JointStateMotion {
    /// Frames per second.
    pub fps: f64,
    /// Joint names in column order of `dof_pos`, model form (`left_hip_pitch_joint`).
    pub joint_names: Vec<String>,
    /// Root (pelvis) position per frame, m, world Z up; `None` for data without a floating base.
    pub root_pos: Option<Vec<[f64; 3]>>,
    /// Root orientation per frame (body to world, unit); `None` exactly when `root_pos` is.
    pub root_quat: Option<Vec<Quat>>,
    /// Joint positions, row-major T x d: rad for hinge joints, the source's unit otherwise (the
    /// Inspire hand values of LeRobot G1 data are 0..1).
    pub dof_pos: Vec<f64>,
    /// The file this motion was read from, for error messages; empty when built in memory.
    pub source: PathBuf,
}

impl JointStateMotion {
    /// Number of joints `d`.
    pub fn dof(&self) -> usize {
        self.joint_names.len()
    }

    /// Number of frames `T`.
    pub fn frames(&self) -> usize {
        match self.dof() {
            0 => self.root_pos.as_ref().map_or(0, Vec::len),
            d => self.dof_pos.len() / d,
        }
    }

    /// Joint positions of frame `t` (`d` values in `joint_names` order); panics if `t >= frames()`.
    pub fn row(&self, t: usize) -> &[f64] {
        let d = self.dof();
        &self.dof_pos[t * d..(t + 1) * d]
    }

    /// Checks that the arrays agree: a plausible fps ([`wbwam_motion::motion::fps_is_plausible`]), `dof_pos` a whole number of rows, root
    /// arrays both present or both absent with one entry per frame, joint names unique; and that
    /// every joint value is within +-[`MAX_JOINT_VALUE`] and every root coordinate within
    /// +-[`MAX_ROOT_POSITION`] (the error names the frame, the joint or axis and the value).
    pub fn validate(&self) -> Result<(), HumanoidError> {
        let invalid = |reason: String| Err(HumanoidError::Invalid { path: self.source.clone(), reason });
        if !wbwam_motion::motion::fps_is_plausible(self.fps) {
            return invalid(format!("frame rate {} is outside 0.1..10000 fps", self.fps));
        }
        let d = self.dof();
        if d == 0 && !self.dof_pos.is_empty() {
            return invalid(format!("{} joint values but no joint names", self.dof_pos.len()));
        }
        if d > 0 && !self.dof_pos.len().is_multiple_of(d) {
            return invalid(format!("{} joint values are not a whole number of rows of {d}", self.dof_pos.len()));
        }
        // `!(|v| <= max)` also refuses NaN, so a reader that forgot its finiteness check is covered.
        if let Some(i) = self.dof_pos.iter().position(|v| !(v.abs() <= MAX_JOINT_VALUE)) {
            let (frame, joint) = (i / d, &self.joint_names[i % d]);
            let value = self.dof_pos[i];
            return invalid(format!("frame {frame}, joint `{joint}`: value {value} is beyond +-{MAX_JOINT_VALUE} rad"));
        }
        if let Some((frame, axis, value)) = self.root_pos.iter().flatten().enumerate().find_map(|(frame, p)| {
            (0..3).find(|&k| !(p[k].abs() <= MAX_ROOT_POSITION)).map(|k| (frame, ["x", "y", "z"][k], p[k]))
        }) {
            return invalid(format!("frame {frame}, root position {axis}: {value} is beyond +-{MAX_ROOT_POSITION} m"));
        }
        let t = self.frames();
        match (&self.root_pos, &self.root_quat) {
            (None, None) => {}
            (Some(p), Some(q)) if p.len() == t && q.len() == t => {}
            (Some(p), Some(q)) => {
                return invalid(format!(
                    "{t} frames of joints but {} root positions and {} root rotations",
                    p.len(),
                    q.len()
                ))
            }
            _ => return invalid("root position and root rotation must be both present or both absent".into()),
        }
        if let Some((i, name)) = self.joint_names.iter().enumerate().find(|(i, n)| self.joint_names[..*i].contains(n)) {
            return invalid(format!("joint name `{name}` is used twice (second at column {i})"));
        }
        Ok(())
    }

    /// The motion with exactly the `required` joints (model names, exact match), in that order.
    ///
    /// Fails with [`HumanoidError::MissingJoints`] listing every required joint the motion lacks:
    /// a consumer that needs a joint must reject the motion, never zero-fill the joint.
    pub fn select<S: AsRef<str>>(&self, required: &[S]) -> Result<JointStateMotion, HumanoidError> {
        let mut columns = Vec::with_capacity(required.len());
        let mut missing = Vec::new();
        for name in required {
            let name = name.as_ref();
            match self.joint_names.iter().position(|n| n == name) {
                Some(c) => columns.push(c),
                None => missing.push(name.to_owned()),
            }
        }
        if !missing.is_empty() {
            return Err(HumanoidError::MissingJoints { path: self.source.clone(), missing });
        }
        let mut dof_pos = Vec::with_capacity(self.frames() * columns.len());
        // With no joints at all there is nothing to copy (and no row length to split by).
        if !columns.is_empty() {
            for row in self.dof_pos.chunks_exact(self.dof()) {
                dof_pos.extend(columns.iter().map(|&c| row[c]));
            }
        }
        Ok(JointStateMotion {
            fps: self.fps,
            joint_names: columns.iter().map(|&c| self.joint_names[c].clone()).collect(),
            root_pos: self.root_pos.clone(),
            root_quat: self.root_quat.clone(),
            dof_pos,
            source: self.source.clone(),
        })
    }

    /// Fails with [`HumanoidError::MissingRoot`] unless the motion has a root pose.
    pub fn require_root(&self) -> Result<(), HumanoidError> {
        match (&self.root_pos, &self.root_quat) {
            (Some(_), Some(_)) => Ok(()),
            _ => Err(HumanoidError::MissingRoot { path: self.source.clone() }),
        }
    }
}

/// Maps a joint name of any common spelling onto the model form `snake_case_joint`.
///
/// Unitree SDK / LeRobot `kLeftShoulderPitch`, `LeftShoulderPitch`, `left_shoulder_pitch` and
/// `left_shoulder_pitch_joint` all become `left_shoulder_pitch_joint`. The rule: drop a leading `k`
/// only when an uppercase letter follows (the SDK's enum prefix; `knee` keeps its k), split CamelCase
/// into snake_case (an acronym stays one word: `IMUYaw` is `imu_yaw`), turn `-` and spaces into `_`,
/// lowercase, and append `_joint` unless the name already ends in it. Names that are not body joints
/// map to names the model does not have (`kLeftHandPinky` is `left_hand_pinky_joint`), so they
/// simply never match.
pub fn canonical_joint_name(raw: &str) -> String {
    let chars: Vec<char> = raw.trim().chars().collect();
    let start = usize::from(chars.len() >= 2 && chars[0] == 'k' && chars[1].is_uppercase());
    let mut out = String::with_capacity(raw.len() + "_joint".len() + 4);
    for i in start..chars.len() {
        let c = chars[i];
        if c == '_' || c == '-' || c.is_whitespace() {
            if !out.is_empty() && !out.ends_with('_') {
                out.push('_');
            }
            continue;
        }
        if c.is_uppercase() && i > start {
            let prev = chars[i - 1];
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            // A word starts at an uppercase letter after a lowercase letter or digit, or at the
            // last capital of an acronym that is followed by a lowercase word (`IMUYaw`).
            let boundary = prev.is_lowercase() || prev.is_ascii_digit() || (prev.is_uppercase() && next_lower);
            if boundary && !out.ends_with('_') {
                out.push('_');
            }
        }
        out.extend(c.to_lowercase());
    }
    while out.ends_with('_') {
        out.pop();
    }
    if out != "joint" && !out.ends_with("_joint") {
        out.push_str("_joint");
    }
    out
}

/// Reads a Unitree CSV (layout in the module doc; gzip when the name ends in `.gz`).
///
/// `joint_names` are the model joints the columns after the root hold, in column order; `fps` is the
/// frame rate, which the CSV does not store. Every field must be a finite number; the quaternion is
/// normalized when its norm is within [`QUAT_NORM_TOLERANCE`] of 1 and rejected otherwise. Errors
/// name the file, the 1-based line and, for a bad value, the 1-based column.
pub fn read_unitree_csv<S: AsRef<str>>(
    path: impl AsRef<Path>,
    joint_names: &[S],
    fps: f64,
) -> Result<JointStateMotion, HumanoidError> {
    let path = path.as_ref();
    let text = read_maybe_gzip(path)?;
    let expected = ROOT_COLUMNS + joint_names.len();
    // Trailing newlines and whitespace are not rows; blank lines elsewhere are (and fail the count).
    let end = text.iter().rposition(|b| !b.is_ascii_whitespace()).map_or(0, |i| i + 1);
    let text = &text[..end];
    // One row is about 10 bytes per column: size the outputs once instead of growing them.
    let rows_guess = text.len() / (10 * expected) + 1;
    let mut root_pos = Vec::with_capacity(rows_guess);
    let mut root_quat = Vec::with_capacity(rows_guess);
    let mut dof_pos = Vec::with_capacity(rows_guess * joint_names.len());
    // One reused row buffer: no allocation per line or field.
    let mut row = vec![0.0f64; expected];
    let lines = if text.is_empty() { None } else { Some(text.split(|&b| b == b'\n')) };
    for (i, line) in lines.into_iter().flatten().enumerate() {
        let line_no = i + 1;
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        let found = line.iter().filter(|&&b| b == b',').count() + 1;
        if found != expected {
            return Err(HumanoidError::ColumnCount { path: path.to_path_buf(), line: line_no, found, expected });
        }
        for (c, (field, slot)) in line.split(|&b| b == b',').zip(row.iter_mut()).enumerate() {
            *slot = parse_field(field).map_err(|reason| HumanoidError::Value {
                path: path.to_path_buf(),
                line: line_no,
                column: c + 1,
                value: String::from_utf8_lossy(field).into_owned(),
                reason: reason.to_owned(),
            })?;
        }
        let [x, y, z, w] = [row[3], row[4], row[5], row[6]];
        let norm = (x * x + y * y + z * z + w * w).sqrt();
        if (norm - 1.0).abs() > QUAT_NORM_TOLERANCE {
            return Err(HumanoidError::Value {
                path: path.to_path_buf(),
                line: line_no,
                column: 4,
                value: format!("{x},{y},{z},{w}"),
                reason: format!("root quaternion (x,y,z,w) has norm {norm}, not 1 within {QUAT_NORM_TOLERANCE}"),
            });
        }
        root_pos.push([row[0], row[1], row[2]]);
        root_quat.push(Quat { w: w / norm, x: x / norm, y: y / norm, z: z / norm });
        dof_pos.extend_from_slice(&row[ROOT_COLUMNS..]);
    }
    let motion = JointStateMotion {
        fps,
        joint_names: joint_names.iter().map(|n| n.as_ref().to_owned()).collect(),
        root_pos: Some(root_pos),
        root_quat: Some(root_quat),
        dof_pos,
        source: path.to_path_buf(),
    };
    motion.validate()?;
    Ok(motion)
}

/// One CSV field as a finite number, or why not.
fn parse_field(field: &[u8]) -> Result<f64, &'static str> {
    let text = std::str::from_utf8(field).map_err(|_| "not UTF-8 text")?;
    let value: f64 = text.trim().parse().map_err(|_| "not a number")?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err("not a finite number")
    }
}

/// Whether `path`'s name ends in `.gz` (any case): the file is, or is to be, gzip.
fn is_gzip_name(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

/// The file's bytes, decompressed when its name ends in `.gz`.
fn read_maybe_gzip(path: &Path) -> Result<Vec<u8>, HumanoidError> {
    let raw = fs::read(path).map_err(|source| HumanoidError::Io { path: path.to_path_buf(), source })?;
    if !is_gzip_name(path) {
        return Ok(raw);
    }
    // Checked up front so a mislabelled file gets a plain reason instead of a decoder message.
    if !raw.starts_with(&[0x1f, 0x8b]) {
        return Err(HumanoidError::Gzip {
            path: path.to_path_buf(),
            reason: "the name ends in .gz but the file does not start with the gzip magic bytes 1f 8b".into(),
        });
    }
    wbwam_motion::gzip::gunzip_capped(&raw).map_err(|e| HumanoidError::Gzip { path: path.to_path_buf(), reason: e.to_string() })
}

/// Writes `motion` as a Unitree CSV at `path` (gzip when the name ends in `.gz`), replacing any file.
///
/// Values are written in Rust's shortest round-trip form, so reading the file back gives the same
/// numbers. The motion must have a root pose. The write is atomic (temp file in the same directory,
/// synced, then renamed), so readers never see a half-written file.
pub fn write_unitree_csv(path: impl AsRef<Path>, motion: &JointStateMotion) -> Result<(), HumanoidError> {
    let path = path.as_ref();
    motion.validate()?;
    let (Some(root_pos), Some(root_quat)) = (&motion.root_pos, &motion.root_quat) else {
        return Err(HumanoidError::MissingRoot { path: path.to_path_buf() });
    };
    let gzip = is_gzip_name(path);
    let written = wbwam_atomic::write_with(path, |file| {
        let out = BufWriter::new(file);
        if gzip {
            let mut gz = GzEncoder::new(out, flate2::Compression::default());
            write_csv_rows(&mut gz, motion, root_pos, root_quat)?;
            gz.finish()?.flush()
        } else {
            let mut out = out;
            write_csv_rows(&mut out, motion, root_pos, root_quat)?;
            out.flush()
        }
    });
    written.map_err(|e| HumanoidError::Io { path: e.path, source: e.source })
}

/// The CSV rows of `motion`: position, quaternion x, y, z, w, joints.
fn write_csv_rows(out: &mut impl Write, motion: &JointStateMotion, pos: &[[f64; 3]], quat: &[Quat]) -> io::Result<()> {
    for t in 0..motion.frames() {
        let [px, py, pz] = pos[t];
        let q = quat[t];
        write!(out, "{px},{py},{pz},{},{},{},{}", q.x, q.y, q.z, q.w)?;
        for v in motion.row(t) {
            write!(out, ",{v}")?;
        }
        out.write_all(b"\n")?;
    }
    Ok(())
}

/// Writes `motion` as an npz at `path` (layout in the module doc), atomically, replacing any file.
/// A motion without a root pose is written without `root_pos` and `root_rot`.
pub fn write_joint_npz(path: impl AsRef<Path>, motion: &JointStateMotion) -> Result<(), HumanoidError> {
    let path = path.as_ref();
    motion.validate()?;
    let written = wbwam_atomic::write_with(path, |file| {
        let mut npz = NpzWriter::new(BufWriter::new(file));
        let (t, d) = (motion.frames() as u64, motion.dof() as u64);
        write_array::<f64, _>(&mut npz, "fps", "<f8", &[], [&motion.fps])?;
        let names = motion.joint_names.iter().map(String::as_str);
        write_array::<str, _>(&mut npz, "joint_names", &unicode_descr(&motion.joint_names), &[d], names)?;
        write_array::<f64, _>(&mut npz, "dof_pos", "<f8", &[t, d], &motion.dof_pos)?;
        if let (Some(pos), Some(quat)) = (&motion.root_pos, &motion.root_quat) {
            write_array::<f64, _>(&mut npz, "root_pos", "<f8", &[t, 3], pos.iter().flatten())?;
            // Stored scalar last, as the Unitree CSV.
            let xyzw: Vec<f64> = quat.iter().flat_map(|q| [q.x, q.y, q.z, q.w]).collect();
            write_array::<f64, _>(&mut npz, "root_rot", "<f8", &[t, 4], &xyzw)?;
        }
        npz.zip_writer().finish()?.flush()
    });
    written.map_err(|e| HumanoidError::Io { path: e.path, source: e.source })
}

/// Reads an npz of the layout in the module doc.
///
/// `fps`, `joint_names` and `dof_pos` are required; `root_pos` and `root_rot` go together. A missing
/// array, a shape that disagrees with `joint_names` or the frame count, a non-finite value or a
/// quaternion whose norm is off by more than [`QUAT_NORM_TOLERANCE`] is an error naming the array.
pub fn read_joint_npz(path: impl AsRef<Path>) -> Result<JointStateMotion, HumanoidError> {
    let path = path.as_ref();
    let mut r = NpzReader::open(path)?;
    let malformed =
        |array: &str, reason: String| NpzError::Malformed { path: path.to_path_buf(), array: array.to_owned(), reason };
    let shape_err = |array: &str, expected: String, actual: Vec<usize>| NpzError::Shape {
        path: path.to_path_buf(),
        array: array.to_owned(),
        expected,
        actual,
    };
    let fps = r.read_scalar_f64("fps")?;
    let (joint_names, names_shape) = r.read_strings("joint_names")?;
    if names_shape.len() != 1 {
        return Err(shape_err("joint_names", "(d,)".into(), names_shape).into());
    }
    let d = joint_names.len();
    let dof = r.read_f64("dof_pos")?;
    let t = match dof.shape.as_slice() {
        [t, cols] if *cols == d => *t,
        _ => return Err(shape_err("dof_pos", format!("(T, {d}) with d from joint_names"), dof.shape).into()),
    };
    let finite = |array: &str, values: &[f64], width: usize| match values.iter().position(|v| !v.is_finite()) {
        Some(i) => {
            Err(malformed(array, format!("frame {}, column {}: {} is not finite", i / width, i % width, values[i])))
        }
        None => Ok(()),
    };
    finite("dof_pos", &dof.data, d.max(1))?;
    let (root_pos, root_quat) = if !r.contains("root_pos") && !r.contains("root_rot") {
        (None, None)
    } else {
        // One present means both are required: reading the absent one is the error naming it.
        let pos = r.read_f64("root_pos")?;
        let rot = r.read_f64("root_rot")?;
        if pos.shape != [t, 3] {
            return Err(shape_err("root_pos", format!("(T, 3) with T = {t} from dof_pos"), pos.shape).into());
        }
        if rot.shape != [t, 4] {
            return Err(shape_err("root_rot", format!("(T, 4) with T = {t} from dof_pos"), rot.shape).into());
        }
        finite("root_pos", &pos.data, 3)?;
        finite("root_rot", &rot.data, 4)?;
        let positions = pos.data.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        let mut quats = Vec::with_capacity(t);
        for (i, q) in rot.data.chunks_exact(4).enumerate() {
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > QUAT_NORM_TOLERANCE {
                let reason = format!("frame {i}: quaternion (x,y,z,w) {q:?} has norm {norm}, not 1");
                return Err(malformed("root_rot", reason).into());
            }
            quats.push(Quat { w: q[3] / norm, x: q[0] / norm, y: q[1] / norm, z: q[2] / norm });
        }
        (Some(positions), Some(quats))
    };
    let motion =
        JointStateMotion { fps, joint_names, root_pos, root_quat, dof_pos: dof.data, source: path.to_path_buf() };
    motion.validate()?;
    Ok(motion)
}
