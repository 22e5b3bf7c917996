//! Small `.npz` (numpy zip archive) I/O on top of `npyz`, and the canonical motion file format.
//!
//! Reading converts every numeric dtype (`f4`, `f8`, signed and unsigned integers of any width,
//! `b1`, either byte order) to `f64`, and Fortran-ordered arrays to C order, so callers see one
//! representation: a flat row-major `Vec<f64>` plus its shape. Strings are read from numpy's
//! unicode (`<U`) and byte (`|S`) dtypes. A 0-d array is a scalar of shape `[]`.
//!
//! The canonical file written by [`write_canonical_npz`] holds, in this order:
//!
//! | array          | shape   | dtype | meaning |
//! |----------------|---------|-------|---------|
//! | `poses`        | (T, 63) | `<f4` | local axis-angle of joints 1-21, radians, SMPL order |
//! | `root_orient`  | (T, 3)  | `<f4` | pelvis orientation, axis-angle, canonical world (Y up) |
//! | `trans`        | (T, 3)  | `<f4` | pelvis translation, meters, canonical world |
//! | `fps`          | ()      | `<f8` | frames per second |
//! | `joint_names`  | (22,)   | `<U`  | [`skeleton::JOINT_NAMES`], pelvis first |
//! | `parents`      | (22,)   | `<i4` | [`skeleton::PARENTS`] |
//! | `rest_offsets` | (22, 3) | `<f4` | [`skeleton::rest_offsets`], meters |
//! | `source_rig`   | ()      | `<U`  | the rig the motion came from |
//!
//! Members are stored uncompressed, as `np.savez` does: float poses barely deflate and stored
//! members are read without a decompression pass.
//!
//! Nothing a file says about itself sizes an allocation: a member is inflated with the cap of
//! [`crate::gzip`] ([`INFLATE_HEADROOM`] plus the archive's size, so a deflate bomb is an error), and
//! an array's shape must fit in the bytes its member holds before any value is read.

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use npyz::npz::{NpzArchive, NpzWriter};
use npyz::{DType, Deserialize, NpyFile, Serialize, TypeChar, WriterBuilder};

use crate::gzip::INFLATE_HEADROOM;
use crate::motion::CanonicalMotion;
use crate::skeleton::{self, NUM_SKELETON_JOINTS, POSE_DIM};

/// Errors of npz reading and writing; every variant names the file, and the array where one is involved.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    /// Opening, creating, writing or renaming the file failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The npz file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// A member inflates past the cap (see the module doc): a decompression bomb, or an archive
    /// too large to read whole.
    #[error("{}: array `{array}` inflates past {cap} bytes from an archive of {archive_bytes} (the cap is 48 MiB plus the archive's size, against decompression bombs)", .path.display())]
    TooLarge {
        /// The npz file.
        path: PathBuf,
        /// The array.
        array: String,
        /// The cap, bytes.
        cap: u64,
        /// The archive's size on disk, bytes.
        archive_bytes: u64,
    },
    /// The file exists but is not a readable zip archive.
    #[error("{}: not an npz (zip) archive: {reason}", .path.display())]
    NotAZip {
        /// The npz file.
        path: PathBuf,
        /// What the zip reader reported.
        reason: String,
    },
    /// A required array is not in the archive.
    #[error("{}: no array `{array}` (arrays present: {found:?})", .path.display())]
    Missing {
        /// The npz file.
        path: PathBuf,
        /// The array asked for.
        array: String,
        /// The arrays the archive does hold.
        found: Vec<String>,
    },
    /// An array has a shape other than the one required.
    #[error("{}: array `{array}` has shape {actual:?}, expected {expected}", .path.display())]
    Shape {
        /// The npz file.
        path: PathBuf,
        /// The array.
        array: String,
        /// The required shape, in words (e.g. `(T, 63)`).
        expected: String,
        /// The shape found.
        actual: Vec<usize>,
    },
    /// An array's dtype cannot be read as the kind of value asked for.
    #[error("{}: array `{array}` has dtype {dtype}, expected {expected}", .path.display())]
    Dtype {
        /// The npz file.
        path: PathBuf,
        /// The array.
        array: String,
        /// The dtype found, as numpy writes it (e.g. `'|O'`).
        dtype: String,
        /// What kind of dtype was asked for.
        expected: String,
    },
    /// An array's header or data cannot be decoded, or its values are invalid.
    #[error("{}: array `{array}` is malformed: {reason}", .path.display())]
    Malformed {
        /// The npz file.
        path: PathBuf,
        /// The array.
        array: String,
        /// What was wrong.
        reason: String,
    },
}

/// A numeric array read from an npz, converted to f64.
#[derive(Clone, Debug, PartialEq)]
pub struct NpzArray {
    /// Dimensions, outermost first; empty for a 0-d array.
    pub shape: Vec<usize>,
    /// The values in C (row-major) order; `shape.iter().product()` of them.
    pub data: Vec<f64>,
}

