//! urdf loader (being written).

use std::path::Path;

use crate::model::{ModelError, RobotModel};

/// Loads a model file.
pub fn load(path: &Path) -> Result<RobotModel, ModelError> {
    Err(ModelError::UnknownFormat { path: path.to_path_buf() })
}
