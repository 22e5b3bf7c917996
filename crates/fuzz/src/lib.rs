//! A fuzzing harness for every reader of the workspace, on stable Rust (issue 20).
//!
//! No libFuzzer and no coverage feedback: a seeded mutation engine of its own ([`mutate`]), aware of
//! the structure of each format (tokens of text formats, header fields and lengths of binary ones,
//! compressed inputs mutated before compression so that mutations get past checksums), fed with
//! small valid inputs built by the project's own writers and synthetic generators, plus real files
//! of `../shared/data` and `../shared/robots` where the checkout has them ([`seeds`]).
//!
//! Each iteration runs one reader on one mutated input under `catch_unwind` ([`campaign`]); a panic,
//! an accepted input whose outputs are not all finite (or not consistent), an allocation above the
//! guard's threshold ([`alloc`]), or an iteration that takes seconds is a finding: it is minimized
//! ([`minimize`]) and saved with a description of what went wrong. A crash that unwinding cannot
//! catch (an abort, a segfault, an allocation past the hard cap) writes its input to a file before
//! the process dies ([`crash`]).
//!
//! The targets, one per reader, are in [`targets`]; `wbwam-fuzz list` prints them with the entry
//! points they call.

pub mod alloc;
pub mod campaign;
pub mod crash;
pub mod finite;
pub mod minimize;
pub mod mutate;
pub mod seeds;
pub mod targets;

/// The random number generator of every campaign: a seeded ChaCha8 stream, so that a seed gives
/// the same inputs on every machine.
pub type Rng = rand_chacha::ChaCha8Rng;

/// The folder of this crate in the checkout (where `regressions/` and `found/` are).
pub fn crate_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The repository root (two levels above this crate).
pub fn repo_root() -> std::path::PathBuf {
    crate_dir().join("../..")
}
