//! What a training run logs: the per-step report and `metrics.jsonl`, one JSON object per line,
//! each with its `step`.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

/// One optimizer step's figures (a line of `metrics.jsonl`).
#[derive(Clone, Debug, Serialize)]
pub struct StepReport {
    /// Steps done after this one.
    pub step: u64,
    /// The objective on the step's batch.
    pub loss: f32,
    /// Learning rate used.
    pub lr: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
    /// Steps per second since the run (or resume) started.
    pub steps_per_s: f64,
    /// The trainer's own figures, as more fields of the same line.
    #[serde(flatten)]
    pub extra: std::collections::BTreeMap<String, f64>,
}

/// The metrics file could not be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct MetricsError {
    /// The metrics file.
    pub path: PathBuf,
    /// What failed.
    pub source: std::io::Error,
}

/// A run's `metrics.jsonl`, appended to line by line.
pub struct MetricsLog {
    path: PathBuf,
}

impl MetricsLog {
    /// A fresh log at `path` (an old file there is removed).
    pub fn fresh(path: &Path) -> Result<MetricsLog, MetricsError> {
        match std::fs::remove_file(path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(MetricsError { path: path.to_path_buf(), source: e }),
            _ => {}
        }
        Ok(MetricsLog { path: path.to_path_buf() })
    }

    /// The log of a run resumed after `step`: lines of later steps (written after the checkpoint
    /// the run resumes from) are dropped, so the log reads as an uninterrupted run's.
    pub fn resumed(path: &Path, step: u64) -> Result<MetricsLog, MetricsError> {
        if let Ok(text) = std::fs::read_to_string(path) {
            let kept: String = text
                .lines()
                .filter(|l| serde_json::from_str::<serde_json::Value>(l).ok().and_then(|v| v["step"].as_u64()).is_some_and(|s| s <= step))
                .map(|l| format!("{l}\n"))
                .collect();
            wbwam_atomic::write(path, kept.as_bytes()).map_err(|e| MetricsError { path: e.path, source: e.source })?;
        }
        Ok(MetricsLog { path: path.to_path_buf() })
    }

    /// Appends `value` as one compact JSON line.
    pub fn append(&self, value: &impl Serialize) -> Result<(), MetricsError> {
        let err = |source| MetricsError { path: self.path.clone(), source };
        let line = serde_json::to_string(value).map_err(|e| err(std::io::Error::other(e)))?;
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&self.path).map_err(err)?;
        writeln!(f, "{line}").map_err(err)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_log_reads_as_an_uninterrupted_one() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("metrics.jsonl");
        let log = MetricsLog::fresh(&path).unwrap();
        for step in 1..=5u64 {
            log.append(&serde_json::json!({ "step": step, "loss": 1.0 / step as f64 })).unwrap();
        }
        // Interrupted after the checkpoint of step 3, which had logged steps 4 and 5.
        let log = MetricsLog::resumed(&path, 3).unwrap();
        log.append(&serde_json::json!({ "step": 4, "loss": 0.25 })).unwrap();
        let steps: Vec<u64> = std::fs::read_to_string(&path).unwrap().lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["step"].as_u64().unwrap()).collect();
        assert_eq!(steps, [1, 2, 3, 4]);
        // A fresh log starts empty.
        let log = MetricsLog::fresh(&path).unwrap();
        log.append(&serde_json::json!({ "step": 1 })).unwrap();
        assert_eq!(std::fs::read_to_string(log.path()).unwrap(), "{\"step\":1}\n");
    }
}