/// An open npz archive.
pub struct NpzReader {
    path: PathBuf,
    archive: NpzArchive<BufReader<File>>,
    /// The archive's size on disk, bytes: the base of the inflation cap.
    archive_bytes: u64,
}

impl NpzReader {
    /// Open the npz at `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<NpzReader, NpzError> {
        let path = path.as_ref().to_path_buf();
        let file = File::open(&path).map_err(|source| NpzError::Io { path: path.clone(), source })?;
        let archive_bytes = file.metadata().map_err(|source| NpzError::Io { path: path.clone(), source })?.len();
        // The file opened, so a failure here is the zip structure (npyz maps every zip error to io).
        let archive = NpzArchive::new(BufReader::new(file))
            .map_err(|e| NpzError::NotAZip { path: path.clone(), reason: e.to_string() })?;
        Ok(NpzReader { path, archive, archive_bytes })
    }

    /// The file this reader was opened on.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Names of the arrays in the archive (member names without `.npy`), in archive order.
    pub fn names(&self) -> Vec<String> {
        self.archive.array_names().map(str::to_owned).collect()
    }

    /// Whether the archive holds array `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.archive.array_names().any(|n| n == name)
    }

    /// Array `name` in C order with its shape: `read` turns the member (and its dtype) into its
    /// values in stored order.
    fn read_array<T: Clone>(
        &mut self,
        name: &str,
        read: impl FnOnce(At<'_>, NpyFile<&[u8]>, &DType) -> Result<Vec<T>, NpzError>,
    ) -> Result<(Vec<T>, Vec<usize>), NpzError> {
        if !self.contains(name) {
            return Err(NpzError::Missing { path: self.path.clone(), array: name.to_owned(), found: self.names() });
        }
        let at = At { path: &self.path, array: name };
        let bytes = member_bytes(&mut self.archive, at, self.archive_bytes)?;
        at.check_header_length(&bytes)?;
        let npy = NpyFile::new(bytes.as_slice()).map_err(|e| at.malformed(e.to_string()))?;
        let shape = at.shape_of(npy.shape())?;
        at.check_fits(&shape, &npy.dtype(), bytes.len())?;
        let (order, strides) = (npy.order(), npy.strides().to_vec());
        let dtype = npy.dtype();
        let stored = read(at, npy, &dtype)?;
        let data = match order {
            npyz::Order::Fortran if shape.len() > 1 => to_c_order(&stored, &shape, &strides),
            _ => stored,
        };
        Ok((data, shape))
    }

    /// Read numeric array `name` as f64 in C order.
    pub fn read_f64(&mut self, name: &str) -> Result<NpzArray, NpzError> {
        let (data, shape) = self.read_array(name, |at, npy, dtype| {
            let DType::Plain(ts) = dtype else {
                return Err(at.dtype(dtype, "a numeric dtype"));
            };
            let size = ts.num_bytes().unwrap_or(0);
            Ok(match (ts.type_char(), size) {
                (TypeChar::Float, 4) => at.values::<f32>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Float, 8) => at.values::<f64>(npy)?,
                (TypeChar::Int, 1) => at.values::<i8>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Int, 2) => at.values::<i16>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Int, 4) => at.values::<i32>(npy)?.into_iter().map(f64::from).collect(),
                // Integer arrays in motion files are counts and ids, far below 2^53: the cast is exact.
                (TypeChar::Int, 8) => at.values::<i64>(npy)?.into_iter().map(|v| v as f64).collect(),
                (TypeChar::Uint, 1) => at.values::<u8>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Uint, 2) => at.values::<u16>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Uint, 4) => at.values::<u32>(npy)?.into_iter().map(f64::from).collect(),
                (TypeChar::Uint, 8) => at.values::<u64>(npy)?.into_iter().map(|v| v as f64).collect(),
                (TypeChar::Bool, 1) => at.values::<bool>(npy)?.into_iter().map(|b| if b { 1.0 } else { 0.0 }).collect(),
                _ => return Err(at.dtype(dtype, "f4, f8, an integer or bool")),
            })
        })?;
        Ok(NpzArray { shape, data })
    }

    /// Read array `name` as one number: a 0-d array or any array with exactly one element.
    pub fn read_scalar_f64(&mut self, name: &str) -> Result<f64, NpzError> {
        let a = self.read_f64(name)?;
        match a.data.as_slice() {
            [v] => Ok(*v),
            _ => Err(self.at(name).shape("a scalar (0-d or one element)", a.shape)),
        }
    }

    /// Read string array `name` (numpy `<U`/`>U` unicode or `|S` bytes, which must be UTF-8),
    /// trailing NULs removed as numpy does. Returns the strings in C order and the shape.
    pub fn read_strings(&mut self, name: &str) -> Result<(Vec<String>, Vec<usize>), NpzError> {
        self.read_array(name, |at, npy, dtype| {
            let is_string = matches!(dtype, DType::Plain(ts) if matches!(ts.type_char(), TypeChar::UnicodeStr | TypeChar::ByteStr));
            if !is_string {
                return Err(at.dtype(dtype, "a string dtype (<U or |S)"));
            }
            at.values::<String>(npy)
        })
    }

    /// Read array `name` as one string: a 0-d string array (as numpy saves a `str`) or one element.
    pub fn read_string(&mut self, name: &str) -> Result<String, NpzError> {
        let (mut v, shape) = self.read_strings(name)?;
        match (v.pop(), v.is_empty()) {
            (Some(s), true) => Ok(s),
            _ => Err(self.at(name).shape("a scalar (0-d or one element)", shape)),
        }
    }

    fn at<'a>(&'a self, array: &'a str) -> At<'a> {
        At { path: &self.path, array }
    }
}

