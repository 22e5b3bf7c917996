//! Video latents in Wan2.2-TI2V's geometry, and the built-in linear codec that makes them.
//!
//! Geometry (Wan2.2-TI2V-5B's VAE): the current frame is encoded alone, future frames in groups of
//! [`GROUP_FRAMES`] = 4; space is compressed [`SPATIAL_COMPRESSION`] = 16 times in each direction;
//! a latent has [`LATENT_CHANNELS`] = 48 channels. A latent is f32 `(C, h, w)` row-major with
//! `h = w = image_size / 16` (128 x 128 frames: `(48, 8, 8)`, 3072 floats). With an action-to-video
//! ratio of [`ACTION_VIDEO_RATIO`] = 4, a 32-step action chunk at frame `t` has 1 current latent
//! (frame `t`) and [`FUTURE_LATENTS`] = 8 future latents (frames `t+1..t+4`, ..., `t+29..t+32`).
//!
//! Frames are RGB `u8`, `(image_size, image_size, 3)` row-major (HWC), already at the codec's size
//! ([`crate::resize_rgb_area`] takes the demonstrations' 224 x 224 frames there). Pixels enter the
//! codec as `x = p / 127.5 - 1`, in [-1, 1] ([`pixel_to_unit`]), and leave as
//! `p = round((x + 1) * 127.5)` clamped to 0..=255 ([`unit_to_pixel`]).
//!
//! [`PcaCodec`] stands in for the Wan2.2 VAE, which cannot be fetched here: patch-wise PCA, like a
//! 16-strided convolution with 48 output channels. Every latent cell `(i, j)` holds the 48 PCA
//! coefficients of its 16 x 16 pixel patch (x 3 colours = 768 values for the current frame, x 4
//! frames = 3072 for a group), the same basis at every cell; coefficients are standardized per
//! channel to zero mean and unit variance over the fitted patches, so the losses on all channels are
//! on one scale. The decoder is the transpose: decoding then encoding gives back the latent
//! (the encoder is an orthogonal projection onto the 48-dimensional affine subspace).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::pca::{covariance, matmul, top_eigen};

/// Channels of a latent (Wan2.2-TI2V's VAE: 48).
pub const LATENT_CHANNELS: usize = 48;
/// Pixels per latent cell along each image axis (Wan2.2-TI2V's VAE: 16).
pub const SPATIAL_COMPRESSION: usize = 16;
/// Frames per future latent (Wan2.2's temporal compression: 4; the first frame is alone).
pub const GROUP_FRAMES: usize = 4;
/// Action steps per video frame of a latent group: a 32-step chunk spans 32 / 4 = 8 future latents.
pub const ACTION_VIDEO_RATIO: usize = 4;
/// Future latents of a sample: a 32-step chunk at ratio 4, frames `t+1..=t+32`.
pub const FUTURE_LATENTS: usize = 8;
/// Values in one current-frame patch: 16 x 16 pixels x 3 colours, in the order `(py, px, colour)`.
pub const CURRENT_PATCH: usize = SPATIAL_COMPRESSION * SPATIAL_COMPRESSION * 3;
/// Values in one group patch: 4 frames of [`CURRENT_PATCH`], frame-major `(frame, py, px, colour)`.
pub const GROUP_PATCH: usize = GROUP_FRAMES * CURRENT_PATCH;
/// Per-frame projections [`PcaCodec::slot_projections`] returns: the current-frame one and one per
/// group slot.
pub const SLOTS: usize = 1 + GROUP_FRAMES;
/// Smallest standard deviation a channel is divided by, in coefficient units (pixels in [-1, 1],
/// unit basis vectors): a channel varying less than this moves no pixel by more than 1e-4 (0.013 of
/// a grey level); without the floor, data of rank below 48 would blow its empty channels up.
pub const STD_FLOOR: f32 = 1e-4;
/// `format` in a saved codec's metadata.
pub const FORMAT: &str = "wbwam-pca-video-codec";
/// The metadata key of a saved codec's JSON description.
pub const METADATA_KEY: &str = "wbwam_video_codec";
/// Version of the saved format.
const FORMAT_VERSION: u32 = 1;

/// A pixel as the codec sees it: `p / 127.5 - 1`, so 0 -> -1 and 255 -> 1.
pub fn pixel_to_unit(p: u8) -> f32 {
    f32::from(p) / 127.5 - 1.0
}

