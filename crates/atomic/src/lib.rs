//! Atomic writes: every result wbwam writes (a corpus, a checkpoint, a picture, a video, a
//! dataset) appears whole or not at all, and an existing result is replaced whole.
//!
//! The one rule, stated here and used by every writer:
//! - **A file** is written to a temporary sibling (`.NAME.PID.N.tmp`, same folder, so the rename never
//!   crosses file systems), fsynced, renamed over the target, and the folder is fsynced so the new
//!   name is durable. On any failure the temporary file is removed and the target is left as it was.
//! - **A folder** is built as the sibling `NAME.partial` (a stale one, left by a crashed write, is
//!   removed first), its files fsynced as they are written, then renamed onto the target. An existing
//!   target is first renamed aside (`NAME.old-PID`) and removed only once the new folder is in place;
//!   if the swap fails the old folder is put back.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// An I/O failure of an atomic write, naming the path it happened on.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct AtomicError {
    /// The file or folder the failing step touched.
    pub path: PathBuf,
    /// What the operating system said.
    pub source: io::Error,
}

fn at(path: &Path) -> impl FnOnce(io::Error) -> AtomicError + '_ {
    move |source| AtomicError { path: path.to_path_buf(), source }
}

/// `path`'s folder (`.` for a bare file name) and file name.
fn split(path: &Path) -> Result<(PathBuf, OsString), AtomicError> {
    let name = path
        .file_name()
        .ok_or_else(|| AtomicError { path: path.to_path_buf(), source: io::Error::new(io::ErrorKind::InvalidInput, "path has no file name") })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((dir, name.to_os_string()))
}

/// `path` with `suffix` appended to its last component (`out/ds` -> `out/ds.partial`).
fn with_suffix(path: &Path, suffix: &str) -> Result<PathBuf, AtomicError> {
    let (dir, mut name) = split(path)?;
    name.push(suffix);
    Ok(dir.join(name))
}