/// The bytes of member `name.npy` of `archive` (known to exist), inflated with the cap
/// `INFLATE_HEADROOM + archive_bytes`.
///
/// The member's own size field is only a first guess for the buffer (it is what the file says about
/// itself): the read stops one byte past the cap whatever it claims.
fn member_bytes(archive: &mut NpzArchive<BufReader<File>>, at: At<'_>, archive_bytes: u64) -> Result<Vec<u8>, NpzError> {
    let cap = INFLATE_HEADROOM + archive_bytes;
    let mut file = archive
        .zip_archive()
        .by_name(&npyz::npz::file_name_from_array_name(at.array))
        .map_err(|e| at.malformed(e.to_string()))?;
    let mut bytes = Vec::with_capacity(file.size().min(cap) as usize);
    file.by_ref().take(cap + 1).read_to_end(&mut bytes).map_err(|e| at.malformed(e.to_string()))?;
    if bytes.len() as u64 > cap {
        return Err(NpzError::TooLarge { path: at.path.to_path_buf(), array: at.array.to_owned(), cap, archive_bytes });
    }
    Ok(bytes)
}

/// Where in which file an error happened: builds the [`NpzError`] variants.
#[derive(Clone, Copy)]
struct At<'a> {
    path: &'a Path,
    array: &'a str,
}

impl At<'_> {
    /// All elements of a member in storage order.
    fn values<T: Deserialize>(self, npy: NpyFile<&[u8]>) -> Result<Vec<T>, NpzError> {
        npy.into_vec::<T>().map_err(|e| self.malformed(e.to_string()))
    }

    /// The npy header's length field must fit in the member: npyz 0.8 allocates what it says
    /// (a 12-byte member of version 2 once asked for 4 GiB). The preamble is the magic
    /// `\x93NUMPY`, two version bytes, then the length as u16 (version 1) or u32 (2 and 3), little
    /// endian; a member too short for it is left to npyz's own error.
    fn check_header_length(self, bytes: &[u8]) -> Result<(), NpzError> {
        let (claimed, preamble) = match bytes {
            [_, _, _, _, _, _, 1, _, a, b, ..] => (u64::from(u16::from_le_bytes([*a, *b])), 10),
            [_, _, _, _, _, _, 2 | 3, _, a, b, c, d, ..] => (u64::from(u32::from_le_bytes([*a, *b, *c, *d])), 12),
            _ => return Ok(()),
        };
        let holds = bytes.len().saturating_sub(preamble) as u64;
        if claimed > holds {
            return Err(self.malformed(format!("the npy header length field says {claimed} bytes, the member holds {holds} after the preamble")));
        }
        Ok(())
    }

    /// The shape's element count times the dtype's item size must fit in the member's `present`
    /// bytes (header included, so a lie by less than the header is caught by the short read).
    fn check_fits(self, shape: &[usize], dtype: &DType, present: usize) -> Result<(), NpzError> {
        let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        let item = match dtype {
            // An item of zero bytes (`<U0`, `|S0`) still costs a value to build: count it as one,
            // so that (2^63 - 1,) empty strings are refused, not built until memory runs out.
            DType::Plain(ts) => ts.num_bytes().unwrap_or(1).max(1),
            // Records and sub-arrays are refused later by dtype; one byte each is a safe lower bound.
            _ => 1,
        };
        match count.and_then(|n| n.checked_mul(item)) {
            Some(needed) if needed <= present => Ok(()),
            needed => Err(self.malformed(format!(
                "shape {shape:?} of {} needs {} bytes, the member holds {present}",
                dtype.descr(),
                needed.map_or("more than 2^64".to_owned(), |n| n.to_string())
            ))),
        }
    }

    fn shape_of(self, shape: &[u64]) -> Result<Vec<usize>, NpzError> {
        shape
            .iter()
            .map(|&d| usize::try_from(d).map_err(|_| self.malformed(format!("dimension {d} is too large"))))
            .collect()
    }

    fn malformed(self, reason: String) -> NpzError {
        NpzError::Malformed { path: self.path.to_path_buf(), array: self.array.to_owned(), reason }
    }

    fn dtype(self, dtype: &DType, expected: &str) -> NpzError {
        NpzError::Dtype {
            path: self.path.to_path_buf(),
            array: self.array.to_owned(),
            dtype: dtype.descr(),
            expected: expected.to_owned(),
        }
    }

    fn shape(self, expected: &str, actual: Vec<usize>) -> NpzError {
        NpzError::Shape {
            path: self.path.to_path_buf(),
            array: self.array.to_owned(),
            expected: expected.to_owned(),
            actual,
        }
    }
}

