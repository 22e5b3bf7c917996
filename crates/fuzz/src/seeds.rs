//! Where seed inputs come from besides the generators of each target: the shared data and robot
//! folders beside the checkout, when present. Their files are read, trimmed (a few frames or rows
//! are enough to reach every branch of a reader and keep iterations fast) and kept in memory: they
//! are never copied into the repository (their licenses forbid redistribution), and a finding
//! derived from one is saved under `local/`, which git ignores.

use std::path::{Path, PathBuf};

/// The shared folders this run may read seeds from.
#[derive(Clone, Debug, Default)]
pub struct Shared {
    /// `shared/data` (`$WBWAM_SHARED_DATA`), when its `MANIFEST.tsv` is there.
    pub data: Option<PathBuf>,
    /// `shared/robots` (`$WBWAM_SHARED_ROBOTS`), when it is there.
    pub robots: Option<PathBuf>,
}

impl Shared {
    /// The folders of this checkout (`../shared/...` beside the repository, or the variables).
    pub fn find() -> Shared {
        let root = crate::repo_root();
        let data = std::env::var_os("WBWAM_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| root.join("../shared/data"));
        let robots = std::env::var_os("WBWAM_SHARED_ROBOTS").map(PathBuf::from).unwrap_or_else(|| root.join("../shared/robots"));
        Shared {
            data: data.join("MANIFEST.tsv").is_file().then_some(data),
            robots: robots.is_dir().then_some(robots),
        }
    }

    /// No shared folders: only the built-in seeds (the tests, for the same inputs on every machine).
    pub fn none() -> Shared {
        Shared::default()
    }
}

/// The smallest file in `dir` whose name ends in `suffix`, if any.
pub fn smallest(dir: &Path, suffix: &str) -> Option<PathBuf> {
    let mut best: Option<(u64, PathBuf)> = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        if !p.to_string_lossy().ends_with(suffix) {
            continue;
        }
        let Ok(m) = e.metadata() else { continue };
        if best.as_ref().is_none_or(|(s, _)| m.len() < *s) {
            best = Some((m.len(), p));
        }
    }
    best.map(|(_, p)| p)
}

/// Every file in `dir` (not recursive) whose name ends in `suffix`, sorted.
pub fn files(dir: &Path, suffix: &str) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    out.sort();
    out
}

/// A file's bytes, gunzipped when they are gzip.
pub fn read_maybe_gz(path: &Path) -> Option<Vec<u8>> {
    let raw = std::fs::read(path).ok()?;
    if raw.starts_with(&[0x1f, 0x8b]) {
        crate::mutate::gzip::decompress(&raw)
    } else {
        Some(raw)
    }
}

/// A BVH text cut to its first `frames` frames, with `Frames:` saying so.
pub fn trim_bvh(text: &str, frames: usize) -> String {
    let mut out = String::new();
    let mut motion_lines = None;
    for line in text.lines() {
        match motion_lines {
            None => {
                let t = line.trim_start();
                if t.starts_with("Frames:") {
                    out.push_str(&format!("Frames: {frames}\n"));
                    continue;
                }
                out.push_str(line);
                out.push('\n');
                if t.starts_with("Frame Time:") {
                    motion_lines = Some(0);
                }
            }
            Some(n) if n < frames => {
                out.push_str(line);
                out.push('\n');
                motion_lines = Some(n + 1);
            }
            Some(_) => break,
        }
    }
    out
}

/// The first `n` lines of a text.
pub fn head_lines(text: &[u8], n: usize) -> Vec<u8> {
    let mut count = 0;
    for (i, &b) in text.iter().enumerate() {
        if b == b'\n' {
            count += 1;
            if count == n {
                return text[..=i].to_vec();
            }
        }
    }
    text.to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bvh_is_cut_to_its_first_frames() {
        let text = "HIERARCHY\nROOT a\n{\n}\nMOTION\nFrames: 4\nFrame Time: 0.1\n1\n2\n3\n4\n";
        assert_eq!(trim_bvh(text, 2), "HIERARCHY\nROOT a\n{\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1\n2\n");
        assert_eq!(head_lines(b"a\nb\nc\n", 2), b"a\nb\n");
    }
}
