//! Applying G_e: a `(T, d_e)` joint-state array to `(T, 63)` poses.
//!
//! Normalize the input, run the MLP, de-normalize, then re-wrap every joint's axis-angle into the
//! ball of radius pi (through a quaternion): the MLP regresses axis-angle components freely, and
//! its output can leave the ball, which every reader of the 63-D space assumes.

use rayon::prelude::*;
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterActs};
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::Quat;

use crate::checkpoint::AdapterCheckpoint;
use crate::normalize::Normalizer;
use crate::{AdapterError, Result};

/// Rows per forward pass: bounds the activations (a few MB) whatever T is.
const CHUNK_ROWS: usize = 4096;

/// The MLP over normalized inputs `x (n, d_in)`: normalized outputs `(n, d_out)`.
pub(crate) fn forward_normalized(model: &Adapter, store: &ParamStore, x: &[f32]) -> Vec<f32> {
    let (d_in, d_out) = (model.config.d_in, model.config.d_out);
    let n = x.len() / d_in;
    let mut y = vec![0.0f32; n * d_out];
    let mut acts = AdapterActs::default();
    for (xc, yc) in x.chunks(CHUNK_ROWS * d_in).zip(y.chunks_mut(CHUNK_ROWS * d_out)) {
        model.forward(store.values(), xc, xc.len() / d_in, &mut acts);
        yc.copy_from_slice(&acts.y);
    }
    y
}

/// Joint states `dof (n, d_in)` (raw radians) to poses `(n, 63)`: normalize, forward,
/// de-normalize, re-wrap.
pub(crate) fn predict(model: &Adapter, store: &ParamStore, normalizer: &Normalizer, dof: &[f32]) -> Vec<f32> {
    let mut x = dof.to_vec();
    normalizer.normalize_input(&mut x);
    let mut y = forward_normalized(model, store, &x);
    normalizer.denormalize_output(&mut y);
    wrap_axis_angle(&mut y);
    y
}

/// Re-wraps every axis-angle triple of `poses` into the closed ball of radius pi (the same
/// rotation: `Quat::from_axis_angle(..).to_axis_angle()`).
pub fn wrap_axis_angle(poses: &mut [f32]) {
    poses.par_chunks_mut(3 * 1024).for_each(|c| {
        for aa in c.chunks_exact_mut(3) {
            let w = Quat::from_axis_angle([aa[0] as f64, aa[1] as f64, aa[2] as f64]).to_axis_angle();
            aa.copy_from_slice(&[w[0] as f32, w[1] as f32, w[2] as f32]);
        }
    });
}

impl AdapterCheckpoint {
    /// The robot joint order the adapter expects (`d_e` names).
    pub fn joint_names(&self) -> &[String] {
        &self.config.joint_names
    }

    /// Maps `dof (T, d_e)`, radians in [`Self::joint_names`] order, to `(T, 63)` poses
    /// (radians, each joint's axis-angle in the pi-ball). Rejects a length that is not a multiple
    /// of `d_e` and non-finite values.
    pub fn apply(&self, dof: &[f32]) -> Result<Vec<f32>> {
        let d = self.model.config.d_in;
        if !dof.len().is_multiple_of(d) {
            return Err(AdapterError::BadInput { reason: format!("{} floats is not a whole number of {d}-joint frames", dof.len()) });
        }
        if let Some((i, v)) = dof.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(AdapterError::BadInput { reason: format!("frame {} joint {} ({}) is {v}", i / d, i % d, self.config.joint_names[i % d]) });
        }
        let poses = predict(&self.model, &self.store, &self.normalizer, dof);
        debug_assert_eq!(poses.len(), dof.len() / d * POSE_DIM);
        Ok(poses)
    }

    /// Reorders `dof (T, names.len())`, whose columns are `names`, into the adapter's joint order.
    /// Columns the adapter does not use are dropped; a joint it needs and `names` lacks is an
    /// error naming every missing joint.
    pub fn reorder(&self, names: &[impl AsRef<str>], dof: &[f32]) -> Result<Vec<f32>> {
        let w = names.len();
        if w == 0 || !dof.len().is_multiple_of(w) {
            return Err(AdapterError::BadInput { reason: format!("{} floats is not a whole number of {w}-column frames", dof.len()) });
        }
        let mut columns = Vec::with_capacity(self.config.joint_names.len());
        let mut missing = vec![];
        for j in &self.config.joint_names {
            match names.iter().position(|n| n.as_ref() == j) {
                Some(c) => columns.push(c),
                None => missing.push(j.clone()),
            }
        }
        if !missing.is_empty() {
            return Err(AdapterError::MissingJoints { missing, expected: self.config.joint_names.clone() });
        }
        Ok(dof.chunks_exact(w).flat_map(|row| columns.iter().map(move |&c| row[c])).collect())
    }

    /// [`Self::reorder`] then [`Self::apply`]: joint states with named columns to poses.
    pub fn apply_named(&self, names: &[impl AsRef<str>], dof: &[f32]) -> Result<Vec<f32>> {
        self.apply(&self.reorder(names, dof)?)
    }
}
