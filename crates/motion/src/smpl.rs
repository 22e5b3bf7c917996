//! Readers of SMPL-family parameter files (`.npz`) into [`CanonicalMotion`].
//!
//! Conventions, stated once for this module:
//! - Two layouts are recognised by their array names. **AMASS** (`poses` present): `poses` is
//!   (T, 156) SMPL-H, (T, 165) SMPL-X, or (T, 66)/(T, 72) SMPL, also accepted as (T, J, 3); columns
//!   0-2 are the global orientation, 3-65 the body joints 1-21 in SMPL order, the rest (jaw, eyes,
//!   hands) is ignored. `trans` (T, 3) is required; `betas`, `gender` and the frame rate
//!   (`mocap_framerate` or `mocap_frame_rate`) are read when present. AMASS SMPL-X stage-ii files
//!   also carry `root_orient`/`pose_body`; `poses` holds the same values and is what is read.
//!   **Per-frame** (no `poses`, `body_pose` present), as pose estimators export: `global_orient` or
//!   `root_orient` (T, 3) or (T, 1, 3); `body_pose` (T, 63)/(T, 21, 3), or SMPL's (T, 69)/(T, 23, 3)
//!   of which the first 21 joints are taken; `transl` or `trans` (T, 3) optional (zeros if absent).
//! - All rotations are axis-angle in radians; translations are meters.
//! - World frames: a Z-up file (AMASS) lives in the canonical Y-up world turned +90 degrees about X,
//!   so `root_canonical = Rx(-90deg) * root_file` and `trans_canonical = Rx(-90deg) * trans_file`,
//!   where `Rx(-90deg)` maps `(x, y, z)` to `(x, z, -y)`. Defaults: AMASS is Z-up, per-frame is Y-up;
//!   [`SmplOptions::up`] overrides.
//! - Body joint rotations are SMPL local rotations relative to the SMPL T-pose, which is the
//!   canonical rest pose, so they pass through unchanged apart from being re-wrapped into the ball
//!   of radius pi (a stored 4.0 rad about X becomes `4.0 - 2 pi` about X, the same rotation).
//! - SMPL `trans` places the body model's origin, not the pelvis joint: the pelvis sits at
//!   `trans + J0(betas)` in the file's world. `J0` needs the body model, which this crate does not
//!   load, so the canonical `trans` is the file's `trans` rotated into the canonical world; it is
//!   off from the pelvis by a constant (per sequence) offset of a few centimeters to decimeters.
//! - The frame rate comes from [`SmplOptions::fps`] when given (it overrides the file), else from the
//!   file's `fps`, `mocap_framerate` or `mocap_frame_rate`; the motion is kept at that rate.

use std::path::{Path, PathBuf};

use crate::motion::CanonicalMotion;
use crate::npz::{NpzArray, NpzError, NpzReader};
use crate::rotation::Quat;
use crate::skeleton::POSE_DIM;

/// Array names that may hold the frame rate, in the order they are looked for.
const FPS_KEYS: [&str; 3] = ["fps", "mocap_framerate", "mocap_frame_rate"];

/// Which world axis points up in a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum UpAxis {
    /// Y up, as the canonical world (and SMPL's own model frame).
    Y,
    /// Z up, as AMASS: the canonical world turned +90 degrees about X.
    Z,
}

impl UpAxis {
    /// The rotation taking vectors and orientations of a file with this up axis into the canonical world.
    pub fn to_canonical(self) -> Quat {
        match self {
            UpAxis::Y => Quat::IDENTITY,
            UpAxis::Z => crate::skeleton::Z_UP_TO_Y_UP,
        }
    }
}

/// Caller's settings for reading an SMPL file.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SmplOptions {
    /// Frame rate to use instead of the file's (required when the file has none).
    pub fps: Option<f64>,
    /// Up axis of the file's world; `None` takes the layout's default ([`SmplLayout::default_up`]).
    pub up: Option<UpAxis>,
}

/// The body model an AMASS `poses` array was stored for, told by its width.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SmplModel {
    /// SMPL, 24 joints (T, 72), or its 22 body joints only (T, 66).
    Smpl,
    /// SMPL+H, 52 joints (T, 156).
    SmplH,
    /// SMPL-X, 55 joints (T, 165).
    SmplX,
}

