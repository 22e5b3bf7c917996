//! The parameter store: every trainable tensor of a model in one flat buffer, with a gradient
//! buffer of the same layout, so that zeroing, clipping and AdamW are single parallel loops.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};

use crate::bf16::{Bf16Error, Bf16Matrix};

/// A handle to one named tensor in a [`ParamStore`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ParamId(usize);

/// One named tensor: its shape and where it lives in the flat buffers.
#[derive(Clone, Debug)]
pub struct ParamEntry {
    /// Name as in the saved file (the PyTorch reference's `state_dict` name).
    pub name: String,
    /// Shape, row-major.
    pub shape: Vec<usize>,
    /// First element in the flat buffers.
    pub offset: usize,
    /// Number of elements.
    pub len: usize,
}

/// Errors reading or writing parameters.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file could not be written atomically.
    #[error(transparent)]
    Write(#[from] wbwam_atomic::AtomicError),
    /// The file is not valid safetensors.
    #[error("{path}: not a safetensors file: {message}")]
    Format {
        /// File.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A tensor the model needs is absent.
    #[error("{path}: tensor {name} is missing")]
    Missing {
        /// File.
        path: PathBuf,
        /// Tensor name.
        name: String,
    },
    /// A tensor has the wrong shape or dtype.
    #[error("{path}: tensor {name} is {found}, the model needs f32 {expected:?}")]
    Mismatch {
        /// File.
        path: PathBuf,
        /// Tensor name.
        name: String,
        /// What the file holds.
        found: String,
        /// Shape the model needs.
        expected: Vec<usize>,
    },
}

/// All trainable tensors of a model, with their gradients.
#[derive(Clone, Debug, Default)]
pub struct ParamStore {
    entries: Vec<ParamEntry>,
    by_name: HashMap<String, ParamId>,
    /// Put before every name [`Self::add`] registers (a model of several parts: `video.`).
    prefix: String,
    /// Every parameter, concatenated in registration order.
    pub data: Vec<f32>,
    /// Gradients, same layout as `data`; allocated on first use, so inference-only models
    /// (the 446 M-parameter `paper` preset) do not pay for them.
    pub grad: Vec<f32>,
    /// bf16 copies of the matrices for inference ([`Self::store_bf16`]), by [`ParamId`];
    /// dropped by every mutable access that goes through the store's methods.
    bf16: Option<Vec<Option<Bf16Matrix>>>,
}

impl ParamStore {
    /// An empty store.
    pub fn new() -> ParamStore {
        ParamStore::default()
    }

    /// Sets the prefix of the names registered from now on (`""` for none).
    pub fn set_prefix(&mut self, prefix: &str) {
        self.prefix = prefix.to_string();
    }

    /// The prefix [`Self::add`] puts before names.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Registers a zero-filled tensor under `prefix + name`. Panics on a duplicate name (a
    /// programming error).
    pub fn add(&mut self, name: &str, shape: &[usize]) -> ParamId {
        let name = &format!("{}{name}", self.prefix);
        assert!(!self.by_name.contains_key(name), "parameter {name} registered twice");
        let len = shape.iter().product();
        let id = ParamId(self.entries.len());
        self.entries.push(ParamEntry { name: name.to_string(), shape: shape.to_vec(), offset: self.data.len(), len });
        self.by_name.insert(name.to_string(), id);
        self.data.resize(self.data.len() + len, 0.0);
        id
    }

    /// Total number of scalars.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when no parameter is registered.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// All entries in registration order.
    pub fn entries(&self) -> &[ParamEntry] {
        &self.entries
    }

    /// The entry of a handle.
    pub fn entry(&self, id: ParamId) -> &ParamEntry {
        &self.entries[id.0]
    }

    /// Looks a tensor up by name.
    pub fn id(&self, name: &str) -> Option<ParamId> {
        self.by_name.get(name).copied()
    }

    /// Values of a tensor.
    pub fn get(&self, id: ParamId) -> &[f32] {
        let e = &self.entries[id.0];
        &self.data[e.offset..e.offset + e.len]
    }

    /// Mutable values of a tensor.
    pub fn get_mut(&mut self, id: ParamId) -> &mut [f32] {
        self.bf16 = None;
        let e = &self.entries[id.0];
        &mut self.data[e.offset..e.offset + e.len]
    }

    /// Gradient of a tensor (empty before the first backward pass).
    pub fn grad(&self, id: ParamId) -> &[f32] {
        let e = &self.entries[id.0];
        self.grad.get(e.offset..e.offset + e.len).unwrap_or(&[])
    }

    /// Splits the store into read-only values and a gradient view, for backward passes.
    pub fn split(&mut self) -> (ParamValues<'_>, Grads<'_>) {
        // Training is f32: the values a backward pass sees are the ones it updates.
        self.bf16 = None;
        if self.grad.len() != self.data.len() {
            self.grad.resize(self.data.len(), 0.0);
        }
        (ParamValues { entries: &self.entries, data: &self.data, bf16: None }, Grads { entries: &self.entries, grad: &mut self.grad })
    }

    /// Read-only values view.
    pub fn values(&self) -> ParamValues<'_> {
        ParamValues { entries: &self.entries, data: &self.data, bf16: self.bf16.as_deref() }
    }

    /// Stores a bf16 copy of every matrix (rank-2 tensor), which [`Self::values`] then hands to
    /// [`crate::linear::Linear::forward`] (see [`crate::bf16`]); returns the bytes it holds.
    /// Refused where the CPU or the kernels cannot run bf16. Call it after loading: a later
    /// [`Self::split`], [`Self::get_mut`] or load drops the copy (writes to `data` directly
    /// do not; inference code makes none).
    pub fn store_bf16(&mut self) -> Result<usize, Bf16Error> {
        crate::bf16::available()?;
        let tables: Vec<Option<Bf16Matrix>> = self
            .entries
            .iter()
            .map(|e| match e.shape[..] {
                [rows, cols] => Some(Bf16Matrix::from_f32(&self.data[e.offset..e.offset + e.len], rows, cols)),
                _ => None,
            })
            .collect();
        let bytes = tables.iter().flatten().map(|m| 2 * m.data.len()).sum();
        self.bf16 = Some(tables);
        Ok(bytes)
    }

    /// Whether [`Self::store_bf16`]'s copy is held.
    pub fn has_bf16(&self) -> bool {
        self.bf16.is_some()
    }

    /// Sets every gradient to zero.
    pub fn zero_grad(&mut self) {
        if self.grad.len() != self.data.len() {
            self.grad.resize(self.data.len(), 0.0);
        }
        crate::parallel::fill(&mut self.grad, 0.0);
    }

    /// The tensors as safetensors bytes, f32 little-endian, with `metadata`.
    pub fn to_safetensors(&self, metadata: Option<HashMap<String, String>>) -> Vec<u8> {
        let bytes: &[u8] = bytemuck_f32(&self.data);
        let views: Vec<(String, TensorView<'_>)> = self
            .entries
            .iter()
            .map(|e| {
                let b = &bytes[e.offset * 4..(e.offset + e.len) * 4];
                (e.name.clone(), TensorView::new(Dtype::F32, e.shape.clone(), b).expect("shape matches length"))
            })
            .collect();
        safetensors::serialize(views, &metadata).expect("serializing in-memory f32 tensors cannot fail")
    }

    /// Fills every registered tensor from safetensors bytes (extra tensors are ignored).
    pub fn load_safetensors(&mut self, bytes: &[u8], path: &Path) -> Result<(), ParamError> {
        self.load_prefixed(bytes, path, "")
    }

    /// As [`Self::load_safetensors`], reading tensor `prefix + name` for each parameter.
    pub fn load_prefixed(&mut self, bytes: &[u8], path: &Path, prefix: &str) -> Result<(), ParamError> {
        self.load_renamed(bytes, path, |name| Some(format!("{prefix}{name}")))
    }

    /// Fills the parameters whose names start with `scope` from a file that names them without
    /// it (one part of a larger model from that part's own checkpoint); the others are kept.
    pub fn load_scope(&mut self, bytes: &[u8], path: &Path, scope: &str) -> Result<(), ParamError> {
        self.load_renamed(bytes, path, |name| name.strip_prefix(scope).map(str::to_string))
    }

    /// Fills each parameter for which `file_name(name)` gives a tensor name from that tensor.
    fn load_renamed(&mut self, bytes: &[u8], path: &Path, file_name: impl Fn(&str) -> Option<String>) -> Result<(), ParamError> {
        self.bf16 = None;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| ParamError::Format { path: path.to_path_buf(), message: e.to_string() })?;
        for i in 0..self.entries.len() {
            let (shape, offset, len) = {
                let e = &self.entries[i];
                (e.shape.clone(), e.offset, e.len)
            };
            let Some(full) = file_name(&self.entries[i].name) else { continue };
            let t = st.tensor(&full).map_err(|_| ParamError::Missing { path: path.to_path_buf(), name: full.clone() })?;
            if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
                return Err(ParamError::Mismatch {
                    path: path.to_path_buf(),
                    name: full,
                    found: format!("{:?} {:?}", t.dtype(), t.shape()),
                    expected: shape,
                });
            }
            read_f32_into(t.data(), &mut self.data[offset..offset + len]);
        }
        Ok(())
    }

    /// Writes the parameters to `path` atomically (temporary name, then rename).
    pub fn save(&self, path: &Path, metadata: Option<HashMap<String, String>>) -> Result<(), ParamError> {
        Ok(wbwam_atomic::write(path, &self.to_safetensors(metadata))?)
    }

    /// Reads the parameters from a safetensors file.
    pub fn load(&mut self, path: &Path) -> Result<(), ParamError> {
        let bytes = std::fs::read(path).map_err(|source| ParamError::Io { path: path.to_path_buf(), source })?;
        self.load_safetensors(&bytes, path)
    }
}

