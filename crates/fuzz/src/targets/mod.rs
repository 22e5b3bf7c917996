//! The targets: one per reader of the workspace, each with its seeds, its mutations and the checks
//! of what the reader returns when it accepts an input.
//!
//! A target's input is a list of named parts (one text, or the members of an npz) that is
//! mutated, then encoded into the bytes of one file ([`Enc`]: as is, gzipped, zipped); some
//! iterations mutate the encoded bytes too ([`Harness::mutate_raw`]). The file is what the reader
//! reads (through a temporary file where the reader takes a path), and what a finding saves.

pub mod config;
pub mod corpus;
pub mod lerobot;
pub mod motion;
pub mod policy;
pub mod robot;
pub mod video;

use std::path::{Path, PathBuf};

use rand::Rng as _;

use crate::mutate::{self, Dict};
use crate::seeds::Shared;
use crate::Rng;

/// A named part of an input (an npz member and its bytes; the one text of a text format).
pub type Part = (String, Vec<u8>);

/// How the parts become the bytes of the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Enc {
    /// The one part as is.
    Plain,
    /// The one part gzipped (mutated before compression, so that the CRC is right).
    Gzip,
    /// A zip of the parts, stored (`np.savez`).
    ZipStored,
    /// A zip of the parts, deflated (`np.savez_compressed`).
    ZipDeflated,
}

/// The bytes of a file from its parts.
pub fn encode(parts: &[Part], enc: Enc) -> Vec<u8> {
    match enc {
        Enc::Plain => parts.iter().flat_map(|(_, d)| d.iter().copied()).collect(),
        Enc::Gzip => mutate::gzip::compress(&parts.iter().flat_map(|(_, d)| d.iter().copied()).collect::<Vec<u8>>()),
        Enc::ZipStored => mutate::zipfile::build(parts, false),
        Enc::ZipDeflated => mutate::zipfile::build(parts, true),
    }
}

/// A seed input.
#[derive(Clone, Debug)]
pub struct Seed {
    /// What it is (`synthetic walk`, `shared cmu/mb31/09_03.bvh.gz`).
    pub name: String,
    /// Whether it came from the shared folders (findings from it are saved under `local/`).
    pub real: bool,
    /// Its parts.
    pub parts: Vec<Part>,
    /// How they are encoded.
    pub enc: Enc,
}

impl Seed {
    /// A built-in seed of one part.
    pub fn one(name: impl Into<String>, data: Vec<u8>, enc: Enc) -> Seed {
        Seed { name: name.into(), real: false, parts: vec![(String::new(), data)], enc }
    }

    /// The same seed, marked as shared data.
    pub fn real(mut self) -> Seed {
        self.real = true;
        self
    }
}

/// What a reader did with an input.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// It returned an error (the message).
    Rejected(String),
    /// It returned a value, and the value passed every check.
    Accepted,
    /// It returned a value that failed a check: a non-finite number, an inconsistent length.
    Bad(String),
}

impl Verdict {
    /// The verdict of a reader's result, `check` run on an accepted value.
    pub fn of<T, E: std::fmt::Display>(result: Result<T, E>, check: impl FnOnce(&T) -> Result<(), String>) -> Verdict {
        match result {
            Err(e) => Verdict::Rejected(e.to_string()),
            Ok(v) => match check(&v) {
                Ok(()) => Verdict::Accepted,
                Err(m) => Verdict::Bad(m),
            },
        }
    }

    /// This verdict, then `next` if this one accepted (several readers of one input; the first is
    /// the one whose accept/reject is counted, a bad output of any is a finding).
    pub fn then(self, next: impl FnOnce() -> Verdict) -> Verdict {
        match self {
            Verdict::Accepted => match next() {
                Verdict::Rejected(_) => Verdict::Accepted,
                other => other,
            },
            other => other,
        }
    }

    /// Whether the reader accepted the input.
    pub fn accepted(&self) -> bool {
        matches!(self, Verdict::Accepted)
    }
}

/// One target's seeds, mutations and reader.
pub trait Harness {
    /// The seeds (never empty).
    fn seeds(&self) -> &[Seed];

    /// One structure-aware mutation of `parts`; `others` are the seeds' first parts, to splice from.
    fn mutate(&self, rng: &mut Rng, parts: &mut Vec<Part>, others: &[&[u8]]);