/// Which file layout was read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SmplLayout {
    /// AMASS-style: one `poses` array of all joints.
    Amass {
        /// The model, from the width of `poses`.
        model: SmplModel,
    },
    /// Pose-estimator style: `global_orient`/`root_orient`, `body_pose`, `transl`/`trans`.
    PerFrame,
}

impl SmplLayout {
    /// Up axis assumed when [`SmplOptions::up`] is `None`: AMASS is Z-up, estimator output Y-up.
    pub fn default_up(self) -> UpAxis {
        match self {
            SmplLayout::Amass { .. } => UpAxis::Z,
            SmplLayout::PerFrame => UpAxis::Y,
        }
    }
}

/// An SMPL file read into the canonical space.
#[derive(Clone, Debug, PartialEq)]
pub struct SmplMotion {
    /// The motion at the file's own frame rate (or the configured one), not resampled.
    pub motion: CanonicalMotion,
    /// The layout the file was recognised as.
    pub layout: SmplLayout,
    /// Largest `|component|` over the raw global orientation and the 21 body joints as stored,
    /// before wrapping into the pi-ball (radians). Corpus filters reject files above a threshold.
    pub raw_max_abs_axis_angle: f64,
    /// The file's `gender` string; `None` when absent or not stored as a string dtype
    /// (some exports pickle it as an object array, which cannot be read without Python).
    pub gender: Option<String>,
    /// Shape coefficients: `betas` as stored when 1-D; the mean over rows when per-frame (N, B),
    /// as estimators give one estimate per frame; empty when absent.
    pub betas: Vec<f64>,
}

/// Errors of reading an SMPL file; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SmplError {
    /// Opening the archive or reading an array failed (missing array, dtype, not a zip, ...).
    #[error(transparent)]
    Npz(#[from] NpzError),
    /// Neither layout's key arrays are present.
    #[error(
        "{}: neither an AMASS file (`poses`) nor a per-frame SMPL file (`body_pose`); arrays found: {found:?}",
        .path.display()
    )]
    UnknownLayout {
        /// The file.
        path: PathBuf,
        /// The arrays it holds.
        found: Vec<String>,
    },
    /// Two per-frame arrays disagree on the number of frames T.
    #[error(
        "{}: frame counts disagree: `{first}` has shape {first_shape:?} but `{second}` has shape {second_shape:?}",
        .path.display()
    )]
    FrameMismatch {
        /// The file.
        path: PathBuf,
        /// One array.
        first: String,
        /// Its shape.
        first_shape: Vec<usize>,
        /// The other array.
        second: String,
        /// Its shape.
        second_shape: Vec<usize>,
    },
    /// No frame rate in the file and none configured.
    #[error("{}: no frame rate: none of {FPS_KEYS:?} in the file and none configured", .path.display())]
    NoFps {
        /// The file.
        path: PathBuf,
    },
    /// The frame rate is outside 0.1 to 10,000 fps ([`crate::motion::FRAME_TIME_RANGE_S`]), or not a number.
    #[error("{}: frame rate {fps} (from {origin}) is outside 0.1..10000 fps", .path.display())]
    BadFps {
        /// The file.
        path: PathBuf,
        /// The value.
        fps: f64,
        /// Where it came from: an array name or `options`.
        origin: String,
    },
    /// A rotation, translation or shape value is NaN, infinite or beyond its limit
    /// ([`MAX_AXIS_ANGLE_RAD`], [`MAX_TRANSLATION_M`], [`MAX_BETA`]).
    #[error("{}: array `{array}` frame {frame}: value {value:?} is not a finite number within +-{limit}", .path.display())]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The array.
        array: String,
        /// The first frame (row) with such a value.
        frame: usize,
        /// The value.
        value: f64,
        /// The limit it broke.
        limit: f64,
    },
}