/// A codec value back to a pixel: `round((x + 1) * 127.5)`, clamped to 0..=255.
pub fn unit_to_pixel(x: f32) -> u8 {
    ((x + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8
}

/// What can go wrong with a codec: bad inputs, a bad configuration, reading or writing files and
/// datasets (each naming its path).
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// A frame does not hold `image_size * image_size * 3` values.
    #[error("frame has {got} values, the codec takes {side}x{side}x3 = {expected}")]
    FrameLength {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
        /// The codec's image side in pixels.
        side: usize,
    },
    /// A latent does not hold `48 * h * w` values.
    #[error("latent has {got} values, the codec's latents are {channels}x{side}x{side} = {expected}")]
    LatentLength {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
        /// Latent channels.
        channels: usize,
        /// Latent side in cells.
        side: usize,
    },
    /// Per-frame projections of the wrong size, or a sample start past the episode.
    #[error("{0}")]
    Projections(String),
    /// The configuration cannot be used.
    #[error("bad codec config: {0}")]
    Config(String),
    /// There is nothing to fit on.
    #[error("cannot fit the codec: {0}")]
    NoData(String),
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The codec file could not be written.
    #[error(transparent)]
    Write(#[from] wbwam_atomic::AtomicError),
    /// A codec file is not safetensors, or not a codec of this format and shape.
    #[error("{path}: not a {FORMAT} file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A dataset's metadata does not say where its videos are.
    #[error("{path}: {reason}")]
    Dataset {
        /// The file (usually `meta/info.json`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Reading a LeRobot dataset failed.
    #[error(transparent)]
    Lerobot(#[from] wbwam_lerobot::LerobotReadError),
    /// Decoding a video failed.
    #[error(transparent)]
    Video(#[from] crate::VideoError),
}

/// A video codec in Wan2.2-TI2V's latent geometry (see the module documentation).
///
/// Frames: RGB `u8` `(image_size, image_size, 3)` row-major. Latents: f32 `(C, h, w)` row-major,
/// standardized per channel, `h = w = image_size / spatial_compression`.
pub trait VideoCodec {
    /// Side of the square frames the codec takes, in pixels.
    fn image_size(&self) -> usize;
    /// Channels of a latent: 48.
    fn latent_channels(&self) -> usize {
        LATENT_CHANNELS
    }
    /// Pixels per latent cell along each axis: 16.
    fn spatial_compression(&self) -> usize {
        SPATIAL_COMPRESSION
    }
    /// Frames per future latent: 4.
    fn group_frames(&self) -> usize {
        GROUP_FRAMES
    }
    /// Latent side in cells, `image_size / spatial_compression`.
    fn latent_side(&self) -> usize {
        self.image_size() / self.spatial_compression()
    }
    /// `[C, h, w]` of one latent.
    fn latent_shape(&self) -> [usize; 3] {
        [self.latent_channels(), self.latent_side(), self.latent_side()]
    }
    /// Floats in one latent, `C * h * w`.
    fn latent_len(&self) -> usize {
        self.latent_shape().iter().product()
    }
    /// Bytes in one frame, `image_size^2 * 3`.
    fn frame_len(&self) -> usize {
        self.image_size() * self.image_size() * 3
    }
    /// The latent `(C, h, w)` of a current frame (encoded alone).
    fn encode_current(&self, frame: &[u8]) -> Result<Vec<f32>, CodecError>;
    /// The latent `(C, h, w)` of 4 consecutive frames, in time order.
    fn encode_group(&self, frames: &[&[u8]; GROUP_FRAMES]) -> Result<Vec<f32>, CodecError>;
    /// The frame a current-frame latent stands for.
    fn decode_current(&self, latent: &[f32]) -> Result<Vec<u8>, CodecError>;
    /// The 4 frames a group latent stands for, in time order.
    fn decode_group(&self, latent: &[f32]) -> Result<[Vec<u8>; GROUP_FRAMES], CodecError>;
}

/// What [`PcaCodec`] is fitted with; also saved with it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PcaCodecConfig {
    /// Side of the square frames, pixels; a positive multiple of 16. At this machine's compute,
    /// 128 (an 8 x 8 x 48 latent) is the size that fits.
    pub image_size: usize,
    /// Most current-frame patches sampled (uniformly, seeded) for the 768-dimensional basis.
    pub max_current_patches: usize,
    /// Most 4-frame group patches sampled for the 3072-dimensional basis (any start frame).
    pub max_group_patches: usize,
    /// Subspace iterations at most per basis.
    pub max_iterations: usize,
    /// Subspace iteration stops when every residual `|C v - lambda v|` is below this times the
    /// largest eigenvalue.
    pub tolerance: f64,
    /// Fraction of each dataset's episodes held out of the fit for the report (the last ones by
    /// episode index; at least one when a dataset has two or more), in [0, 0.5].
    pub heldout_fraction: f64,
    /// The dataset video feature to fit on; `None`: the dataset's only video feature.
    pub video_key: Option<String>,
}

impl Default for PcaCodecConfig {
    fn default() -> Self {
        PcaCodecConfig {
            image_size: 128,
            max_current_patches: 32_768,
            max_group_patches: 16_384,
            max_iterations: 300,
            tolerance: 1e-6,
            heldout_fraction: 0.1,
            video_key: None,
        }
    }
}

impl PcaCodecConfig {
    /// Checks every field (the error names it).
    pub fn validate(&self) -> Result<(), CodecError> {
        let bad = |m: String| Err(CodecError::Config(m));
        if self.image_size == 0 || !self.image_size.is_multiple_of(SPATIAL_COMPRESSION) {
            return bad(format!("image_size {} is not a positive multiple of {SPATIAL_COMPRESSION}", self.image_size));
        }
        if self.max_current_patches == 0 || self.max_group_patches == 0 {
            return bad("max_current_patches and max_group_patches must be positive".into());
        }
        if self.max_iterations == 0 {
            return bad("max_iterations must be positive".into());
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad(format!("tolerance {} is not a positive number", self.tolerance));
        }
        if !(0.0..=0.5).contains(&self.heldout_fraction) {
            return bad(format!("heldout_fraction {} is not in [0, 0.5]", self.heldout_fraction));
        }
        Ok(())
    }
}

/// One PCA basis: the patch mean, 48 orthonormal directions and the coefficients' statistics.
#[derive(Clone, Debug, PartialEq)]
struct Basis {
    /// Patch length (768 or 3072).
    dim: usize,
    /// Mean patch, codec units (dim).
    mean: Vec<f32>,
    /// Orthonormal rows `(48, dim)`, by descending eigenvalue.
    vectors: Vec<f32>,
    /// Mean of each raw coefficient `v_k . x` over the fitted patches (48).
    coef_mean: Vec<f32>,
    /// Standard deviation of each raw coefficient, at least [`STD_FLOOR`] (48).
    coef_std: Vec<f32>,
    /// The covariance's eigenvalues of the 48 directions (48).
    eigenvalues: Vec<f32>,
    /// The covariance's trace: total variance of the patches.
    total_variance: f64,
    /// `vectors . mean` (48), derived.
    mean_proj: Vec<f32>,
}

impl Basis {
    fn new(dim: usize, mean: Vec<f32>, vectors: Vec<f32>, coef_mean: Vec<f32>, coef_std: Vec<f32>, eigenvalues: Vec<f32>, total_variance: f64) -> Basis {
        let mean_proj = vectors.chunks_exact(dim).map(|v| dot32(v, &mean)).collect();
        Basis { dim, mean, vectors, coef_mean, coef_std, eigenvalues, total_variance, mean_proj }
    }

    /// The fraction of the patches' variance the 48 directions hold.
    fn explained_variance(&self) -> f64 {
        self.eigenvalues.iter().map(|&l| f64::from(l)).sum::<f64>() / self.total_variance.max(f64::MIN_POSITIVE)
    }

    /// Raw coefficients `(48, cells)` of `cells` patches (`x`, cells x dim row-major) through the
    /// columns `offset..offset + len` of the basis (a group slot, or the whole basis).
    fn project(&self, x: &[f32], cells: usize, offset: usize, len: usize) -> Vec<f32> {
        let mut out = vec![0f32; LATENT_CHANNELS * cells];
        // (48 x len) rows of stride dim, times X^T (len x cells).
        matmul(LATENT_CHANNELS, len, cells, &self.vectors[offset..], (self.dim, 1), x, (1, len), &mut out);
        out
    }

    /// Standardizes raw coefficients `(48, cells)` in place.
    fn standardize(&self, c: &mut [f32], cells: usize) {
        for (k, row) in c.chunks_exact_mut(cells).enumerate() {
            let (m, s) = (self.coef_mean[k], self.coef_std[k]);
            row.iter_mut().for_each(|v| *v = (*v - m) / s);
        }
    }

    /// The patches `(cells, dim)` a standardized latent `(48, cells)` stands for:
    /// `mean + V^T (z * std + coef_mean - V mean)`.
    fn reconstruct(&self, z: &[f32], cells: usize) -> Vec<f32> {
        let mut d = z.to_vec();
        for (k, row) in d.chunks_exact_mut(cells).enumerate() {
            let (s, shift) = (self.coef_std[k], self.coef_mean[k] - self.mean_proj[k]);
            row.iter_mut().for_each(|v| *v = *v * s + shift);
        }
        let mut x = vec![0f32; cells * self.dim];
        // D^T (cells x 48) times V (48 x dim).
        matmul(cells, LATENT_CHANNELS, self.dim, &d, (1, cells), &self.vectors, (self.dim, 1), &mut x);
        for row in x.chunks_exact_mut(self.dim) {
            row.iter_mut().zip(&self.mean).for_each(|(v, &m)| *v += m);
        }
        x
    }
}

fn dot32(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(&x, &y)| f64::from(x) * f64::from(y)).sum::<f64>() as f32
}

/// Copies cell `(ci, cj)`'s 16 x 16 x 3 patch of the frame (`side x side x 3`) into `out` (768
/// values, `(py, px, colour)` order), converting each value with `f`.
fn gather_patch<T: Copy, U>(frame: &[T], side: usize, ci: usize, cj: usize, out: &mut [U], f: impl Fn(T) -> U) {
    let row = SPATIAL_COMPRESSION * 3;
    for py in 0..SPATIAL_COMPRESSION {
        let start = ((ci * SPATIAL_COMPRESSION + py) * side + cj * SPATIAL_COMPRESSION) * 3;
        for (o, &v) in out[py * row..(py + 1) * row].iter_mut().zip(&frame[start..start + row]) {
            *o = f(v);
        }
    }
}

/// The inverse of [`gather_patch`]: writes a patch back into the frame.
fn scatter_patch<U: Copy>(patch: &[f32], side: usize, ci: usize, cj: usize, frame: &mut [U], f: impl Fn(f32) -> U) {
    let row = SPATIAL_COMPRESSION * 3;
    for py in 0..SPATIAL_COMPRESSION {
        let start = ((ci * SPATIAL_COMPRESSION + py) * side + cj * SPATIAL_COMPRESSION) * 3;
        for (o, &v) in frame[start..start + row].iter_mut().zip(&patch[py * row..(py + 1) * row]) {
            *o = f(v);
        }
    }
}

/// The patch-wise PCA codec (see the module documentation).
///
/// Fitted by [`PcaFitter`] (or [`crate::fit_from_demos`] on LeRobot datasets), saved and loaded as
/// safetensors. Tensors (f32): `current.mean (768)`, `current.basis (48, 768)`,
/// `current.coef_mean (48)`, `current.coef_std (48)`, `current.eigenvalues (48)` and the same
/// `group.*` with 3072; the metadata key [`METADATA_KEY`] holds a JSON description (format, geometry,
/// pixel scaling, resize, the config, the seed and the variances).
#[derive(Clone, Debug, PartialEq)]
pub struct PcaCodec {
    config: PcaCodecConfig,
    seed: u64,
    current: Basis,
    group: Basis,
}

/// Memory and time of the slot-projection cache ([`PcaCodec::slot_projections`],
/// [`EpisodeProjections`]), for the doc comments and reports: floats stored per frame.
pub fn projection_floats_per_frame(image_size: usize) -> usize {
    SLOTS * LATENT_CHANNELS * (image_size / SPATIAL_COMPRESSION).pow(2)
}

impl PcaCodec {
    /// The configuration it was fitted with.
    pub fn config(&self) -> &PcaCodecConfig {
        &self.config
    }

    /// The seed it was fitted with.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Fraction of the current-frame patches' variance the 48 components hold (on the fitted patches).
    pub fn current_explained_variance(&self) -> f64 {
        self.current.explained_variance()
    }

    /// Fraction of the 4-frame group patches' variance the 48 components hold.
    pub fn group_explained_variance(&self) -> f64 {
        self.group.explained_variance()
    }

    fn cells(&self) -> usize {
        self.latent_side().pow(2)
    }

    fn check_frame<T>(&self, frame: &[T]) -> Result<(), CodecError> {
        let expected = self.frame_len();
        if frame.len() != expected {
            return Err(CodecError::FrameLength { got: frame.len(), expected, side: self.config.image_size });
        }
        Ok(())
    }

    fn check_latent(&self, latent: &[f32]) -> Result<(), CodecError> {
        let expected = self.latent_len();
        if latent.len() != expected {
            return Err(CodecError::LatentLength { got: latent.len(), expected, channels: LATENT_CHANNELS, side: self.latent_side() });
        }
        Ok(())
    }

    /// The frame's patches `(cells, 768)` in codec units.
    fn patches<T: Copy>(&self, frame: &[T], f: impl Fn(T) -> f32 + Copy) -> Vec<f32> {
        let (side, n) = (self.config.image_size, self.latent_side());
        let mut x = vec![0f32; n * n * CURRENT_PATCH];
        for (cell, out) in x.chunks_exact_mut(CURRENT_PATCH).enumerate() {
            gather_patch(frame, side, cell / n, cell % n, out, f);
        }
        x
    }

    /// Group patches `(cells, 3072)` of 4 frames in codec units.
    fn group_patches<T: Copy>(&self, frames: &[&[T]; GROUP_FRAMES], f: impl Fn(T) -> f32 + Copy) -> Vec<f32> {
        let (side, n) = (self.config.image_size, self.latent_side());
        let mut x = vec![0f32; n * n * GROUP_PATCH];
        for (cell, out) in x.chunks_exact_mut(GROUP_PATCH).enumerate() {
            for (j, frame) in frames.iter().enumerate() {
                gather_patch(frame, side, cell / n, cell % n, &mut out[j * CURRENT_PATCH..(j + 1) * CURRENT_PATCH], f);
            }
        }
        x
    }

    fn unpatch<U: Copy + Default>(&self, x: &[f32], stride: usize, offset: usize, f: impl Fn(f32) -> U + Copy) -> Vec<U> {
        let (side, n) = (self.config.image_size, self.latent_side());
        let mut frame = vec![U::default(); side * side * 3];
        for (cell, patch) in x.chunks_exact(stride).enumerate() {
            scatter_patch(&patch[offset..offset + CURRENT_PATCH], side, cell / n, cell % n, &mut frame, f);
        }
        frame
    }

    /// [`VideoCodec::encode_current`] of a frame in codec units (`(side, side, 3)` f32, nominally
    /// in [-1, 1]; values outside are taken as they are).
    pub fn encode_current_f32(&self, frame: &[f32]) -> Result<Vec<f32>, CodecError> {
        self.check_frame(frame)?;
        let mut z = self.current.project(&self.patches(frame, |v| v), self.cells(), 0, CURRENT_PATCH);
        self.current.standardize(&mut z, self.cells());
        Ok(z)
    }

    /// [`VideoCodec::encode_group`] of frames in codec units.
    pub fn encode_group_f32(&self, frames: &[&[f32]; GROUP_FRAMES]) -> Result<Vec<f32>, CodecError> {
        frames.iter().try_for_each(|f| self.check_frame(f))?;
        let mut z = self.group.project(&self.group_patches(frames, |v| v), self.cells(), 0, GROUP_PATCH);
        self.group.standardize(&mut z, self.cells());
        Ok(z)
    }

    /// [`VideoCodec::decode_current`] in codec units, unclipped and unrounded: the orthogonal
    /// projection of the encoded frame onto the basis' affine subspace, so
    /// `encode_current_f32(decode_current_f32(z)) == z` up to float error.
    pub fn decode_current_f32(&self, latent: &[f32]) -> Result<Vec<f32>, CodecError> {
        self.check_latent(latent)?;
        let x = self.current.reconstruct(latent, self.cells());
        Ok(self.unpatch(&x, CURRENT_PATCH, 0, |v| v))
    }

    /// [`VideoCodec::decode_group`] in codec units, unclipped and unrounded.
    pub fn decode_group_f32(&self, latent: &[f32]) -> Result<[Vec<f32>; GROUP_FRAMES], CodecError> {
        self.check_latent(latent)?;
        let x = self.group.reconstruct(latent, self.cells());
        Ok(std::array::from_fn(|j| self.unpatch(&x, GROUP_PATCH, j * CURRENT_PATCH, |v| v)))
    }

    /// The per-frame projections of one frame, `(5, C, h, w)` f32, before standardization: slot 0
    /// the raw current-frame coefficients `V_cur x`, slots 1..=4 the group-slot contributions
    /// `P_j x = V_group[:, j*768..(j+1)*768] x` for the frame in position `j = 0..4` of a group.
    ///
    /// The codec is linear, so the latent of frames `a, b, c, d` is
    /// `(P_0 a + P_1 b + P_2 c + P_3 d - coef_mean) / coef_std`
    /// ([`PcaCodec::sample_latents`]); a training sample starting at any frame needs no encoding.
    ///
    /// Memory: [`projection_floats_per_frame`] = `5 * 48 * (side / 16)^2` floats per frame: 15,360
    /// (61,440 bytes as f32) at 128 x 128, 1.25 times the frame's own 49,152 bytes (the 7564 + 838
    /// frames of 20 demonstrations: 516 MB). Time: `48 * (side/16)^2 * (768 + 3072)` multiply-adds
    /// per frame (11.8 M at 128; measured 0.4 ms a frame on 2 cores), once per frame; a sample from
    /// the cache then costs `(1 + 8 * 4) * 48 * (side/16)^2` additions (0.1 M, measured 0.03 ms),
    /// against 78 M multiply-adds (3.6 ms) to encode its 33 frames afresh.
    pub fn slot_projections(&self, frame: &[u8]) -> Result<Vec<f32>, CodecError> {
        self.check_frame(frame)?;
        let cells = self.cells();
        let x = self.patches(frame, pixel_to_unit);
        let mut out = Vec::with_capacity(SLOTS * LATENT_CHANNELS * cells);
        out.extend(self.current.project(&x, cells, 0, CURRENT_PATCH));
        for j in 0..GROUP_FRAMES {
            out.extend(self.group.project(&x, cells, j * CURRENT_PATCH, CURRENT_PATCH));
        }
        Ok(out)
    }

    /// [`PcaCodec::slot_projections`] of every frame of an episode, in parallel.
    pub fn project_episode(&self, frames: &[impl AsRef<[u8]> + Sync]) -> Result<EpisodeProjections, CodecError> {
        let per_frame = SLOTS * self.latent_len();
        let parts: Vec<Vec<f32>> = frames.par_iter().map(|f| self.slot_projections(f.as_ref())).collect::<Result<_, _>>()?;
        let mut data = Vec::with_capacity(parts.len() * per_frame);
        parts.iter().for_each(|p| data.extend_from_slice(p));
        Ok(EpisodeProjections { frames: frames.len(), per_frame, data })
    }

    /// The latents of the sample at frame `t` from an episode's per-frame projections: latent 0 is
    /// the current frame `t`, latent `1 + g` (g = 0..future) is the group of frames
    /// `t + 1 + 4g ..= t + 4 + 4g`, each standardized, `(1 + future, C, h, w)`.
    ///
    /// Frames past the episode's end repeat its last frame (the scene after the last recorded
    /// step, held); `real[i]` says whether latent `i` is made of recorded frames only (latent 0
    /// always is), so a loss can mask the padded ones. `t` must be a frame of the episode.
    pub fn sample_latents(&self, projections: &EpisodeProjections, t: usize, future: usize) -> Result<SampleLatents, CodecError> {
        let len = self.latent_len();
        if projections.per_frame != SLOTS * len {
            return Err(CodecError::Projections(format!(
                "projections hold {} floats per frame, this codec's hold {}",
                projections.per_frame,
                SLOTS * len
            )));
        }
        let last = projections.frames.checked_sub(1).filter(|&l| t <= l).ok_or_else(|| {
            CodecError::Projections(format!("sample start {t} is not a frame of an episode of {} frames", projections.frames))
        })?;
        let cells = self.cells();
        let slot = |frame: usize, s: usize| &projections.frame(frame.min(last))[s * len..(s + 1) * len];
        let mut latents = Vec::with_capacity((1 + future) * len);
        latents.extend_from_slice(slot(t, 0));
        self.current.standardize(&mut latents[..len], cells);
        let mut real = vec![true];
        for g in 0..future {
            let first = t + 1 + GROUP_FRAMES * g;
            let mut z = slot(first, 1).to_vec();
            for j in 1..GROUP_FRAMES {
                z.iter_mut().zip(slot(first + j, 1 + j)).for_each(|(a, &b)| *a += b);
            }
            self.group.standardize(&mut z, cells);
            latents.extend(z);
            real.push(first + GROUP_FRAMES - 1 <= last);
        }
        Ok(SampleLatents { latents, real })
    }
}

/// The per-frame projections of an episode's frames ([`PcaCodec::project_episode`]): `(frames, 5,
/// C, h, w)` f32, [`projection_floats_per_frame`] floats per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeProjections {
    frames: usize,
    per_frame: usize,
    data: Vec<f32>,
}

impl EpisodeProjections {
    /// Projections from frames' [`PcaCodec::slot_projections`], in frame order.
    pub fn from_frames(frames: &[Vec<f32>]) -> Result<EpisodeProjections, CodecError> {
        let per_frame = frames.first().map_or(0, Vec::len);
        if let Some((i, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != per_frame || f.is_empty()) {
            return Err(CodecError::Projections(format!("frame {i} has {} projection floats, frame 0 has {per_frame}", f.len())));
        }
        Ok(EpisodeProjections { frames: frames.len(), per_frame, data: frames.concat() })
    }

    /// Frames held.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Frame `t`'s projections `(5, C, h, w)`. Panics if `t >= frames()`.
    pub fn frame(&self, t: usize) -> &[f32] {
        &self.data[t * self.per_frame..(t + 1) * self.per_frame]
    }
}

/// The latents of one training sample ([`PcaCodec::sample_latents`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SampleLatents {
    /// `(1 + future, C, h, w)` f32, standardized: the current latent, then the future groups.
    pub latents: Vec<f32>,
    /// Per latent: made of recorded frames only (false where frames past the episode were repeated).
    pub real: Vec<bool>,
}

impl VideoCodec for PcaCodec {
    fn image_size(&self) -> usize {
        self.config.image_size
    }

    fn encode_current(&self, frame: &[u8]) -> Result<Vec<f32>, CodecError> {
        self.check_frame(frame)?;
        let mut z = self.current.project(&self.patches(frame, pixel_to_unit), self.cells(), 0, CURRENT_PATCH);
        self.current.standardize(&mut z, self.cells());
        Ok(z)
    }

    fn encode_group(&self, frames: &[&[u8]; GROUP_FRAMES]) -> Result<Vec<f32>, CodecError> {
        frames.iter().try_for_each(|f| self.check_frame(f))?;
        let mut z = self.group.project(&self.group_patches(frames, pixel_to_unit), self.cells(), 0, GROUP_PATCH);
        self.group.standardize(&mut z, self.cells());
        Ok(z)
    }

    fn decode_current(&self, latent: &[f32]) -> Result<Vec<u8>, CodecError> {
        self.check_latent(latent)?;
        let x = self.current.reconstruct(latent, self.cells());
        Ok(self.unpatch(&x, CURRENT_PATCH, 0, unit_to_pixel))
    }

    fn decode_group(&self, latent: &[f32]) -> Result<[Vec<u8>; GROUP_FRAMES], CodecError> {
        self.check_latent(latent)?;
        let x = self.group.reconstruct(latent, self.cells());
        Ok(std::array::from_fn(|j| self.unpatch(&x, GROUP_PATCH, j * CURRENT_PATCH, unit_to_pixel)))
    }
}

/// A uniform sample of at most `cap` patches from a stream (reservoir sampling, Algorithm R):
/// deterministic given the seed and the order of the stream.
#[derive(Debug)]
struct Reservoir {
    cap: usize,
    dim: usize,
    data: Vec<u8>,
    seen: u64,
    rng: ChaCha8Rng,
}

impl Reservoir {
    fn new(cap: usize, dim: usize, seed: u64, stream: u64) -> Reservoir {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Reservoir { cap, dim, data: Vec::new(), seen: 0, rng }
    }

    /// Offers the next candidate; `fill` writes it into its slot when it is kept.
    fn offer(&mut self, fill: impl FnOnce(&mut [u8])) {
        let n = self.seen;
        self.seen += 1;
        let slot = if (n as usize) < self.cap {
            self.data.resize(self.data.len() + self.dim, 0);
            n as usize
        } else {
            let j = self.rng.gen_range(0..=n);
            if j as usize >= self.cap {
                return;
            }
            j as usize
        };
        fill(&mut self.data[slot * self.dim..(slot + 1) * self.dim]);
    }

    fn len(&self) -> usize {
        self.data.len() / self.dim
    }
}

/// How one basis was fitted.
#[derive(Clone, Debug, PartialEq)]
pub struct BasisFit {
    /// Patches sampled and fitted on.
    pub patches: usize,
    /// Patches offered (every cell of every frame, or of every 4-frame window).
    pub candidates: u64,
    /// Fraction of the sampled patches' variance in the 48 components.
    pub explained_variance: f64,
    /// Subspace iterations run.
    pub iterations: usize,
    /// Largest final residual `|C v - lambda v| / lambda_1`.
    pub residual: f64,
    /// Seconds for the covariance.
    pub covariance_seconds: f64,
    /// Seconds for the eigenvectors and the coefficient statistics.
    pub eigen_seconds: f64,
}

/// What [`PcaFitter::finish`] reports.
#[derive(Clone, Debug, PartialEq)]
pub struct PcaFitStats {
    /// Episodes offered.
    pub episodes: usize,
    /// Frames offered.
    pub frames: usize,
    /// The current-frame basis.
    pub current: BasisFit,
    /// The 4-frame group basis.
    pub group: BasisFit,
}

/// Fits a [`PcaCodec`] from episodes' frames streamed in, at most `max_*_patches` of each kind
/// kept by seeded reservoir sampling (so memory is bounded, not proportional to the data).
///
/// Current-frame candidates: every cell of every frame. Group candidates: every cell of every
/// window of 4 consecutive frames of an episode (a sample may start at any frame). The result
/// depends only on the config, the seed and the frames in order.
#[derive(Debug)]
pub struct PcaFitter {
    config: PcaCodecConfig,
    seed: u64,
    current: Reservoir,
    group: Reservoir,
    episodes: usize,
    frames: usize,
}

impl PcaFitter {
    /// A fitter for `config` (validated) and `seed`.
    pub fn new(config: &PcaCodecConfig, seed: u64) -> Result<PcaFitter, CodecError> {
        config.validate()?;
        Ok(PcaFitter {
            config: config.clone(),
            seed,
            current: Reservoir::new(config.max_current_patches, CURRENT_PATCH, seed, 1),
            group: Reservoir::new(config.max_group_patches, GROUP_PATCH, seed, 2),
            episodes: 0,
            frames: 0,
        })
    }

    /// Offers one episode's frames, in time order, each `(image_size, image_size, 3)` RGB `u8`.
    pub fn add_episode(&mut self, frames: &[impl AsRef<[u8]>]) -> Result<(), CodecError> {
        let side = self.config.image_size;
        let n = side / SPATIAL_COMPRESSION;
        for f in frames {
            let got = f.as_ref().len();
            if got != side * side * 3 {
                return Err(CodecError::FrameLength { got, expected: side * side * 3, side });
            }
        }
        for f in frames {
            for cell in 0..n * n {
                self.current.offer(|out| gather_patch(f.as_ref(), side, cell / n, cell % n, out, |v| v));
            }
        }
        for window in frames.windows(GROUP_FRAMES) {
            for cell in 0..n * n {
                self.group.offer(|out| {
                    for (j, f) in window.iter().enumerate() {
                        gather_patch(f.as_ref(), side, cell / n, cell % n, &mut out[j * CURRENT_PATCH..(j + 1) * CURRENT_PATCH], |v| v);
                    }
                });
            }
        }
        self.episodes += 1;
        self.frames += frames.len();
        Ok(())
    }

    /// Fits both bases on the sampled patches: mean-centred covariance, top-48 eigenvectors
    /// (subspace iteration), then each coefficient's mean and standard deviation over the same patches.
    pub fn finish(self) -> Result<(PcaCodec, PcaFitStats), CodecError> {
        if self.current.len() == 0 {
            return Err(CodecError::NoData("no frames were offered".into()));
        }
        if self.group.len() == 0 {
            return Err(CodecError::NoData(format!("no episode has {GROUP_FRAMES} frames, so there is no group to fit")));
        }
        let (current, current_fit) = fit_basis(&self.current, &self.config, self.seed ^ 0x43_55_52)?;
        let (group, group_fit) = fit_basis(&self.group, &self.config, self.seed ^ 0x47_52_50)?;
        let codec = PcaCodec { config: self.config, seed: self.seed, current, group };
        Ok((codec, PcaFitStats { episodes: self.episodes, frames: self.frames, current: current_fit, group: group_fit }))
    }
}

/// One basis from a reservoir of patches.
fn fit_basis(r: &Reservoir, config: &PcaCodecConfig, seed: u64) -> Result<(Basis, BasisFit), CodecError> {
    let (n, dim) = (r.len(), r.dim);
    let started = Instant::now();
    let (mean, cov, trace) = covariance(&r.data, n, dim, pixel_to_unit);
    let covariance_seconds = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let eig = top_eigen(&cov, dim, LATENT_CHANNELS, seed, config.max_iterations, config.tolerance);
    drop(cov);
    let vectors: Vec<f32> = eig.vectors.iter().map(|&v| v as f32).collect();
    let mean32: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let mean_proj: Vec<f64> = vectors.chunks_exact(dim).map(|v| f64::from(dot32(v, &mean32))).collect();
    // Coefficient statistics, centred on V mean for accuracy: blocks of patches through one gemm.
    let block = 1024;
    let (mut s1, mut s2) = (vec![0f64; LATENT_CHANNELS], vec![0f64; LATENT_CHANNELS]);
    let mut c = vec![0f32; block * LATENT_CHANNELS];
    for rows in r.data.chunks(block * dim) {
        let b = rows.len() / dim;
        let x: Vec<f32> = rows.iter().map(|&p| pixel_to_unit(p)).collect();
        // (b x dim) times V^T (dim x 48).
        matmul(b, dim, LATENT_CHANNELS, &x, (dim, 1), &vectors, (1, dim), &mut c[..b * LATENT_CHANNELS]);
        for row in c[..b * LATENT_CHANNELS].chunks_exact(LATENT_CHANNELS) {
            for k in 0..LATENT_CHANNELS {
                let d = f64::from(row[k]) - mean_proj[k];
                s1[k] += d;
                s2[k] += d * d;
            }
        }
    }
    let coef_mean: Vec<f32> = (0..LATENT_CHANNELS).map(|k| (mean_proj[k] + s1[k] / n as f64) as f32).collect();
    let coef_std: Vec<f32> =
        (0..LATENT_CHANNELS).map(|k| ((s2[k] / n as f64 - (s1[k] / n as f64).powi(2)).max(0.0).sqrt() as f32).max(STD_FLOOR)).collect();
    let eigenvalues: Vec<f32> = eig.values.iter().map(|&l| l.max(0.0) as f32).collect();
    let basis = Basis::new(dim, mean32, vectors, coef_mean, coef_std, eigenvalues, trace);
    let fit = BasisFit {
        patches: n,
        candidates: r.seen,
        explained_variance: basis.explained_variance(),
        iterations: eig.iterations,
        residual: eig.residual,
        covariance_seconds,
        eigen_seconds: started.elapsed().as_secs_f64(),
    };
    Ok((basis, fit))
}

/// The JSON description saved under [`METADATA_KEY`].
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CodecMeta {
    format: String,
    version: u32,
    image_size: usize,
    latent_channels: usize,
    spatial_compression: usize,
    group_frames: usize,
    pixel_scale: String,
    resize: String,
    patch_layout: String,
    seed: u64,
    config: PcaCodecConfig,
    current_total_variance: f64,
    group_total_variance: f64,
    current_explained_variance: f64,
    group_explained_variance: f64,
}

const PIXEL_SCALE: &str = "x = p / 127.5 - 1 (u8 p, x in [-1, 1]); decoded p = round((x + 1) * 127.5) clamped";
const RESIZE: &str = "area averaging (box filter), wbwam_video::resize_rgb_area";
const PATCH_LAYOUT: &str = "cell (i, j) = pixels [16i, 16i+16) x [16j, 16j+16); patch values (frame, py, px, rgb); latent (C, h, w)";

impl PcaCodec {
    /// The codec as safetensors bytes (f32 little-endian tensors, JSON metadata); the same codec
    /// gives the same bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let meta = CodecMeta {
            format: FORMAT.into(),
            version: FORMAT_VERSION,
            image_size: self.config.image_size,
            latent_channels: LATENT_CHANNELS,
            spatial_compression: SPATIAL_COMPRESSION,
            group_frames: GROUP_FRAMES,
            pixel_scale: PIXEL_SCALE.into(),
            resize: RESIZE.into(),
            patch_layout: PATCH_LAYOUT.into(),
            seed: self.seed,
            config: self.config.clone(),
            current_total_variance: self.current.total_variance,
            group_total_variance: self.group.total_variance,
            current_explained_variance: self.current.explained_variance(),
            group_explained_variance: self.group.explained_variance(),
        };
        let json = serde_json::to_string(&meta).expect("the metadata serializes");
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, b) in [("current", &self.current), ("group", &self.group)] {
            let le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
            owned.push((format!("{name}.mean"), vec![b.dim], le(&b.mean)));
            owned.push((format!("{name}.basis"), vec![LATENT_CHANNELS, b.dim], le(&b.vectors)));
            owned.push((format!("{name}.coef_mean"), vec![LATENT_CHANNELS], le(&b.coef_mean)));
            owned.push((format!("{name}.coef_std"), vec![LATENT_CHANNELS], le(&b.coef_std)));
            owned.push((format!("{name}.eigenvalues"), vec![LATENT_CHANNELS], le(&b.eigenvalues)));
        }
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), d).expect("shape matches length")))
            .collect();
        let metadata = Some(HashMap::from([(METADATA_KEY.to_string(), json)]));
        safetensors::serialize(views, &metadata).expect("serializing in-memory f32 tensors cannot fail")
    }

    /// Writes the codec to `path` atomically (a temporary sibling renamed over it).
    pub fn save(&self, path: &Path) -> Result<(), CodecError> {
        wbwam_atomic::write(path, &self.to_bytes())?;
        Ok(())
    }

    /// Reads a codec written by [`PcaCodec::save`]; a file that is not one, or has the wrong
    /// shapes, geometry or non-finite values, is an error naming `path`.
    pub fn load(path: &Path) -> Result<PcaCodec, CodecError> {
        let bytes = std::fs::read(path).map_err(|source| CodecError::Io { path: path.to_path_buf(), source })?;
        Self::from_bytes(&bytes, path)
    }

    /// [`PcaCodec::load`] from bytes; `path` names them in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<PcaCodec, CodecError> {
        let bad = |reason: String| CodecError::Format { path: path.to_path_buf(), reason };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("safetensors header: {e}")))?;
        let json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .ok_or_else(|| bad(format!("no `{METADATA_KEY}` metadata")))?;
        let meta: CodecMeta = serde_json::from_str(json).map_err(|e| bad(format!("metadata `{METADATA_KEY}`: {e}")))?;
        if meta.format != FORMAT || meta.version != FORMAT_VERSION {
            return Err(bad(format!("format {} version {}, expected {FORMAT} version {FORMAT_VERSION}", meta.format, meta.version)));
        }
        if (meta.latent_channels, meta.spatial_compression, meta.group_frames) != (LATENT_CHANNELS, SPATIAL_COMPRESSION, GROUP_FRAMES) {
            return Err(bad(format!(
                "geometry {} channels, compression {}, groups of {}; this build has {LATENT_CHANNELS}, {SPATIAL_COMPRESSION}, {GROUP_FRAMES}",
                meta.latent_channels, meta.spatial_compression, meta.group_frames
            )));
        }
        meta.config.validate().map_err(|e| bad(e.to_string()))?;
        if meta.image_size != meta.config.image_size {
            return Err(bad(format!("image_size {} disagrees with the config's {}", meta.image_size, meta.config.image_size)));
        }
        let tensors = SafeTensors::deserialize(bytes).map_err(|e| bad(format!("safetensors: {e}")))?;
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>, CodecError> {
            let t = tensors.tensor(name).map_err(|_| bad(format!("no tensor `{name}`")))?;
            if t.dtype() != Dtype::F32 || t.shape() != shape {
                return Err(bad(format!("tensor `{name}` is {:?} {:?}, expected F32 {shape:?}", t.dtype(), t.shape())));
            }
            let v: Vec<f32> = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("tensor `{name}` value {i} is {}", v[i])));
            }
            Ok(v)
        };
        let basis = |name: &str, dim: usize, total_variance: f64| -> Result<Basis, CodecError> {
            let coef_std = read(&format!("{name}.coef_std"), &[LATENT_CHANNELS])?;
            if let Some(k) = coef_std.iter().position(|&s| s < STD_FLOOR) {
                return Err(bad(format!("`{name}.coef_std` channel {k} is {}, below the floor {STD_FLOOR}", coef_std[k])));
            }
            Ok(Basis::new(
                dim,
                read(&format!("{name}.mean"), &[dim])?,
                read(&format!("{name}.basis"), &[LATENT_CHANNELS, dim])?,
                read(&format!("{name}.coef_mean"), &[LATENT_CHANNELS])?,
                coef_std,
                read(&format!("{name}.eigenvalues"), &[LATENT_CHANNELS])?,
                total_variance,
            ))
        };
        Ok(PcaCodec {
            current: basis("current", CURRENT_PATCH, meta.current_total_variance)?,
            group: basis("group", GROUP_PATCH, meta.group_total_variance)?,
            config: meta.config,
            seed: meta.seed,
        })
    }
}