    /// Maybe mutates the encoded bytes (some iterations, after gzip or zip, to test the container
    /// itself); true when it did.
    fn mutate_raw(&self, rng: &mut Rng, enc: Enc, bytes: &mut Vec<u8>) -> bool {
        default_raw(rng, enc, bytes)
    }

    /// Runs the reader on the bytes of one file and checks what it returns.
    fn run(&mut self, input: &[u8]) -> Verdict;
}

/// The default of [`Harness::mutate_raw`]: one in eight gzip or zip iterations mutates the container.
pub fn default_raw(rng: &mut Rng, enc: Enc, bytes: &mut Vec<u8>) -> bool {
    match enc {
        Enc::Gzip if rng.gen_bool(0.125) => {
            mutate::gzip::mutate_raw(rng, bytes);
            true
        }
        Enc::ZipStored | Enc::ZipDeflated if rng.gen_bool(0.125) => {
            mutate::zipfile::mutate_raw(rng, bytes);
            true
        }
        _ => false,
    }
}

/// What the parts of a target are, for [`Simple`]'s mutations.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    /// One text, token mutations of this flavour.
    Text(mutate::text::Flavor),
    /// One JSON text: tree mutations mostly, text ones too.
    Json,
    /// JSON lines: one line's tree mutated, or text mutations.
    JsonLines,
    /// One TOML text: tree mutations mostly, text ones too.
    Toml,
    /// npz members (npy arrays): header fields, data, members removed or renamed.
    Npz,
    /// One safetensors file.
    Safetensors,
    /// One msgpack message.
    Msgpack,
    /// One MP4 file.
    Mp4,
    /// One parquet file.
    Parquet,
}

/// The reader of a [`Simple`] target.
pub type RunFn = Box<dyn FnMut(&[u8]) -> Verdict>;

/// A target built from seeds, a [`Kind`] of mutation and a reader closure (every target here).
pub struct Simple {
    seeds: Vec<Seed>,
    dict: Dict,
    kind: Kind,
    run: RunFn,
}

impl Simple {
    /// A target of `kind` over `seeds`, words for replacements from the seeds plus `words`.
    pub fn new(seeds: Vec<Seed>, kind: Kind, words: &[&str], run: RunFn) -> Simple {
        let texts: Vec<&[u8]> = seeds.iter().flat_map(|s| s.parts.iter().map(|(_, d)| d.as_slice())).collect();
        let dict = match kind {
            Kind::Text(_) | Kind::Json | Kind::JsonLines | Kind::Toml => Dict::from_texts(texts, 2000),
            _ => Dict::default(),
        }
        .with(words);
        Simple { seeds, dict, kind, run }
    }
}

impl Harness for Simple {
    fn seeds(&self) -> &[Seed] {
        &self.seeds
    }

    fn mutate(&self, rng: &mut Rng, parts: &mut Vec<Part>, others: &[&[u8]]) {
        use mutate::text::{generic, Flavor};
        if parts.is_empty() {
            parts.push((String::new(), Vec::new()));
        }
        let d = &self.dict;
        match self.kind {
            Kind::Text(flavor) => mutate::text::mutate(rng, &mut parts[0].1, flavor, d, others),
            Kind::Json => {
                if !(rng.gen_bool(0.6) && mutate::tree::json(rng, &mut parts[0].1, d)) {
                    generic(rng, &mut parts[0].1, d, others);
                }
            }
            Kind::JsonLines => {
                let text = &mut parts[0].1;
                let lines = mutate::text::lines(text);
                let mut done = false;
                if !lines.is_empty() && rng.gen_bool(0.6) {
                    let l = mutate::pick(rng, &lines).clone();
                    let mut line = text[l.clone()].to_vec();
                    if mutate::tree::json(rng, &mut line, d) {
                        // One line stays one line: print compact.
                        if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&line) {
                            line = serde_json::to_vec(&v).unwrap_or(line);
                        }
                        mutate::text::splice(text, l, &line);
                        done = true;
                    }
                }
                if !done {
                    mutate::text::mutate(rng, text, Flavor::Plain, d, others);
                }
            }
            Kind::Toml => {
                if !(rng.gen_bool(0.5) && mutate::tree::toml(rng, &mut parts[0].1, d)) {
                    generic(rng, &mut parts[0].1, d, others);
                }
            }
            Kind::Npz => npz_members(rng, parts, d),
            Kind::Safetensors => mutate::safetensors::mutate(rng, &mut parts[0].1, d),
            Kind::Msgpack => mutate::msgpack::mutate(rng, &mut parts[0].1, d),
            Kind::Mp4 => mutate::mp4::mutate(rng, &mut parts[0].1),
            Kind::Parquet => mutate::parquet::mutate(rng, &mut parts[0].1),
        }
    }

    fn run(&mut self, input: &[u8]) -> Verdict {
        (self.run)(input)
    }
}

