//! What a policy sees and returns, and the `Policy` trait that in-process and served policies share.

use crate::{PolicyError, StateHistory, HISTORY};

/// An 8-bit RGB image, rows top to bottom, pixels left to right, 3 bytes (R, G, B) per pixel (HWC).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels (W).
    pub width: usize,
    /// Height in pixels (H).
    pub height: usize,
    /// `height * width * 3` bytes, (H, W, 3) row-major.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// An image from its HWC bytes; errors unless `data.len() == height * width * 3`.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, PolicyError> {
        let image = Self { width, height, data };
        image.check()?;
        Ok(image)
    }

    /// Checks the byte count (the fields are public, so the encoder checks again before sending).
    pub fn check(&self) -> Result<(), PolicyError> {
        let expected = self.width.checked_mul(self.height).and_then(|n| n.checked_mul(3));
        if expected == Some(self.data.len()) {
            Ok(())
        } else {
            Err(PolicyError::ImageSize { width: self.width, height: self.height, len: self.data.len() })
        }
    }
}

/// One query's worth of input: an optional egocentric image, proprioception, its recent history and the
/// instruction.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The egocentric camera image (224 x 224 in the G1 suite), if the task renders one.
    pub image: Option<RgbImage>,
    /// Proprioception; in the G1 suite 36 values: 29 joint positions (rad) then the root pose
    /// x, y, z (m), qx, qy, qz, qw.
    pub state: Vec<f32>,
    /// The motion history: the states of the last [`HISTORY`] control steps (30 Hz in the G1 suite), oldest
    /// first, newest last, each laid out (and in the units of) `state`: shape (HISTORY, `state.len()`). The
    /// newest row equals `state`; at an episode's first step every row is the first state. Built by
    /// [`StateHistory`], which owns that rule.
    pub state_history: Vec<Vec<f32>>,
    /// The language instruction.
    pub prompt: String,
}

impl Observation {
    /// The observation of an episode's first step: `state_history` is `state` repeated [`HISTORY`] times.
    pub fn new(image: Option<RgbImage>, state: Vec<f32>, prompt: impl Into<String>) -> Self {
        Self::from_history(image, &StateHistory::new(&state), prompt)
    }

    /// An observation from a history: `state` is its newest row, `state_history` all its rows.
    pub fn from_history(image: Option<RgbImage>, history: &StateHistory, prompt: impl Into<String>) -> Self {
        Self { image, state: history.newest().to_vec(), state_history: history.to_rows(), prompt: prompt.into() }
    }

    /// Checks that `state_history` has [`HISTORY`] rows of `state.len()` values (the fields are public, so the
    /// encoder checks before sending).
    pub fn check_history(&self) -> Result<(), PolicyError> {
        let dim = self.state.len();
        if self.state_history.len() == HISTORY && self.state_history.iter().all(|row| row.len() == dim) {
            Ok(())
        } else {
            let lengths: Vec<usize> = self.state_history.iter().map(Vec::len).collect();
            let found = format!("{} rows of lengths {lengths:?}", lengths.len());
            Err(PolicyError::HistoryShape { found, expected: [HISTORY, dim] })
        }
    }
}

/// A chunk of future actions, `horizon` rows of `dim` values (e.g. 32 x 34), executed one row per control
/// step (30 Hz in the G1 suite) before the policy is queried again.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionChunk {
    horizon: usize,
    dim: usize,
    values: Vec<f32>,
}

impl ActionChunk {
    /// A chunk from row-major (horizon, dim) values; errors unless both are at least 1 and
    /// `values.len() == horizon * dim`.
    pub fn new(horizon: usize, dim: usize, values: Vec<f32>) -> Result<Self, PolicyError> {
        if horizon >= 1 && dim >= 1 && horizon.checked_mul(dim) == Some(values.len()) {
            Ok(Self { horizon, dim, values })
        } else {
            Err(PolicyError::ChunkSize { horizon, dim, len: values.len() })
        }
    }

    /// The number of rows (control steps).
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The number of values per row (action dimensions).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Row `t` (the action for control step `t`); panics if `t >= horizon`, like slice indexing.
    pub fn row(&self, t: usize) -> &[f32] {
        assert!(t < self.horizon, "action row {t} out of range: horizon {}", self.horizon);
        &self.values[t * self.dim..(t + 1) * self.dim]
    }

    /// The rows in order.
    pub fn rows(&self) -> std::slice::ChunksExact<'_, f32> {
        self.values.chunks_exact(self.dim)
    }

    /// All values, row-major (horizon, dim).
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The values, row-major (horizon, dim), by value.
    pub fn into_values(self) -> Vec<f32> {
        self.values
    }
}

/// What a policy says about itself: a served policy's metadata map as the server sent it (converted to
/// JSON values, see `msgpack_numpy::to_json`), or what an in-process policy declares.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolicyMetadata {
    /// The entries (sorted by key).
    pub fields: serde_json::Map<String, serde_json::Value>,
}

impl PolicyMetadata {
    /// The value under `key`, if any.
    pub fn get(&self, key: &str) -> Option<&serde_json::Value> {
        self.fields.get(key)
    }
}

/// A policy: observations in, action chunks out. Implemented in-process and by `WebsocketPolicy`.
pub trait Policy {
    /// What the policy says about itself.
    fn metadata(&self) -> &PolicyMetadata;

    /// The action chunk for one observation.
    fn infer(&mut self, obs: &Observation) -> Result<ActionChunk, PolicyError>;

    /// Where the last `infer` spent its time, for a server's `policy_timing` (values in milliseconds, by
    /// part); `None` (the default) if the policy does not say.
    fn last_timing(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        None
    }

    /// Called at the start of an episode. A local hook only: the openpi wire protocol has no reset message,
    /// so a served policy ignores it.
    fn reset(&mut self) {}
}
