//! Helpers for tests on the real motion capture in `../shared/data`.

use std::path::PathBuf;

/// The shared data folder, or `None` (with the reason printed) when it is absent.
pub fn shared_data() -> Option<PathBuf> {
    let root = std::env::var_os("WBWAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    if root.join("MANIFEST.tsv").is_file() {
        Some(root)
    } else {
        eprintln!("skipped: no shared motion data at {} (set WBWAM_SHARED_DATA)", root.display());
        None
    }
}