/// Reorder `stored` (laid out by `strides`, in elements) into C order for `shape`.
fn to_c_order<T: Clone>(stored: &[T], shape: &[usize], strides: &[u64]) -> Vec<T> {
    let n: usize = shape.iter().product();
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        // npyz derives the strides from the same shape, so every offset is below n.
        let offset: u64 = idx.iter().zip(strides).map(|(&i, &s)| i as u64 * s).sum();
        out.push(stored[offset as usize].clone());
        for k in (0..shape.len()).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

/// Write `motion` as a canonical npz at `path` (layout in the module doc), replacing any file there,
/// atomically ([`wbwam_atomic::write_with`]): readers never see a half-written file and a crash leaves
/// the old one.
pub fn write_canonical_npz(path: impl AsRef<Path>, motion: &CanonicalMotion, source_rig: &str) -> Result<(), NpzError> {
    let path = path.as_ref();
    check_motion_lengths(path, motion)?;
    wbwam_atomic::write_with(path, |file| write_canonical_members(file, motion, source_rig)).map_err(|e| NpzError::Io { path: e.path, source: e.source })
}

/// The frame counts of the three per-frame arrays must agree before anything is written.
fn check_motion_lengths(path: &Path, motion: &CanonicalMotion) -> Result<(), NpzError> {
    let shape_err = |array: &str, expected: String, len: usize| NpzError::Shape {
        path: path.to_path_buf(),
        array: array.to_owned(),
        expected,
        actual: vec![len],
    };
    if motion.frames() * POSE_DIM != motion.poses.len() {
        return Err(shape_err("poses", format!("a multiple of {POSE_DIM} floats"), motion.poses.len()));
    }
    let t = motion.frames();
    if motion.root_orient.len() != 3 * t {
        return Err(shape_err("root_orient", format!("{} floats (T = {t})", 3 * t), motion.root_orient.len()));
    }
    if motion.trans.len() != 3 * t {
        return Err(shape_err("trans", format!("{} floats (T = {t})", 3 * t), motion.trans.len()));
    }
    Ok(())
}

fn write_canonical_members(file: &mut File, motion: &CanonicalMotion, source_rig: &str) -> io::Result<()> {
    let mut npz = NpzWriter::new(BufWriter::new(file));
    let t = motion.frames() as u64;
    let n = NUM_SKELETON_JOINTS as u64;
    write_array::<f32, _>(&mut npz, "poses", "<f4", &[t, POSE_DIM as u64], &motion.poses)?;
    write_array::<f32, _>(&mut npz, "root_orient", "<f4", &[t, 3], &motion.root_orient)?;
    write_array::<f32, _>(&mut npz, "trans", "<f4", &[t, 3], &motion.trans)?;
    write_array::<f64, _>(&mut npz, "fps", "<f8", &[], [&motion.fps])?;
    let names_descr = unicode_descr(&skeleton::JOINT_NAMES);
    write_array::<str, _>(&mut npz, "joint_names", &names_descr, &[n], skeleton::JOINT_NAMES)?;
    write_array::<i32, _>(&mut npz, "parents", "<i4", &[n], &skeleton::PARENTS)?;
    let offsets: Vec<f32> = skeleton::rest_offsets().iter().flatten().map(|&v| v as f32).collect();
    write_array::<f32, _>(&mut npz, "rest_offsets", "<f4", &[n, 3], &offsets)?;
    write_array::<str, _>(&mut npz, "source_rig", &unicode_descr(&[source_rig]), &[], [source_rig])?;
    npz.zip_writer().finish()?.flush()
}

/// Numpy's dtype for these strings: `<U` sized to the longest, in code points (at least 1, as numpy).
pub fn unicode_descr<S: AsRef<str>>(strings: &[S]) -> String {
    let longest = strings.iter().map(|s| s.as_ref().chars().count()).max().unwrap_or(0).max(1);
    format!("<U{longest}")
}

/// Writes one uncompressed member `name.npy` (as `np.savez` does) with numpy dtype `descr` (e.g.
/// `<f8`, `<U12`) and `shape` (outermost first, `[]` for a scalar) from `items` in C order. Fails
/// if `descr` does not parse or the number of items disagrees with the shape.
pub fn write_array<'a, T, W>(
    npz: &mut NpzWriter<W>,
    name: &str,
    descr: &str,
    shape: &[u64],
    items: impl IntoIterator<Item = &'a T>,
) -> io::Result<()>
where
    T: Serialize + ?Sized + 'a,
    W: Write + Seek,
{
    let ts = descr.parse().map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{descr}: {e}")))?;
    // A fixed member time (the zip epoch, 1980-01-01) instead of the clock's: the same motion gives
    // the same bytes.
    let options = npyz::zip::write::FileOptions::default()
        .compression_method(npyz::zip::CompressionMethod::Stored)
        .last_modified_time(npyz::zip::DateTime::default());
    let mut w = npz.array::<T>(name, options)?.dtype(DType::Plain(ts)).shape(shape).begin_nd()?;
    for item in items {
        w.push(item)?;
    }
    // Checks that the element count matches the shape.
    w.finish()
}