/// fsyncs a folder so the names in it are durable (a no-op where folders cannot be opened).
pub fn sync_dir(path: &Path) -> Result<(), AtomicError> {
    #[cfg(unix)]
    File::open(path).and_then(|d| d.sync_all()).map_err(at(path))?;
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

/// A file being written under a temporary name; [`PendingFile::commit`] renames it onto its target,
/// dropping it uncommitted removes it. For writers that stream into the file (the MP4 writer).
#[derive(Debug)]
pub struct PendingFile {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl PendingFile {
    /// Creates the temporary sibling of `target` (which is not touched yet) and opens it.
    pub fn create(target: &Path) -> Result<(PendingFile, File), AtomicError> {
        let (dir, name) = split(target)?;
        // Unique per process and call, so concurrent writers of one target never share a file.
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let mut tmp_name = OsString::from(".");
        tmp_name.push(&name);
        tmp_name.push(format!(".{}.{}.tmp", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
        let tmp = dir.join(tmp_name);
        let file = OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(at(&tmp))?;
        Ok((PendingFile { target: target.to_path_buf(), tmp, committed: false }, file))
    }

    /// The temporary file's path.
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    /// The path the file will have once committed.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// fsyncs `file` (the one [`PendingFile::create`] opened), renames it over the target and fsyncs
    /// the folder.
    pub fn commit(mut self, file: File) -> Result<(), AtomicError> {
        // Data on disk before the rename makes the new name visible.
        file.sync_all().map_err(at(&self.tmp))?;
        drop(file);
        fs::rename(&self.tmp, &self.target).map_err(at(&self.target))?;
        self.committed = true;
        sync_dir(&split(&self.target)?.0)
    }
}

impl Drop for PendingFile {
    fn drop(&mut self) {
        if !self.committed {
            // Best effort: the file may already be gone.
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `path` atomically, `write` filling the file.
pub fn write_with(path: &Path, write: impl FnOnce(&mut File) -> io::Result<()>) -> Result<(), AtomicError> {
    let (pending, mut file) = PendingFile::create(path)?;
    write(&mut file).map_err(at(pending.temp_path()))?;
    pending.commit(file)
}

/// Writes `bytes` to `path` atomically.
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), AtomicError> {
    write_with(path, |f| f.write_all(bytes))
}

/// Creates `path` (inside a folder that is itself written atomically, such as a [`PartialDir`]) with
/// `bytes`, and fsyncs it.
pub fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), AtomicError> {
    let mut f = File::create(path).map_err(at(path))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(at(path))
}

/// Creates `path` for streaming (inside a folder written atomically); the caller fsyncs it with
/// `sync_all` when done.
pub fn create_in_partial(path: &Path) -> Result<File, AtomicError> {
    File::create(path).map_err(at(path))
}

/// Moves the finished file `from` to `to` inside a folder being written atomically (creating `to`'s
/// folders): a rename, or a copy and a removal when the two are on different file systems (an
/// encoder's temporary folder).
pub fn move_file(from: &Path, to: &Path) -> Result<(), AtomicError> {
    if let Some(parent) = to.parent() {
        fs::create_dir_all(parent).map_err(at(parent))?;
    }
    match fs::rename(from, to) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::CrossesDevices => {
            fs::copy(from, to).map_err(at(to))?;
            File::open(to).and_then(|f| f.sync_all()).map_err(at(to))?;
            fs::remove_file(from).map_err(at(from))
        }
        Err(source) => Err(AtomicError { path: from.to_path_buf(), source }),
    }
}

/// Moves the finished folder `from` onto `target`, replacing what was there: the old folder is set
/// aside first (`NAME.old-PID`), put back if the swap fails, and removed once the new one is in place.
pub fn replace_dir(from: &Path, target: &Path) -> Result<(), AtomicError> {
    let (parent, _) = split(target)?;
    let old = with_suffix(target, &format!(".old-{}", std::process::id()))?;
    let had_old = fs::symlink_metadata(target).is_ok();
    if had_old {
        if fs::symlink_metadata(&old).is_ok() {
            fs::remove_dir_all(&old).map_err(at(&old))?;
        }
        fs::rename(target, &old).map_err(at(target))?;
    }
    if let Err(source) = fs::rename(from, target) {
        if had_old {
            // Put the previous folder back; if that fails too the first error is the one to report.
            let _ = fs::rename(&old, target);
        }
        return Err(AtomicError { path: target.to_path_buf(), source });
    }
    sync_dir(&parent)?;
    if had_old {
        // Best effort: the new folder is in place, a leftover old one is only garbage.
        let _ = fs::remove_dir_all(&old);
    }
    Ok(())
}

/// A folder being built as `NAME.partial` beside its target, renamed onto it by
/// [`PartialDir::commit`]. An uncommitted one stays where it is (to look at after a failure) and is
/// removed by the next write of the same target.
#[derive(Debug)]
pub struct PartialDir {
    target: PathBuf,
    partial: PathBuf,
}

impl PartialDir {
    /// Starts building `target`: removes a stale `target.partial`, creates it (and `target`'s parent).
    pub fn create(target: &Path) -> Result<PartialDir, AtomicError> {
        let partial = with_suffix(target, ".partial")?;
        let (parent, _) = split(target)?;
        fs::create_dir_all(&parent).map_err(at(&parent))?;
        if fs::symlink_metadata(&partial).is_ok() {
            fs::remove_dir_all(&partial).map_err(at(&partial))?;
        }
        fs::create_dir(&partial).map_err(at(&partial))?;
        Ok(PartialDir { target: target.to_path_buf(), partial })
    }

    /// The folder being built.
    pub fn path(&self) -> &Path {
        &self.partial
    }

    /// The folder's final path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Writes `rel` (a path inside the folder; its own folders are created) with `bytes`, fsynced.
    pub fn write(&self, rel: impl AsRef<Path>, bytes: &[u8]) -> Result<(), AtomicError> {
        let path = self.partial.join(rel);
        if let Some(dir) = path.parent() {
            fs::create_dir_all(dir).map_err(at(dir))?;
        }
        write_synced(&path, bytes)
    }

    /// Removes the folder being built (best effort: a leftover is removed by the next write).
    pub fn discard(self) {
        let _ = fs::remove_dir_all(&self.partial);
    }

    /// fsyncs every folder inside, then renames the whole onto the target ([`replace_dir`]).
    pub fn commit(self) -> Result<PathBuf, AtomicError> {
        sync_tree(&self.partial)?;
        replace_dir(&self.partial, &self.target)?;
        Ok(self.target)
    }
}

/// Builds `target` as a [`PartialDir`] with `fill`: committed when `fill` succeeds, discarded (so a
/// failed write leaves nothing behind) when it fails.
pub fn build_dir<T, E: From<AtomicError>>(target: &Path, fill: impl FnOnce(&PartialDir) -> Result<T, E>) -> Result<T, E> {
    let partial = PartialDir::create(target)?;
    match fill(&partial) {
        Ok(value) => {
            partial.commit()?;
            Ok(value)
        }
        Err(e) => {
            partial.discard();
            Err(e)
        }
    }
}

/// fsyncs `dir` and every folder below it (files are fsynced as they are written).
fn sync_tree(dir: &Path) -> Result<(), AtomicError> {
    for entry in fs::read_dir(dir).map_err(at(dir))? {
        let entry = entry.map_err(at(dir))?;
        if entry.file_type().map_err(at(dir))?.is_dir() {
            sync_tree(&entry.path())?;
        }
    }
    sync_dir(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn a_file_is_replaced_whole_and_no_temporary_is_left() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("result.json");
        write(&p, b"first").unwrap();
        write(&p, b"second, longer").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second, longer");
        assert_eq!(names(tmp.path()), ["result.json"]);
    }

    #[test]
    fn an_interrupted_file_write_leaves_the_old_file_and_nothing_else() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("result.bin");
        // No target before: a failing writer leaves no file at all.
        let err = write_with(&p, |f| {
            f.write_all(b"half")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("disk full"), "{err}");
        assert!(names(tmp.path()).is_empty());
        // With a target: it is left exactly as it was.
        write(&p, b"old").unwrap();
        assert!(write_with(&p, |_| Err(io::Error::other("killed"))).is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(names(tmp.path()), ["result.bin"]);
        // A pending file dropped before commit (a panic, an early return) is removed too.
        let (pending, mut f) = PendingFile::create(&p).unwrap();
        f.write_all(b"streamed").unwrap();
        assert_eq!(names(tmp.path()).len(), 2);
        drop((pending, f));
        assert_eq!(names(tmp.path()), ["result.bin"]);
        assert_eq!(fs::read(&p).unwrap(), b"old");
    }

    #[test]
    fn a_path_without_a_file_name_is_an_error_naming_it() {
        let err = write(Path::new("/"), b"x").unwrap_err();
        assert_eq!(err.path, Path::new("/"));
    }

    #[test]
    fn a_folder_appears_whole_and_replaces_the_old_one_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("corpus");
        let d = PartialDir::create(&target).unwrap();
        d.write("meta/info.json", b"{}").unwrap();
        d.write("a.bin", b"1").unwrap();
        assert!(!target.exists(), "nothing at the target before commit");
        d.commit().unwrap();
        assert_eq!(names(&target), ["a.bin", "meta"]);
        // A second write replaces the folder whole: the old file `a.bin` is gone.
        let d = PartialDir::create(&target).unwrap();
        d.write("b.bin", b"2").unwrap();
        d.commit().unwrap();
        assert_eq!(names(&target), ["b.bin"]);
        assert_eq!(names(tmp.path()), ["corpus"], "no partial or old folders left");
    }

    #[test]
    fn an_interrupted_folder_write_leaves_the_old_folder_and_the_next_write_clears_it() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("ckpt");
        let d = PartialDir::create(&target).unwrap();
        d.write("model", b"old").unwrap();
        d.commit().unwrap();
        // Interrupted: the partial folder is never committed.
        let d = PartialDir::create(&target).unwrap();
        d.write("model", b"new, half").unwrap();
        drop(d);
        assert_eq!(fs::read(target.join("model")).unwrap(), b"old");
        assert_eq!(names(tmp.path()), ["ckpt", "ckpt.partial"]);
        // The next write starts from an empty partial folder.
        let d = PartialDir::create(&target).unwrap();
        assert!(names(d.path()).is_empty(), "a stale partial folder is removed");
        d.write("model", b"new").unwrap();
        d.commit().unwrap();
        assert_eq!(fs::read(target.join("model")).unwrap(), b"new");
        assert_eq!(names(tmp.path()), ["ckpt"]);
    }

    #[test]
    fn a_failed_build_leaves_nothing_and_a_good_one_replaces_the_target() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("store");
        let failed: Result<(), AtomicError> = build_dir(&target, |d| {
            d.write("half", b"h")?;
            Err(AtomicError { path: d.path().to_path_buf(), source: io::Error::other("bad input") })
        });
        assert!(failed.is_err());
        assert!(names(tmp.path()).is_empty(), "no target and no partial folder");
        let n: Result<usize, AtomicError> = build_dir(&target, |d| d.write("whole", b"w").map(|()| 1));
        assert_eq!(n.unwrap(), 1);
        assert_eq!(names(&target), ["whole"]);
        assert_eq!(names(tmp.path()), ["store"]);
    }

    #[test]
    fn a_failed_swap_puts_the_old_folder_back() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("out");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("keep"), b"k").unwrap();
        // `from` does not exist, so the rename onto the target fails after the old one was set aside.
        assert!(replace_dir(&tmp.path().join("missing"), &target).is_err());
        assert_eq!(fs::read(target.join("keep")).unwrap(), b"k");
        assert_eq!(names(tmp.path()), ["out"]);
    }

    #[test]
    fn a_moved_file_lands_in_a_new_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let from = tmp.path().join("episode.mp4");
        fs::write(&from, b"video").unwrap();
        let to = tmp.path().join("ds.partial/videos/chunk-000/episode.mp4");
        move_file(&from, &to).unwrap();
        assert_eq!(fs::read(&to).unwrap(), b"video");
        assert!(!from.exists());
        assert!(move_file(&from, &to).unwrap_err().to_string().contains("episode.mp4"));
    }
}