/// Read-only parameter values, borrowed from a [`ParamStore`].
#[derive(Clone, Copy)]
pub struct ParamValues<'a> {
    entries: &'a [ParamEntry],
    data: &'a [f32],
    bf16: Option<&'a [Option<Bf16Matrix>]>,
}

impl<'a> ParamValues<'a> {
    /// Values of a tensor.
    pub fn get(&self, id: ParamId) -> &'a [f32] {
        let e = &self.entries[id.0];
        &self.data[e.offset..e.offset + e.len]
    }

    /// The bf16 copy of a matrix, where the store holds one ([`ParamStore::store_bf16`]).
    pub fn bf16(&self, id: ParamId) -> Option<&'a Bf16Matrix> {
        self.bf16.and_then(|t| t[id.0].as_ref())
    }
}

/// Mutable gradients, borrowed from a [`ParamStore`].
pub struct Grads<'a> {
    entries: &'a [ParamEntry],
    grad: &'a mut [f32],
}

impl Grads<'_> {
    /// Gradient of a tensor, to accumulate into.
    pub fn get(&mut self, id: ParamId) -> &mut [f32] {
        let e = &self.entries[id.0];
        &mut self.grad[e.offset..e.offset + e.len]
    }

    /// Gradients of two distinct tensors at once (a Linear's weight and bias).
    pub fn pair(&mut self, a: ParamId, b: ParamId) -> (&mut [f32], &mut [f32]) {
        let (ea, eb) = (&self.entries[a.0], &self.entries[b.0]);
        assert!(ea.offset + ea.len <= eb.offset || eb.offset + eb.len <= ea.offset, "pair of overlapping tensors");
        let ptr = self.grad.as_mut_ptr();
        // SAFETY: the two ranges are disjoint (asserted) and inside `grad`.
        unsafe {
            (
                std::slice::from_raw_parts_mut(ptr.add(ea.offset), ea.len),
                std::slice::from_raw_parts_mut(ptr.add(eb.offset), eb.len),
            )
        }
    }
}