/// One mutation of the members of an npz: a member's npy mutated (mostly), removed, renamed to
/// another array name the reader looks for, or duplicated under another name.
fn npz_members(rng: &mut Rng, parts: &mut Vec<Part>, dict: &Dict) {
    let i = rng.gen_range(0..parts.len());
    match rng.gen_range(0..20) {
        0 if parts.len() > 1 => {
            parts.remove(i);
        }
        1 => {
            if let Some(w) = dict.word(rng) {
                parts[i].0 = format!("{}.npy", String::from_utf8_lossy(w));
            }
        }
        2 => {
            // Another member's bytes under this member's name (a shape or dtype the reader did
            // not expect, but a well-formed array).
            let j = rng.gen_range(0..parts.len());
            parts[i].1 = parts[j].1.clone();
        }
        _ => mutate::npy::mutate(rng, &mut parts[i].1, dict),
    }
}

/// A seed of the members of the npz at `path` (written by one of the project's writers).
pub fn npz_seed(name: &str, path: &Path) -> anyhow::Result<Seed> {
    let parts = mutate::zipfile::split(&std::fs::read(path)?)?;
    Ok(Seed { name: name.into(), real: false, parts, enc: Enc::ZipStored })
}

/// Writes `input` to `path` for a reader that takes a path; an I/O error there is the harness's,
/// not the reader's, and is reported as a bad output so that it is seen rather than counted as a
/// rejection.
pub fn write_input(path: &Path, input: &[u8]) -> Result<(), Verdict> {
    std::fs::write(path, input).map_err(|e| Verdict::Bad(format!("harness could not write {}: {e}", path.display())))
}

/// Text for readers that take `&str`: an input that is not UTF-8 is rejected as a file reader
/// (`read_to_string`) would reject it.
pub fn utf8(input: &[u8]) -> Result<&str, Verdict> {
    std::str::from_utf8(input).map_err(|e| Verdict::Rejected(format!("not UTF-8: {e}")))
}

/// What every target is built from: the shared folders (seeds) and nothing else.
#[derive(Clone, Debug, Default)]
pub struct Setup {
    /// The shared folders to take real seeds from (none in tests).
    pub shared: Shared,
}

/// A target: its name, the reader's entry points, and how to build its harness.
pub struct TargetDef {
    /// The name on the command line and the folder of its findings.
    pub name: &'static str,
    /// The public entry points it calls (and checks).
    pub entry: &'static str,
    /// Builds the harness (seeds and fixtures are made here, once per campaign).
    pub make: fn(&Setup) -> anyhow::Result<Box<dyn Harness>>,
}

/// Every target, in the order `all` runs them.
pub fn all() -> Vec<TargetDef> {
    let mut v = Vec::new();
    v.extend(motion::targets());
    v.extend(robot::targets());
    v.extend(lerobot::targets());
    v.extend(corpus::targets());
    v.extend(config::targets());
    v.extend(policy::targets());
    v.extend(video::targets());
    v
}

/// The target named `name`.
pub fn find(name: &str) -> Option<TargetDef> {
    all().into_iter().find(|t| t.name == name)
}

/// A scratch folder for a harness's files (removed when the harness is dropped, or by the
/// supervisor when the process dies: its name starts with [`scratch_prefix`]).
pub fn scratch(target: &str) -> anyhow::Result<tempfile::TempDir> {
    Ok(tempfile::Builder::new().prefix(&scratch_prefix(target, std::process::id())).tempdir()?)
}

/// How the scratch folders of process `pid` fuzzing `target` begin.
pub fn scratch_prefix(target: &str, pid: u32) -> String {
    format!("wbwam-fuzz-{target}-{pid}-")
}

/// `dir/name`, for the input file of a path-taking reader.
pub fn input_path(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}