/// Per-frame values as stored, before any conversion.
struct Raw {
    layout: SmplLayout,
    /// (T, 3) global orientation, axis-angle in the file's world.
    orient: Vec<f64>,
    /// (T, 63) body joints 1-21, axis-angle.
    body: Vec<f64>,
    /// (T, 3) translation in meters in the file's world.
    trans: Vec<f64>,
    /// The arrays `orient`, `body` and `trans` came from, for error messages.
    names: [&'static str; 3],
}

/// An array viewed as rows of one frame each: (T, W), with (T, J, 3) flattened to W = 3J.
struct Rows {
    name: String,
    shape: Vec<usize>,
    frames: usize,
    width: usize,
    data: Vec<f64>,
}

impl Rows {
    /// Columns `start..start + n` of every row, concatenated: (T, n).
    fn columns(&self, start: usize, n: usize) -> Vec<f64> {
        self.data.chunks_exact(self.width).flat_map(|row| row[start..start + n].iter().copied()).collect()
    }
}

/// Largest axis-angle component accepted, rad: 10^4 degrees, the BVH reader's rotation limit (a
/// finite 1e300 would turn into NaN in the quaternion).
pub const MAX_AXIS_ANGLE_RAD: f64 = crate::bvh::MAX_ROTATION_DEG * std::f64::consts::PI / 180.0;
/// Largest translation component accepted, m (the BVH reader's position limit).
pub const MAX_TRANSLATION_M: f64 = crate::bvh::MAX_POSITION;
/// Largest shape coefficient accepted: SMPL betas are unit-variance PCA coefficients, a few at most.
pub const MAX_BETA: f64 = 1e3;

/// Read an SMPL-family npz (layouts and conventions in the module doc) into the canonical space.
pub fn read_smpl_npz(path: impl AsRef<Path>, options: &SmplOptions) -> Result<SmplMotion, SmplError> {
    let path = path.as_ref();
    let mut r = NpzReader::open(path)?;
    let raw = if r.contains("poses") {
        read_amass(&mut r)?
    } else if r.contains("body_pose") {
        read_per_frame(&mut r)?
    } else {
        return Err(SmplError::UnknownLayout { path: path.to_path_buf(), found: r.names() });
    };
    let fps = frame_rate(&mut r, options)?;
    let gender = if r.contains("gender") {
        match r.read_string("gender") {
            Ok(g) => Some(g),
            // Metadata only: an unreadable (e.g. pickled) gender must not cost the motion.
            Err(NpzError::Dtype { .. } | NpzError::Malformed { .. }) => None,
            Err(e) => return Err(e.into()),
        }
    } else {
        None
    };
    let betas = if r.contains("betas") { read_betas(&mut r)? } else { Vec::new() };

    let [orient_name, body_name, trans_name] = raw.names;
    for (name, values, width, limit) in [
        (orient_name, &raw.orient, 3, MAX_AXIS_ANGLE_RAD),
        (body_name, &raw.body, POSE_DIM, MAX_AXIS_ANGLE_RAD),
        (trans_name, &raw.trans, 3, MAX_TRANSLATION_M),
        ("betas", &betas, betas.len().max(1), MAX_BETA),
    ] {
        // "Not within" so that NaN, which fails every comparison, is caught too.
        if let Some(i) = values.iter().position(|v| !(v.abs() <= limit)) {
            let array = name.to_owned();
            return Err(SmplError::BadValue { path: path.to_path_buf(), array, frame: i / width, value: values[i], limit });
        }
    }
    let raw_max_abs_axis_angle = raw.orient.iter().chain(&raw.body).fold(0.0f64, |m, v| m.max(v.abs()));

    let up = options.up.unwrap_or(raw.layout.default_up()).to_canonical();
    let wrap = |v: &[f64]| Quat::from_axis_angle([v[0], v[1], v[2]]);
    let motion = CanonicalMotion {
        fps,
        poses: raw.body.chunks_exact(3).flat_map(|v| wrap(v).to_axis_angle().map(|c| c as f32)).collect(),
        root_orient: raw
            .orient
            .chunks_exact(3)
            .flat_map(|v| (up * wrap(v)).to_axis_angle().map(|c| c as f32))
            .collect(),
        trans: raw.trans.chunks_exact(3).flat_map(|v| up.rotate([v[0], v[1], v[2]]).map(|c| c as f32)).collect(),
    };
    Ok(SmplMotion { motion, layout: raw.layout, raw_max_abs_axis_angle, gender, betas })
}

fn read_amass(r: &mut NpzReader) -> Result<Raw, SmplError> {
    let poses = read_rows(r, "poses", &[66, 72, 156, 165])?;
    let model = match poses.width {
        156 => SmplModel::SmplH,
        165 => SmplModel::SmplX,
        _ => SmplModel::Smpl,
    };
    let trans = read_rows(r, "trans", &[3])?;
    same_frames(r.path(), &poses, &trans)?;
    Ok(Raw {
        layout: SmplLayout::Amass { model },
        orient: poses.columns(0, 3),
        body: poses.columns(3, POSE_DIM),
        trans: trans.data,
        names: ["poses", "poses", "trans"],
    })
}

fn read_per_frame(r: &mut NpzReader) -> Result<Raw, SmplError> {
    let body = read_rows(r, "body_pose", &[POSE_DIM, 69])?;
    let orient_name = first_present(r, &["global_orient", "root_orient"]).ok_or_else(|| NpzError::Missing {
        path: r.path().to_path_buf(),
        array: "global_orient (or root_orient)".to_owned(),
        found: r.names(),
    })?;
    let orient = read_rows(r, orient_name, &[3])?;
    same_frames(r.path(), &body, &orient)?;
    let trans_name = first_present(r, &["transl", "trans"]);
    let trans = match trans_name {
        Some(name) => {
            let trans = read_rows(r, name, &[3])?;
            same_frames(r.path(), &body, &trans)?;
            trans.data
        }
        None => vec![0.0; body.frames * 3],
    };
    Ok(Raw {
        layout: SmplLayout::PerFrame,
        orient: orient.data,
        body: body.columns(0, POSE_DIM),
        trans,
        names: [orient_name, "body_pose", trans_name.unwrap_or("transl")],
    })
}

/// The first of `names` that the archive holds.
fn first_present(r: &NpzReader, names: &[&'static str]) -> Option<&'static str> {
    names.iter().copied().find(|n| r.contains(n))
}

/// Read `name` as (T, W) or (T, W / 3, 3) with W one of `widths`.
fn read_rows(r: &mut NpzReader, name: &'static str, widths: &[usize]) -> Result<Rows, SmplError> {
    let NpzArray { shape, data } = r.read_f64(name)?;
    let width = match shape.as_slice() {
        [_, w] => Some(*w),
        [_, j, 3] => Some(j * 3),
        _ => None,
    };
    match width {
        Some(width) if widths.contains(&width) => {
            Ok(Rows { name: name.to_owned(), frames: shape[0], width, shape, data })
        }
        _ => {
            let allowed: Vec<String> = widths.iter().map(|w| format!("(T, {w}) or (T, {}, 3)", w / 3)).collect();
            Err(SmplError::Npz(NpzError::Shape {
                path: r.path().to_path_buf(),
                array: name.to_owned(),
                expected: allowed.join(" or "),
                actual: shape,
            }))
        }
    }
}

fn same_frames(path: &Path, a: &Rows, b: &Rows) -> Result<(), SmplError> {
    if a.frames == b.frames {
        return Ok(());
    }
    Err(SmplError::FrameMismatch {
        path: path.to_path_buf(),
        first: a.name.clone(),
        first_shape: a.shape.clone(),
        second: b.name.clone(),
        second_shape: b.shape.clone(),
    })
}

/// The configured frame rate, else the file's; validated against [`crate::motion::FRAME_TIME_RANGE_S`].
fn frame_rate(r: &mut NpzReader, options: &SmplOptions) -> Result<f64, SmplError> {
    let (fps, origin) = match (options.fps, first_present(r, &FPS_KEYS)) {
        (Some(fps), _) => (fps, "options".to_owned()),
        (None, Some(name)) => (r.read_scalar_f64(name)?, name.to_owned()),
        (None, None) => return Err(SmplError::NoFps { path: r.path().to_path_buf() }),
    };
    if crate::motion::fps_is_plausible(fps) {
        Ok(fps)
    } else {
        Err(SmplError::BadFps { path: r.path().to_path_buf(), fps, origin })
    }
}

fn read_betas(r: &mut NpzReader) -> Result<Vec<f64>, SmplError> {
    let NpzArray { shape, data } = r.read_f64("betas")?;
    match shape.as_slice() {
        [_] => Ok(data),
        [0, _] => Ok(Vec::new()),
        [n, b] => Ok((0..*b).map(|k| (0..*n).map(|i| data[i * b + k]).sum::<f64>() / *n as f64).collect()),
        _ => Err(SmplError::Npz(NpzError::Shape {
            path: r.path().to_path_buf(),
            array: "betas".to_owned(),
            expected: "(B) or (N, B)".to_owned(),
            actual: shape,
        })),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use npyz::npz::NpzWriter;
    use crate::npz::write_array;
    use std::f64::consts::{FRAC_PI_2, PI};

    /// One member of a test archive.
    enum Member<'a> {
        /// `<f8` values with a shape.
        F8(&'a [u64], Vec<f64>),
        /// `<f4` values with a shape.
        F4(&'a [u64], Vec<f32>),
        /// A string array: dtype (`<U6`, `|S4`, ...), shape, elements.
        Text(&'a str, &'a [u64], Vec<&'a str>),
    }

    fn write(path: &Path, members: Vec<(&str, Member)>) {
        let mut npz = NpzWriter::create(path).unwrap();
        for (name, m) in members {
            match m {
                Member::F8(shape, v) => write_array::<f64, _>(&mut npz, name, "<f8", shape, &v),
                Member::F4(shape, v) => write_array::<f32, _>(&mut npz, name, "<f4", shape, &v),
                Member::Text(descr, shape, v) => write_array::<str, _>(&mut npz, name, descr, shape, v),
            }
            .unwrap();
        }
        npz.zip_writer().finish().unwrap();
    }

    /// Body pose of frame `t`: small distinct values well inside the pi-ball.
    fn body(t: usize) -> Vec<f64> {
        (0..POSE_DIM).map(|i| ((i + 7 * t) as f64 * 0.37).sin() * 0.8).collect()
    }

    /// AMASS `poses` rows of width `w`: orient, body, then `extra` in the remaining columns.
    fn amass_poses(frames: usize, w: usize, orient: [f64; 3], extra: f64) -> Vec<f64> {
        (0..frames).flat_map(|t| orient.into_iter().chain(body(t)).chain((66..w).map(move |_| extra))).collect()
    }

    fn close(a: &[f32], b: &[f64], tol: f64) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (*x as f64 - y).abs() < tol)
    }

    #[test]
    fn amass_smplh_z_up_golden() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("walk_poses.npz");
        write(
            &path,
            vec![
                ("trans", Member::F8(&[2, 3], vec![1.0, 2.0, 3.0, 1.0, 2.0, 3.0])),
                ("gender", Member::Text("<U6", &[], vec!["female"])),
                ("mocap_framerate", Member::F8(&[], vec![120.0])),
                ("betas", Member::F8(&[16], (0..16).map(f64::from).collect())),
                ("poses", Member::F8(&[2, 156], amass_poses(2, 156, [FRAC_PI_2, 0.0, 0.0], 0.1))),
                ("dmpls", Member::F8(&[2, 8], vec![0.0; 16])),
            ],
        );
        let s = read_smpl_npz(&path, &SmplOptions::default()).unwrap();
        assert_eq!(s.layout, SmplLayout::Amass { model: SmplModel::SmplH });
        assert_eq!(s.motion.fps, 120.0);
        assert_eq!(s.motion.frames(), 2);
        // Rx(+90) in the Z-up file is the canonical identity.
        assert!(s.motion.root_orient.iter().all(|v| v.abs() < 1e-6), "{:?}", s.motion.root_orient);
        // Rx(-90) maps (x, y, z) to (x, z, -y).
        assert!(close(&s.motion.trans, &[1.0, 3.0, -2.0, 1.0, 3.0, -2.0], 1e-6), "{:?}", s.motion.trans);
        assert!(close(s.motion.pose(0), &body(0), 1e-6) && close(s.motion.pose(1), &body(1), 1e-6));
        assert_eq!(s.gender.as_deref(), Some("female"));
        assert_eq!(s.betas, (0..16).map(f64::from).collect::<Vec<_>>());
        assert!((s.raw_max_abs_axis_angle - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn amass_smplx_hands_ignored_and_byte_gender() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stageii.npz");
        write(
            &path,
            vec![
                // Hands far outside the pi-ball must not count towards the raw maximum.
                (
                    "poses",
                    Member::F4(&[3, 165], amass_poses(3, 165, [0.0; 3], 9.0).iter().map(|&v| v as f32).collect()),
                ),
                ("trans", Member::F4(&[3, 3], vec![0.0; 9])),
                ("mocap_frame_rate", Member::F8(&[], vec![60.0])),
                ("gender", Member::Text("|S4", &[1], vec!["male"])),
                ("betas", Member::F8(&[1, 2], vec![0.5, -0.5])),
            ],
        );
        let s = read_smpl_npz(&path, &SmplOptions::default()).unwrap();
        assert_eq!(s.layout, SmplLayout::Amass { model: SmplModel::SmplX });
        assert_eq!(s.motion.fps, 60.0);
        assert_eq!(s.gender.as_deref(), Some("male"));
        assert_eq!(s.betas, [0.5, -0.5]);
        let max_body = body(0).iter().chain(&body(1)).chain(&body(2)).fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((s.raw_max_abs_axis_angle - max_body).abs() < 1e-6);
        assert!(close(s.motion.pose(2), &body(2), 1e-6));
    }

    #[test]
    fn amass_smpl_widths_and_joint_axis_layout() {
        let dir = tempfile::tempdir().unwrap();
        let mut outputs = Vec::new();
        for (i, shape) in [vec![4u64, 72], vec![4, 66], vec![4, 24, 3]].into_iter().enumerate() {
            let path = dir.path().join(format!("smpl{i}.npz"));
            let w = shape[1..].iter().product::<u64>() as usize;
            write(
                &path,
                vec![
                    ("poses", Member::F8(&shape, amass_poses(4, w, [0.1, 0.2, 0.3], 0.0))),
                    ("trans", Member::F8(&[4, 3], vec![0.5; 12])),
                ],
            );
            let s = read_smpl_npz(&path, &SmplOptions { fps: Some(30.0), up: None }).unwrap();
            assert_eq!(s.layout, SmplLayout::Amass { model: SmplModel::Smpl });
            assert_eq!(s.gender, None);
            outputs.push(s.motion);
        }
        assert_eq!(outputs[0], outputs[1]);
        assert_eq!(outputs[0], outputs[2]);
    }

    #[test]
    fn up_axis_override_passes_root_through() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("yup.npz");
        write(
            &path,
            vec![
                ("poses", Member::F8(&[1, 66], amass_poses(1, 66, [0.3, -0.2, 0.1], 0.0))),
                ("trans", Member::F8(&[1, 3], vec![1.0, 2.0, 3.0])),
                ("mocap_framerate", Member::F8(&[], vec![100.0])),
            ],
        );
        let s = read_smpl_npz(&path, &SmplOptions { fps: Some(25.0), up: Some(UpAxis::Y) }).unwrap();
        assert_eq!(s.motion.fps, 25.0, "configured fps overrides the file");
        assert!(close(&s.motion.root_orient, &[0.3, -0.2, 0.1], 1e-7));
        assert!(close(&s.motion.trans, &[1.0, 2.0, 3.0], 1e-7));
    }

    #[test]
    fn per_frame_joint_axis_and_flat_body_pose_agree() {
        let dir = tempfile::tempdir().unwrap();
        let flat: Vec<f64> = (0..3).flat_map(body).collect();
        let orient = vec![0.0, 1.0, 0.0, 0.1, 0.2, 0.3, -0.5, 0.0, 0.5];
        let a = dir.path().join("a.npz");
        write(
            &a,
            vec![
                ("global_orient", Member::F8(&[3, 1, 3], orient.clone())),
                ("body_pose", Member::F8(&[3, 21, 3], flat.clone())),
                ("betas", Member::F8(&[3, 2], vec![1.0, 0.0, 2.0, 0.0, 3.0, 3.0])),
            ],
        );
        let b = dir.path().join("b.npz");
        write(
            &b,
            vec![
                ("root_orient", Member::F8(&[3, 3], orient.clone())),
                ("body_pose", Member::F4(&[3, 63], flat.iter().map(|&v| v as f32).collect())),
                ("fps", Member::F8(&[], vec![30.0])),
            ],
        );
        let sa = read_smpl_npz(&a, &SmplOptions { fps: Some(30.0), up: None }).unwrap();
        let sb = read_smpl_npz(&b, &SmplOptions::default()).unwrap();
        assert_eq!(sa.layout, SmplLayout::PerFrame);
        assert!(close(&sa.motion.poses, &flat, 1e-6));
        assert!(close(&sb.motion.poses, &flat, 1e-6));
        // Y-up by default: the root passes through; no translation array gives zeros.
        assert!(close(&sa.motion.root_orient, &orient, 1e-7));
        assert_eq!(sa.motion.trans, vec![0.0; 9]);
        assert_eq!(sa.motion.root_orient, sb.motion.root_orient);
        assert_eq!(sa.betas, [2.0, 1.0]);
    }

    #[test]
    fn per_frame_smpl_body_pose_takes_first_21_joints() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("smpl69.npz");
        let rows: Vec<f64> = (0..2).flat_map(|t| body(t).into_iter().chain([2.9; 6])).collect();
        write(
            &path,
            vec![
                ("global_orient", Member::F8(&[2, 3], vec![0.0; 6])),
                ("body_pose", Member::F8(&[2, 23, 3], rows)),
                ("transl", Member::F8(&[2, 3], vec![0.0, 0.9, 0.0, 0.1, 0.9, 0.0])),
            ],
        );
        let s = read_smpl_npz(&path, &SmplOptions { fps: Some(24.0), up: None }).unwrap();
        assert!(close(s.motion.pose(0), &body(0), 1e-6) && close(s.motion.pose(1), &body(1), 1e-6));
        assert!(close(&s.motion.trans, &[0.0, 0.9, 0.0, 0.1, 0.9, 0.0], 1e-7));
        assert!(s.raw_max_abs_axis_angle < 2.9, "the two hand joints are not part of the body pose");
    }

    #[test]
    fn large_rotation_is_wrapped_and_reported_raw() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.npz");
        let mut pose = vec![0.0; POSE_DIM];
        pose[9] = 4.0; // left knee, 4.0 rad about X
        write(
            &path,
            vec![("global_orient", Member::F8(&[1, 3], vec![0.0; 3])), ("body_pose", Member::F8(&[1, 63], pose))],
        );
        let s = read_smpl_npz(&path, &SmplOptions { fps: Some(30.0), up: None }).unwrap();
        assert_eq!(s.raw_max_abs_axis_angle, 4.0);
        let knee = &s.motion.poses[9..12];
        let wrapped = [knee[0] as f64, knee[1] as f64, knee[2] as f64];
        assert!(crate::rotation::norm(wrapped) <= PI + 1e-9);
        assert!((wrapped[0] - (4.0 - 2.0 * PI)).abs() < 1e-6, "{wrapped:?}");
        let angle = s.motion.joint_quat(0, 3).angle_to(Quat::from_axis_angle([4.0, 0.0, 0.0]));
        assert!(angle < 1e-6);
    }

    #[test]
    fn missing_fps_without_override_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nofps.npz");
        write(
            &path,
            vec![
                ("global_orient", Member::F8(&[1, 3], vec![0.0; 3])),
                ("body_pose", Member::F8(&[1, 63], vec![0.0; 63])),
            ],
        );
        let err = read_smpl_npz(&path, &SmplOptions::default()).unwrap_err();
        assert!(matches!(err, SmplError::NoFps { .. }), "{err}");
        assert!(err.to_string().contains("nofps.npz"), "{err}");
        // Zero, and a rate that is positive but absurd (the fuzzer's 4.7e-10 fps asked 113 TB to resample).
        for fps in [0.0, 4.7e-10, 0.09, 1.1e4, f64::NAN] {
            let err = read_smpl_npz(&path, &SmplOptions { fps: Some(fps), up: None }).unwrap_err();
            assert!(matches!(err, SmplError::BadFps { .. }), "{fps}: {err}");
        }
        assert!(read_smpl_npz(&path, &SmplOptions { fps: Some(0.1), up: None }).is_ok());
        assert!(read_smpl_npz(&path, &SmplOptions { fps: Some(30.0), up: None }).is_ok());
    }

    #[test]
    fn mismatched_frame_counts_name_both_arrays() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mismatch.npz");
        write(
            &path,
            vec![
                ("global_orient", Member::F8(&[3, 3], vec![0.0; 9])),
                ("body_pose", Member::F8(&[3, 63], vec![0.0; 189])),
                ("transl", Member::F8(&[2, 3], vec![0.0; 6])),
            ],
        );
        let err = read_smpl_npz(&path, &SmplOptions { fps: Some(30.0), up: None }).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, SmplError::FrameMismatch { .. }), "{msg}");
        assert!(
            msg.contains("body_pose") && msg.contains("[3, 63]") && msg.contains("transl") && msg.contains("[2, 3]"),
            "{msg}"
        );

        let amass = dir.path().join("amass_mismatch.npz");
        write(
            &amass,
            vec![("poses", Member::F8(&[2, 156], vec![0.0; 312])), ("trans", Member::F8(&[3, 3], vec![0.0; 9]))],
        );
        let msg = read_smpl_npz(&amass, &SmplOptions { fps: Some(30.0), up: None }).unwrap_err().to_string();
        assert!(msg.contains("`poses`") && msg.contains("`trans`") && msg.contains("[2, 156]"), "{msg}");
    }

    #[test]
    fn unknown_layout_and_bad_shapes_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let shape_file = dir.path().join("shape.npz");
        write(
            &shape_file,
            vec![("betas", Member::F8(&[16], vec![0.0; 16])), ("gender", Member::Text("<U7", &[], vec!["neutral"]))],
        );
        let err = read_smpl_npz(&shape_file, &SmplOptions::default()).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, SmplError::UnknownLayout { .. }), "{msg}");
        assert!(msg.contains("shape.npz") && msg.contains("betas") && msg.contains("gender"), "{msg}");

        let bad = dir.path().join("bad.npz");
        write(
            &bad,
            vec![
                ("global_orient", Member::F8(&[1, 3], vec![0.0; 3])),
                ("body_pose", Member::F8(&[1, 60], vec![0.0; 60])),
            ],
        );
        let err = read_smpl_npz(&bad, &SmplOptions { fps: Some(30.0), up: None }).unwrap_err();
        assert!(
            matches!(&err, SmplError::Npz(NpzError::Shape { array, actual, .. }) if array == "body_pose" && actual == &[1, 60]),
            "{err}"
        );

        let no_orient = dir.path().join("no_orient.npz");
        write(&no_orient, vec![("body_pose", Member::F8(&[1, 63], vec![0.0; 63]))]);
        let err = read_smpl_npz(&no_orient, &SmplOptions { fps: Some(30.0), up: None }).unwrap_err();
        assert!(matches!(err, SmplError::Npz(NpzError::Missing { .. })), "{err}");
        assert!(err.to_string().contains("global_orient"), "{err}");
    }

    #[test]
    fn non_finite_values_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nan.npz");
        let mut pose = vec![0.0; 2 * POSE_DIM];
        pose[POSE_DIM + 5] = f64::NAN;
        write(
            &path,
            vec![("global_orient", Member::F8(&[2, 3], vec![0.0; 6])), ("body_pose", Member::F8(&[2, 63], pose))],
        );
        let err = read_smpl_npz(&path, &SmplOptions { fps: Some(30.0), up: None }).unwrap_err();
        assert!(matches!(&err, SmplError::BadValue { array, frame: 1, .. } if array == "body_pose"), "{err}");
    }

    /// Found by `wbwam-fuzz amass-npz` (crates/fuzz): finite but absurd values went through and came
    /// out non-finite (an axis-angle of 1e300 as a NaN rotation, a translation of 1e308 as an f32
    /// infinity, a beta of -inf as is). Each is now an error naming the array, the frame and the value.
    #[test]
    fn absurd_values_are_rejected_before_they_turn_non_finite() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("absurd.npz");
        let opts = SmplOptions { fps: Some(30.0), up: None };
        let case = |orient: f64, trans: f64, beta: f64| {
            let members = vec![
                ("global_orient", Member::F8(&[2, 3], vec![0.0, 0.0, 0.0, orient, 0.0, 0.0])),
                ("body_pose", Member::F8(&[2, 63], vec![0.1; 126])),
                ("transl", Member::F8(&[2, 3], vec![0.0, trans, 0.0, 0.0, 0.0, 0.0])),
                ("betas", Member::F8(&[10], vec![0.0, 0.0, beta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
            ];
            write(&path, members);
            read_smpl_npz(&path, &opts)
        };
        case(6.0, 1.5, 2.0).unwrap();
        let err = case(1e300, 0.0, 0.0).unwrap_err();
        assert!(matches!(&err, SmplError::BadValue { array, frame: 1, .. } if array == "global_orient"), "{err}");
        assert!(err.to_string().contains("absurd.npz") && err.to_string().contains("1e300"), "{err}");
        let err = case(0.0, 1e308, 0.0).unwrap_err();
        assert!(matches!(&err, SmplError::BadValue { array, frame: 0, .. } if array == "transl"), "{err}");
        let err = case(0.0, 0.0, f64::NEG_INFINITY).unwrap_err();
        assert!(matches!(&err, SmplError::BadValue { array, .. } if array == "betas"), "{err}");
    }
}
