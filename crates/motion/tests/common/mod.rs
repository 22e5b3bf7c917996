//! Helpers for tests on the real motion capture in `../shared/data`.

use std::path::PathBuf;

/// The shared data folder, or `None` (with the reason printed) when it is absent.
pub fn shared_data() -> Option<PathBuf> {
    wbwam_motion::shared_data_or_skip(env!("CARGO_MANIFEST_DIR"))
}