/// The bytes of an f32 slice (little-endian on the supported targets).
pub fn bytemuck_f32(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding or invalid bit patterns as bytes; the length is exact.
    unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, std::mem::size_of_val(v)) }
}

/// Decodes little-endian f32 bytes into `out` (bytes may be unaligned in a safetensors buffer).
pub fn read_f32_into(bytes: &[u8], out: &mut [f32]) {
    for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_load_round_trip_and_errors() {
        let mut s = ParamStore::new();
        let a = s.add("a.weight", &[2, 3]);
        let b = s.add("a.bias", &[3]);
        s.get_mut(a).copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, -6.5]);
        s.get_mut(b).copy_from_slice(&[0.5, 0.25, -1.0]);
        let dir = std::env::temp_dir().join(format!("wbwam-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.safetensors");
        s.save(&path, None).unwrap();
        let mut t = ParamStore::new();
        t.add("a.weight", &[2, 3]);
        t.add("a.bias", &[3]);
        t.load(&path).unwrap();
        assert_eq!(t.data, s.data);
        let mut u = ParamStore::new();
        u.add("a.weight", &[3, 2]);
        assert!(matches!(u.load(&path), Err(ParamError::Mismatch { .. })));
        let mut w = ParamStore::new();
        w.add("missing", &[1]);
        assert!(matches!(w.load(&path), Err(ParamError::Missing { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