/// Read a canonical npz written by [`write_canonical_npz`]: the motion and its `source_rig`.
///
/// Checks the shapes of the per-frame arrays against each other and that `joint_names` is the
/// canonical joint order, so a file of another layout is not misread as this one.
pub fn read_canonical_npz(path: impl AsRef<Path>) -> Result<(CanonicalMotion, String), NpzError> {
    let mut r = NpzReader::open(path)?;
    let poses = r.read_f64("poses")?;
    let t = match poses.shape.as_slice() {
        [t, d] if *d == POSE_DIM => *t,
        _ => return Err(r.at("poses").shape(&format!("(T, {POSE_DIM})"), poses.shape)),
    };
    let mut per_frame_3 = |name: &str| -> Result<Vec<f32>, NpzError> {
        let a = r.read_f64(name)?;
        if a.shape != [t, 3] {
            return Err(r.at(name).shape(&format!("(T, 3) with T = {t} from poses"), a.shape));
        }
        narrow_finite(r.at(name), &a.data, 3)
    };
    let root_orient = per_frame_3("root_orient")?;
    let trans = per_frame_3("trans")?;
    let fps = r.read_scalar_f64("fps")?;
    if !crate::motion::fps_is_plausible(fps) {
        return Err(r.at("fps").malformed(format!("frame rate {fps} is outside 0.1..10000 fps")));
    }
    let (names, _) = r.read_strings("joint_names")?;
    if names.iter().map(String::as_str).ne(skeleton::JOINT_NAMES) {
        return Err(r.at("joint_names").malformed(format!("{names:?} is not the canonical joint order")));
    }
    let source_rig = r.read_string("source_rig")?;
    let poses = narrow_finite(r.at("poses"), &poses.data, POSE_DIM)?;
    Ok((CanonicalMotion { fps, poses, root_orient, trans }, source_rig))
}

