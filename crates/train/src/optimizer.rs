//! AdamW's state beside a checkpoint: `optimizer.safetensors` holds the moments `m` and `v`
//! (flat, in parameter order) and, in its metadata, the step and hyper-parameters.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use wbwam_engine::optim::AdamW;
use wbwam_engine::params::{bytemuck_f32, read_f32_into};

/// The file name inside a checkpoint directory.
pub const FILE: &str = "optimizer.safetensors";

/// An optimizer file that cannot be read back.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct OptimizerError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// Why AdamW settings read from a config are out of range, naming the field and its value, or `None`.
///
/// Every learning rate (`(field, value)` in `lrs`) must be finite and in (0, 1], the betas in [0, 1),
/// the weight decay finite and >= 0, the gradient clip finite and > 0. A NaN, negative or huge rate
/// would otherwise train to NaN, which the loop only refuses after the run has spent its time.
pub fn settings_error(lrs: &[(&str, f32)], betas: [f32; 2], weight_decay: f32, clip: f32) -> Option<String> {
    if let Some((field, lr)) = lrs.iter().find(|(_, lr)| !(*lr > 0.0 && *lr <= 1.0)) {
        return Some(format!("{field} = {lr} must be in (0, 1]"));
    }
    if let Some(b) = betas.iter().find(|b| !(0.0..1.0).contains(*b)) {
        return Some(format!("train.betas = {betas:?}: {b} must be in [0, 1)"));
    }
    if !(weight_decay.is_finite() && weight_decay >= 0.0) {
        return Some(format!("train.weight_decay = {weight_decay} must be finite and >= 0"));
    }
    if !(clip.is_finite() && clip > 0.0) {
        return Some(format!("train.clip = {clip} must be finite and > 0"));
    }
    None
}

/// The bytes of `optimizer.safetensors` for `opt`.
pub fn to_bytes(opt: &AdamW) -> Vec<u8> {
    let meta = HashMap::from([
        ("step".to_string(), opt.step.to_string()),
        ("beta1".to_string(), opt.beta1.to_string()),
        ("beta2".to_string(), opt.beta2.to_string()),
        ("weight_decay".to_string(), opt.weight_decay.to_string()),
    ]);
    let views = vec![
        ("m".to_string(), TensorView::new(Dtype::F32, vec![opt.m.len()], bytemuck_f32(&opt.m)).expect("length matches")),
        ("v".to_string(), TensorView::new(Dtype::F32, vec![opt.v.len()], bytemuck_f32(&opt.v)).expect("length matches")),
    ];
    safetensors::serialize(views, &Some(meta)).expect("in-memory tensors serialize")
}

/// Loads the AdamW state of `n` parameters from `path`.
pub fn load(path: &Path, n: usize) -> Result<AdamW, OptimizerError> {
    let err = |message: String| OptimizerError { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| err(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| err(e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let num = |k: &str| -> Result<f64, OptimizerError> { meta.get(k).and_then(|v| v.parse().ok()).ok_or_else(|| err(format!("metadata lacks {k}"))) };
    let mut opt = AdamW::new(n, num("beta1")? as f32, num("beta2")? as f32, num("weight_decay")? as f32);
    opt.step = num("step")? as u64;
    for (name, buf) in [("m", &mut opt.m), ("v", &mut opt.v)] {
        let t = st.tensor(name).map_err(|_| err(format!("no tensor {name}")))?;
        if t.shape() != [n] {
            return Err(err(format!("{name} has shape {:?}, the model has {n} parameters", t.shape())));
        }
        read_f32_into(t.data(), buf);
    }
    Ok(opt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_a_wrong_size_names_the_file() {
        let mut opt = AdamW::new(5, 0.9, 0.95, 0.01);
        opt.step = 7;
        opt.m = vec![1.0, 2.0, 3.0, 4.0, 5.0];
        opt.v = vec![0.5; 5];
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(FILE);
        std::fs::write(&path, to_bytes(&opt)).unwrap();
        let back = load(&path, 5).unwrap();
        assert_eq!((back.step, back.m, back.v, back.beta2, back.weight_decay), (7, opt.m.clone(), opt.v.clone(), 0.95, 0.01));
        let e = load(&path, 6).unwrap_err().to_string();
        assert!(e.contains(FILE) && e.contains("6 parameters"), "{e}");
    }
}