/// `values` (rows of `width`) as f32, every one finite after the narrowing: a float64 1e308 is a
/// finite f64 but an infinite f32, and no canonical motion holds a non-finite number.
fn narrow_finite(at: At<'_>, values: &[f64], width: usize) -> Result<Vec<f32>, NpzError> {
    let narrowed: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    match narrowed.iter().position(|v| !v.is_finite()) {
        None => Ok(narrowed),
        Some(i) => Err(at.malformed(format!("frame {}, column {}: value {:?} is not a finite f32", i / width, i % width, values[i]))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;
    use std::io::Read;

    fn sample(t: usize) -> CanonicalMotion {
        let poses = (0..t * POSE_DIM).map(|i| (i as f32 * 0.013).sin()).collect();
        let root_orient = (0..t * 3).map(|i| (i as f32 * 0.1).cos() * 0.5).collect();
        let trans = (0..t * 3).map(|i| i as f32 * 0.25 - 1.0).collect();
        CanonicalMotion { fps: 29.97, poses, root_orient, trans }
    }

    /// A raw npz of `<f8`/`<f4` numeric members and string members, written straight through npyz.
    fn write_raw(path: &Path, f64s: &[(&str, &str, &[u64], &[f64])], strs: &[(&str, &str, &[u64], &[&str])]) {
        let mut npz = NpzWriter::create(path).unwrap();
        for (name, descr, shape, values) in f64s {
            if descr.ends_with("f4") {
                let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
                write_array::<f32, _>(&mut npz, name, descr, shape, &v).unwrap();
            } else {
                write_array::<f64, _>(&mut npz, name, descr, shape, *values).unwrap();
            }
        }
        for (name, descr, shape, values) in strs {
            write_array::<str, _>(&mut npz, name, descr, shape, values.iter().copied()).unwrap();
        }
        npz.zip_writer().finish().unwrap();
    }

    #[test]
    fn canonical_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.npz");
        let m = sample(7);
        write_canonical_npz(&path, &m, "cmu_bvh").unwrap();
        let (back, rig) = read_canonical_npz(&path).unwrap();
        assert_eq!(back, m);
        assert_eq!(rig, "cmu_bvh");
        // Overwriting goes through the same atomic path and leaves no temp files behind.
        write_canonical_npz(&path, &sample(2), "").unwrap();
        assert_eq!(read_canonical_npz(&path).unwrap(), (sample(2), String::new()));
        let entries: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(entries, vec![std::ffi::OsString::from("m.npz")]);
    }

    /// The same motion written twice, a second apart, gives the same bytes (no clock in the zip).
    #[test]
    fn canonical_files_are_byte_reproducible() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
        write_canonical_npz(&a, &sample(3), "cmu-mb31").unwrap();
        std::thread::sleep(std::time::Duration::from_millis(2100));
        write_canonical_npz(&b, &sample(3), "cmu-mb31").unwrap();
        assert_eq!(fs::read(&a).unwrap(), fs::read(&b).unwrap());
    }

    #[test]
    fn canonical_zero_frames_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.npz");
        let m = sample(0);
        write_canonical_npz(&path, &m, "x").unwrap();
        assert_eq!(read_canonical_npz(&path).unwrap().0, m);
    }

    #[test]
    fn canonical_members_and_headers_are_numpy_style() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.npz");
        write_canonical_npz(&path, &sample(5), "lafan1").unwrap();
        let mut zip = zip::ZipArchive::new(File::open(&path).unwrap()).unwrap();
        let mut names: Vec<_> = zip.file_names().map(str::to_owned).collect();
        names.sort();
        let expected = [
            "fps.npy",
            "joint_names.npy",
            "parents.npy",
            "poses.npy",
            "rest_offsets.npy",
            "root_orient.npy",
            "source_rig.npy",
            "trans.npy",
        ];
        assert_eq!(names, expected);
        let header = |zip: &mut zip::ZipArchive<File>, member: &str| {
            let mut bytes = Vec::new();
            zip.by_name(member).unwrap().read_to_end(&mut bytes).unwrap();
            assert_eq!(&bytes[..6], b"\x93NUMPY");
            let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            String::from_utf8(bytes[10..10 + len].to_vec()).unwrap()
        };
        let h = header(&mut zip, "poses.npy");
        assert!(h.contains("'descr': '<f4'"), "{h}");
        assert!(h.contains("'shape': (5, 63, )"), "{h}");
        assert!(h.contains("'fortran_order': False"), "{h}");
        let h = header(&mut zip, "fps.npy");
        assert!(h.contains("'descr': '<f8'") && h.contains("'shape': ()"), "{h}");
        let h = header(&mut zip, "joint_names.npy");
        assert!(h.contains("'descr': '<U14'") && h.contains("'shape': (22, )"), "{h}");
        let h = header(&mut zip, "parents.npy");
        assert!(h.contains("'descr': '<i4'"), "{h}");
        let h = header(&mut zip, "source_rig.npy");
        assert!(h.contains("'descr': '<U6'") && h.contains("'shape': ()"), "{h}");

        let mut r = NpzReader::open(&path).unwrap();
        assert_eq!(r.read_strings("joint_names").unwrap().0, skeleton::JOINT_NAMES);
        let parents = r.read_f64("parents").unwrap();
        assert_eq!(parents.shape, [22]);
        assert_eq!(parents.data, skeleton::PARENTS.map(f64::from));
        assert_eq!(r.read_f64("rest_offsets").unwrap().shape, [22, 3]);
    }

    #[test]
    fn reads_strings_scalars_and_integer_dtypes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("raw.npz");
        write_raw(
            &path,
            &[("rate", "<f8", &[], &[120.0]), ("one", ">f4", &[1], &[2.5])],
            &[("g_u", "<U6", &[], &["female"]), ("g_s", "|S6", &[], &["male"]), ("g_1", "<U7", &[1], &["neutral"])],
        );
        let mut npz = NpzWriter::create(dir.path().join("ints.npz")).unwrap();
        let mut w = npz.array::<i64>("i8", Default::default()).unwrap().default_dtype().shape(&[2]).begin_nd().unwrap();
        w.extend([-3i64, 4]).unwrap();
        w.finish().unwrap();
        let mut w = npz.array::<i32>("i4", Default::default()).unwrap().default_dtype().shape(&[1]).begin_nd().unwrap();
        w.push(&7).unwrap();
        w.finish().unwrap();
        npz.zip_writer().finish().unwrap();

        let mut r = NpzReader::open(&path).unwrap();
        assert_eq!(r.read_scalar_f64("rate").unwrap(), 120.0);
        assert_eq!(r.read_f64("rate").unwrap().shape, Vec::<usize>::new());
        assert_eq!(r.read_scalar_f64("one").unwrap(), 2.5);
        assert_eq!(r.read_string("g_u").unwrap(), "female");
        assert_eq!(r.read_string("g_s").unwrap(), "male");
        assert_eq!(r.read_string("g_1").unwrap(), "neutral");
        assert!(matches!(r.read_f64("g_u"), Err(NpzError::Dtype { .. })));
        assert!(matches!(r.read_string("rate"), Err(NpzError::Dtype { .. })));
        let mut names = r.names();
        names.sort();
        assert_eq!(names, ["g_1", "g_s", "g_u", "one", "rate"]);
        assert!(r.contains("rate") && !r.contains("rat"));

        let mut r = NpzReader::open(dir.path().join("ints.npz")).unwrap();
        assert_eq!(r.read_f64("i8").unwrap().data, [-3.0, 4.0]);
        assert_eq!(r.read_scalar_f64("i4").unwrap(), 7.0);
        assert!(matches!(r.read_scalar_f64("i8"), Err(NpzError::Shape { .. })));
    }

    #[test]
    fn fortran_order_is_converted_to_c_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.npz");
        let mut npz = NpzWriter::create(&path).unwrap();
        // Logical [[0, 1, 2], [3, 4, 5]] stored column-major.
        let mut w = npz
            .array::<f64>("a", Default::default())
            .unwrap()
            .default_dtype()
            .shape(&[2, 3])
            .order(npyz::Order::Fortran)
            .begin_nd()
            .unwrap();
        w.extend([0.0, 3.0, 1.0, 4.0, 2.0, 5.0]).unwrap();
        w.finish().unwrap();
        npz.zip_writer().finish().unwrap();
        let a = NpzReader::open(&path).unwrap().read_f64("a").unwrap();
        assert_eq!(a.shape, [2, 3]);
        assert_eq!(a.data, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    /// An `.npy` member of header dict `dict` (e.g. `{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }`)
    /// and raw `data`, as numpy lays it out (version 1.0, header padded to 64 bytes).
    fn raw_npy(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut header = dict.to_owned();
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(data);
        out
    }

    /// An npz at `path` holding `members` (name without `.npy`, bytes), deflated or stored.
    fn raw_npz(path: &Path, members: &[(&str, Vec<u8>)], deflate: bool) {
        let mut zip = zip::ZipWriter::new(File::create(path).unwrap());
        let method = if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
        let options = zip::write::SimpleFileOptions::default().compression_method(method).large_file(true);
        for (name, bytes) in members {
            zip.start_file(format!("{name}.npy"), options).unwrap();
            zip.write_all(bytes).unwrap();
        }
        zip.finish().unwrap();
    }

    /// Issue 20: a shape the member's bytes cannot hold is an error before any allocation, naming the
    /// array, the shape, the bytes it needs and the bytes present; an overflowing shape too.
    #[test]
    fn a_shape_the_member_cannot_hold_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<u8> = (0..2 * 63).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let good = dir.path().join("good.npz");
        raw_npz(&good, &[("poses", raw_npy("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 63), }", &data))], false);
        assert_eq!(NpzReader::open(&good).unwrap().read_f64("poses").unwrap().data.len(), 126);

        let lie = dir.path().join("lie.npz");
        raw_npz(&lie, &[("poses", raw_npy("{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000, 63), }", &data))], false);
        let err = NpzReader::open(&lie).unwrap().read_f64("poses").unwrap_err();
        let msg = err.to_string();
        assert!(matches!(&err, NpzError::Malformed { array, .. } if array == "poses"), "{msg}");
        assert!(msg.contains("lie.npz") && msg.contains("1000000000, 63") && msg.contains("252000000000 bytes"), "{msg}");

        let overflow = dir.path().join("overflow.npz");
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }";
        raw_npz(&overflow, &[("poses", raw_npy(dict, &data))], true);
        let msg = NpzReader::open(&overflow).unwrap().read_f64("poses").unwrap_err().to_string();
        assert!(msg.contains("more than 2^64"), "{msg}");
    }

    /// Issue 20 (found by wbwam-fuzz): a version-2 header length field larger than the member is an
    /// error before npyz allocates it (it asked 4 GiB); a `<U0` array of 2^63 - 1 empty strings is
    /// refused by the size check instead of being built until memory runs out.
    #[test]
    fn header_length_and_zero_size_items_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend(0x7263_7365u32.to_le_bytes());
        let lie = dir.path().join("header.npz");
        raw_npz(&lie, &[("joint_names", v2)], false);
        let msg = NpzReader::open(&lie).unwrap().read_strings("joint_names").unwrap_err().to_string();
        assert!(msg.contains("header.npz") && msg.contains("header length field says 1919120229 bytes"), "{msg}");

        let empty = dir.path().join("u0.npz");
        let dict = "{'descr': '<U0', 'fortran_order': False, 'shape': (9223372036854775807,), }";
        raw_npz(&empty, &[("joint_names", raw_npy(dict, &[]))], false);
        let msg = NpzReader::open(&empty).unwrap().read_strings("joint_names").unwrap_err().to_string();
        assert!(msg.contains("needs 9223372036854775807 bytes"), "{msg}");
    }

    /// Issue 20 (found by wbwam-fuzz): a float64 canonical file whose values overflow f32 is refused
    /// naming the array, frame and column, never narrowed to infinity; so is an absurd frame rate.
    #[test]
    fn canonical_values_must_stay_finite_as_f32() {
        let dir = tempfile::tempdir().unwrap();
        let names: Vec<&str> = skeleton::JOINT_NAMES.to_vec();
        let nd = unicode_descr(&names);
        let write = |path: &Path, trans_z: f64, fps: f64| {
            let poses = vec![0.1; 2 * POSE_DIM];
            let trans = [0.0, 0.9, 0.0, 0.0, 0.9, trans_z];
            write_raw(
                path,
                &[("poses", "<f8", &[2, 63], &poses), ("root_orient", "<f8", &[2, 3], &[0.0; 6]), ("trans", "<f8", &[2, 3], &trans), ("fps", "<f8", &[], &[fps])],
                &[("joint_names", &nd, &[22], &names), ("source_rig", "<U3", &[], &["cmu"])],
            );
        };
        let good = dir.path().join("good.npz");
        write(&good, 1.0, 30.0);
        assert_eq!(read_canonical_npz(&good).unwrap().0.trans[5], 1.0);
        let big = dir.path().join("big.npz");
        write(&big, 1e308, 30.0);
        let msg = read_canonical_npz(&big).unwrap_err().to_string();
        assert!(msg.contains("big.npz") && msg.contains("`trans`") && msg.contains("frame 1, column 2: value 1e308"), "{msg}");
        let slow = dir.path().join("slow.npz");
        write(&slow, 1.0, 4.7e-10);
        let msg = read_canonical_npz(&slow).unwrap_err().to_string();
        assert!(msg.contains("`fps`") && msg.contains("outside 0.1..10000 fps"), "{msg}");
    }

    /// Issue 20: a deflated member that inflates past 48 MiB plus the archive's size is refused at
    /// the cap (64 MiB of zeros deflate to about 64 KiB); one below the cap reads.
    #[test]
    fn a_deflate_bomb_is_refused_at_the_cap() {
        let dir = tempfile::tempdir().unwrap();
        let n = (64 << 20) / 8;
        let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({n},), }}");
        let bomb = dir.path().join("bomb.npz");
        raw_npz(&bomb, &[("dof_pos", raw_npy(&dict, &vec![0u8; 64 << 20]))], true);
        assert!(fs::metadata(&bomb).unwrap().len() < 1 << 20);
        let err = NpzReader::open(&bomb).unwrap().read_f64("dof_pos").unwrap_err();
        assert!(matches!(&err, NpzError::TooLarge { array, .. } if array == "dof_pos"), "{err}");
        assert!(err.to_string().contains("bomb.npz") && err.to_string().contains("decompression bombs"), "{err}");

        let n = (8 << 20) / 8;
        let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({n},), }}");
        let fine = dir.path().join("fine.npz");
        raw_npz(&fine, &[("dof_pos", raw_npy(&dict, &vec![0u8; 8 << 20]))], true);
        assert_eq!(NpzReader::open(&fine).unwrap().read_f64("dof_pos").unwrap().data.len(), n);
    }

    #[test]
    fn errors_name_path_and_array() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("partial.npz");
        write_raw(&path, &[("poses", "<f4", &[2, 63], &[0.0; 126])], &[]);
        let err = read_canonical_npz(&path).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(&err, NpzError::Missing { array, .. } if array == "root_orient"), "{msg}");
        assert!(msg.contains("partial.npz") && msg.contains("root_orient") && msg.contains("poses"), "{msg}");

        let bad_shape = dir.path().join("shape.npz");
        write_raw(&bad_shape, &[("poses", "<f4", &[2, 60], &[0.0; 120])], &[]);
        let msg = read_canonical_npz(&bad_shape).unwrap_err().to_string();
        assert!(msg.contains("shape.npz") && msg.contains("[2, 60]") && msg.contains("(T, 63)"), "{msg}");

        let text = dir.path().join("notes.npz");
        fs::write(&text, "just some text, no zip here").unwrap();
        let err = NpzReader::open(&text).err().unwrap();
        assert!(matches!(err, NpzError::NotAZip { .. }), "{err}");
        assert!(err.to_string().contains("notes.npz"), "{err}");

        let err = NpzReader::open(dir.path().join("absent.npz")).err().unwrap();
        assert!(matches!(err, NpzError::Io { .. }) && err.to_string().contains("absent.npz"), "{err}");
    }

    #[test]
    fn inconsistent_motion_is_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.npz");
        let mut m = sample(3);
        m.trans.pop();
        let err = write_canonical_npz(&path, &m, "x").unwrap_err();
        assert!(matches!(&err, NpzError::Shape { array, .. } if array == "trans"), "{err}");
        assert!(!path.exists());
    }
}
