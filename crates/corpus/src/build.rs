//! Building a corpus from a config: list files, load and canonicalize them in parallel, filter,
//! attach texts and capture ids, and write the store. A corrupt file becomes a rejection, never a
//! failed build.
//!
//! Humanoid sources need their adapters: [`build_with_adapters`] and [`load_all_with_adapters`]
//! take the [`AdapterLoader`] that resolves them; [`build`] and [`load_all`] pass none, which is
//! fine for configs without humanoid sources.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;
use wbwam_motion::rig::RigProfile;
use wbwam_motion::smpl::SmplOptions;
use wbwam_motion::source::{BvhSource, MotionSource, SmplSource};
use wbwam_motion::CANONICAL_FPS;

use crate::config::{CaptureRule, ConfigError, CorpusConfig, Format, JointLayout, SourceConfig, TextSource};
use crate::filters::{apply, Rejection};
use crate::humanoid::{lerobot_inputs, lerobot_root, AdapterLoader, HumanoidSource};
use crate::store::{write_corpus, CorpusMeta, CorpusSummary, SequenceRecord, StoreError};

/// A build problem that stops the build (bad config, unwritable output). Bad input files do not.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The config is wrong.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A glob pattern is invalid.
    #[error("source `{source_name}`: bad glob `{pattern}`: {message}")]
    Glob { source_name: String, pattern: String, message: String },
    /// A rig or mapping named in the config is unknown or invalid.
    #[error("source `{source_name}`: {source}")]
    Rig { source_name: String, source: wbwam_motion::rig::RigError },
    /// A humanoid source cannot be set up: unknown robot, no adapter loader, a bad checkpoint.
    #[error("source `{source_name}`: {source}")]
    Humanoid { source_name: String, source: crate::humanoid::HumanoidSourceError },
    /// A text table could not be read.
    #[error("{path}: {message}")]
    Text { path: PathBuf, message: String },
    /// `--shard I/N` is out of range.
    #[error("shard {index}/{count}: need 0 <= I < N")]
    Shard { index: usize, count: usize },
    /// Writing the corpus failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// One rejected file or piece, for the report.
#[derive(Clone, Debug, Serialize)]
pub struct RejectionEntry {
    /// Source name.
    pub source: String,
    /// Input file.
    pub file: String,
    /// Reason and offending value.
    #[serde(flatten)]
    pub rejection: Rejection,
}

/// Part `index` of `count` of a build: file k (in the sorted global file list) goes to part k % count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardSpec {
    /// This part, 0-based.
    pub index: usize,
    /// Number of parts.
    pub count: usize,
}

/// `I/N` as the command line writes it (`--shard 0/4`): part I of N, 0 <= I < N.
impl std::str::FromStr for ShardSpec {
    type Err = ShardSpecError;

    fn from_str(s: &str) -> Result<ShardSpec, ShardSpecError> {
        let (i, n) = s.split_once('/').ok_or(ShardSpecError::Form)?;
        let index = i.parse().map_err(|_| ShardSpecError::Index(i.to_string()))?;
        let count = n.parse().map_err(|_| ShardSpecError::Count(n.to_string()))?;
        if count == 0 || index >= count {
            return Err(ShardSpecError::Range { index, count });
        }
        Ok(ShardSpec { index, count })
    }
}

/// A `--shard` value that is not `I/N` with 0 <= I < N.
#[derive(Debug, thiserror::Error)]
pub enum ShardSpecError {
    /// No slash.
    #[error("expected I/N, e.g. 0/4")]
    Form,
    /// I is not a number.
    #[error("bad part index `{0}`")]
    Index(String),
    /// N is not a number.
    #[error("bad part count `{0}`")]
    Count(String),
    /// I is not below N.
    #[error("need 0 <= I < N, got {index}/{count}")]
    Range {
        /// I.
        index: usize,
        /// N.
        count: usize,
    },
}

/// The files of every source, sorted, paired with their source index. For a LeRobot source the
/// globs match dataset roots and the files are their episodes on disk (a root that cannot be
/// listed stays as itself, to be reported as a rejection).
pub fn list_files(config: &CorpusConfig) -> Result<Vec<(usize, PathBuf)>, BuildError> {
    let mut out = Vec::new();
    for (si, s) in config.sources.iter().enumerate() {
        let mut files = Vec::new();
        for pattern in &s.paths {
            let paths = glob::glob(pattern).map_err(|e| BuildError::Glob {
                source_name: s.name.clone(),
                pattern: pattern.clone(),
                message: e.to_string(),
            })?;
            for p in paths.filter_map(Result::ok) {
                if is_lerobot(s) {
                    if p.is_dir() {
                        files.extend(lerobot_inputs(&p));
                    }
                } else if p.is_file() {
                    files.push(p);
                }
            }
        }
        files.sort();
        files.dedup();
        out.extend(files.into_iter().map(|f| (si, f)));
    }
    Ok(out)
}

fn is_lerobot(s: &SourceConfig) -> bool {
    s.format == Format::Humanoid && s.layout == Some(JointLayout::Lerobot)
}

/// The name of a file's sequence in ids, capture ids and text tables: the file stem, and for a
/// LeRobot episode `<dataset folder>/<episode stem>` (every dataset has an `episode_000000`).
fn sequence_stem(s: &SourceConfig, path: &Path) -> String {
    let stem = file_stem(path);
    let dataset = if is_lerobot(s) { lerobot_root(path).and_then(Path::file_name) } else { None };
    match dataset {
        Some(dataset) => format!("{}/{stem}", dataset.to_string_lossy()),
        None => stem,
    }
}

fn file_stem(path: &Path) -> String {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let name = name.strip_suffix(".gz").unwrap_or(&name).to_string();
    match name.rfind('.') {
        Some(i) => name[..i].to_string(),
        None => name,
    }
}

/// The CMU trial id of a file stem (`07_01`, `131_01`), if it has that shape.
fn cmu_trial(stem: &str) -> Option<String> {
    let (s, t) = stem.split_once('_')?;
    let (s, t) = (s.parse::<u32>().ok()?, t.parse::<u32>().ok()?);
    Some(format!("{s:02}_{t:02}"))
}

/// Texts of a source, by file stem.
struct Texts {
    table: HashMap<String, Vec<String>>,
}

impl Texts {
    fn load(s: &SourceConfig) -> Result<Texts, BuildError> {
        let mut table = HashMap::new();
        let read = |p: &Path| std::fs::read_to_string(p).map_err(|e| BuildError::Text { path: p.to_owned(), message: e.to_string() });
        match (s.text, &s.text_path) {
            (TextSource::Cmu, Some(p)) => {
                for line in read(p)?.lines().skip(1) {
                    if let Some((id, text)) = line.split_once(',') {
                        let text = text.trim().trim_matches('"').to_string();
                        if let Some(id) = cmu_trial(id.trim()) {
                            if !text.is_empty() && text != "Unknown" {
                                table.insert(id, vec![text]);
                            }
                        }
                    }
                }
            }
            (TextSource::Tsv, Some(p)) => {
                for line in read(p)?.lines() {
                    if let Some((name, text)) = line.split_once('\t') {
                        table.entry(name.to_string()).or_insert_with(Vec::new).push(text.to_string());
                    }
                }
            }
            _ => {}
        }
        Ok(Texts { table })
    }

    fn for_sequence(&self, s: &SourceConfig, stem: &str) -> Vec<String> {
        match s.text {
            TextSource::None => vec![],
            TextSource::Cmu => cmu_trial(stem).and_then(|id| self.table.get(&id).cloned()).unwrap_or_default(),
            TextSource::Tsv => self.table.get(stem).cloned().unwrap_or_default(),
            TextSource::Bandai => bandai_text(stem).into_iter().collect(),
            TextSource::Lafan1 => lafan1_text(stem).into_iter().collect(),
            TextSource::Humanml3d => s
                .text_path
                .as_ref()
                .and_then(|dir| std::fs::read_to_string(dir.join(format!("{stem}.txt"))).ok())
                .map(|t| t.lines().filter_map(|l| l.split('#').next()).map(str::trim).filter(|l| !l.is_empty()).map(String::from).collect())
                .unwrap_or_default(),
        }
    }
}

/// `dataset-1_raise-up-both-hands_feminine_001` -> "raise up both hands, feminine style".
pub fn bandai_text(stem: &str) -> Option<String> {
    let parts: Vec<&str> = stem.split('_').collect();
    if parts.len() < 4 || !parts[0].starts_with("dataset-") {
        return None;
    }
    Some(format!("{}, {} style", parts[1].replace('-', " "), parts[2].replace('-', " ")))
}

/// `fallAndGetUp2_subject2` -> "fall and get up"; `walk4_subject1` -> "walk" (LAFAN1 take names).
pub fn lafan1_text(stem: &str) -> Option<String> {
    let (take, subject) = stem.split_once('_')?;
    let action = take.trim_end_matches(|c: char| c.is_ascii_digit());
    if !subject.starts_with("subject") || action.is_empty() || !action.chars().all(|c| c.is_ascii_alphabetic()) {
        return None;
    }
    let mut words = String::new();
    for c in action.chars() {
        if c.is_ascii_uppercase() && !words.is_empty() {
            words.push(' ');
        }
        words.push(c.to_ascii_lowercase());
    }
    Some(words)
}

fn capture_id(s: &SourceConfig, stem: &str) -> String {
    match s.capture_rule() {
        CaptureRule::CmuTrial => match cmu_trial(stem) {
            Some(id) => format!("cmu:{id}"),
            None => format!("{}:{stem}", s.name),
        },
        CaptureRule::File => format!("{}:{stem}", s.name),
        CaptureRule::Stem => stem.to_string(),
    }
}

/// How one source's files are loaded.
enum Loader {
    /// A motion file format of the motion library.
    Motion(Box<dyn MotionSource>),
    /// Robot joint states through an adapter.
    Humanoid(HumanoidSource),
}

impl Loader {
    /// Load and canonicalize `path` at 30 fps, or the rejection.
    fn load(&self, path: &Path) -> Result<wbwam_motion::source::Loaded, Rejection> {
        match self {
            Loader::Motion(m) => m.load(path, CANONICAL_FPS).map_err(|e| Rejection::Unreadable { error: e.to_string() }),
            Loader::Humanoid(h) => h.load(path),
        }
    }
}

fn make_source(s: &SourceConfig, adapters: Option<AdapterLoader<'_>>) -> Result<Loader, BuildError> {
    Ok(Loader::Motion(match s.format {
        Format::Bvh => {
            let profile = RigProfile::chosen(s.rig.as_deref(), s.mapping.as_deref())
                .map_err(|source| BuildError::Rig { source_name: s.name.clone(), source })?;
            Box::new(BvhSource { profile, fps_override: s.fps })
        }
        Format::Smpl => Box::new(SmplSource { options: SmplOptions { fps: s.fps, up: None } }),
        Format::Humanoid => {
            let source = HumanoidSource::new(s, adapters)
                .map_err(|source| BuildError::Humanoid { source_name: s.name.clone(), source })?;
            return Ok(Loader::Humanoid(source));
        }
    }))
}

/// One file's outcome: its kept pieces, its rejections and the leading frames dropped, or the
/// rejection of the whole file.
type FileOutcome = (usize, PathBuf, Result<(Vec<SequenceRecord>, Vec<Rejection>, usize), Rejection>);

/// The outcome of loading the files of a build (before writing).
pub struct Loaded {
    /// Kept sequences.
    pub records: Vec<SequenceRecord>,
    /// Every rejection.
    pub rejections: Vec<RejectionEntry>,
    /// Per-source counts (files, dropped leading frames).
    pub sources: BTreeMap<String, SourceCounts>,
}

/// Counts per source for the metadata.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SourceCounts {
    /// Input files.
    pub files: u64,
    /// Leading non-motion source frames dropped.
    pub dropped_leading_frames: u64,
}

/// Load, canonicalize and filter every file of `config` (or of one part of it); a config with
/// humanoid sources needs [`load_all_with_adapters`].
pub fn load_all(
    config: &CorpusConfig,
    shard: Option<ShardSpec>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Loaded, BuildError> {
    load_all_with_adapters(config, shard, None, progress)
}

/// [`load_all`] with `adapters` resolving the humanoid sources' `adapter` paths. A humanoid source
/// without a loader, or whose adapter does not load, fails the build before any file is read.
pub fn load_all_with_adapters(
    config: &CorpusConfig,
    shard: Option<ShardSpec>,
    adapters: Option<AdapterLoader<'_>>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Loaded, BuildError> {
    let mut files = list_files(config)?;
    if let Some(ShardSpec { index, count }) = shard {
        if count == 0 || index >= count {
            return Err(BuildError::Shard { index, count });
        }
        files = files.into_iter().enumerate().filter(|(k, _)| k % count == index).map(|(_, f)| f).collect();
    }
    let sources: Vec<Loader> = config.sources.iter().map(|s| make_source(s, adapters)).collect::<Result<_, _>>()?;
    let texts: Vec<Texts> = config.sources.iter().map(Texts::load).collect::<Result<_, _>>()?;
    let total = files.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<FileOutcome> = files
        .par_iter()
        .map(|(si, path)| {
            let s = &config.sources[*si];
            let out = sources[*si].load(path).map(|loaded| {
                let (pieces, rejections) = apply(&loaded.motion, loaded.raw_max_abs_axis_angle, &config.filters);
                let whole = pieces.len() == 1 && pieces[0].len() == loaded.motion.frames();
                let file = path.to_string_lossy().into_owned();
                let stem = sequence_stem(s, path);
                let records = pieces
                    .iter()
                    .enumerate()
                    .map(|(k, r)| SequenceRecord {
                        id: if whole { format!("{}/{stem}", s.name) } else { format!("{}/{stem}#{k}", s.name) },
                        source: s.name.clone(),
                        file: file.clone(),
                        capture: capture_id(s, &stem),
                        texts: texts[*si].for_sequence(s, &stem),
                        weight: s.weight,
                        motion: loaded.motion.slice(r.clone()),
                    })
                    .collect();
                (records, rejections, loaded.dropped_leading)
            });
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1, total);
            (*si, path.clone(), out)
        })
        .collect();
    let mut loaded = Loaded { records: vec![], rejections: vec![], sources: BTreeMap::new() };
    for s in &config.sources {
        loaded.sources.entry(s.name.clone()).or_default();
    }
    for (si, path, r) in results {
        let name = config.sources[si].name.clone();
        let counts = loaded.sources.entry(name.clone()).or_default();
        counts.files += 1;
        let file = path.to_string_lossy().into_owned();
        match r {
            Ok((records, rejections, dropped)) => {
                counts.dropped_leading_frames += dropped as u64;
                loaded.records.extend(records);
                loaded.rejections.extend(rejections.into_iter().map(|rejection| RejectionEntry { source: name.clone(), file: file.clone(), rejection }));
            }
            Err(rejection) => loaded.rejections.push(RejectionEntry { source: name, file, rejection }),
        }
    }
    Ok(loaded)
}

/// Build a corpus (or one part of it) into `out`; a config with humanoid sources needs
/// [`build_with_adapters`].
pub fn build(
    config: &CorpusConfig,
    config_path: &Path,
    out: &Path,
    shard: Option<ShardSpec>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CorpusSummary, BuildError> {
    build_with_adapters(config, config_path, out, shard, None, progress)
}

/// [`build`] with `adapters` resolving the humanoid sources' `adapter` paths (see
/// [`load_all_with_adapters`]).
pub fn build_with_adapters(
    config: &CorpusConfig,
    config_path: &Path,
    out: &Path,
    shard: Option<ShardSpec>,
    adapters: Option<AdapterLoader<'_>>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CorpusSummary, BuildError> {
    let loaded = load_all_with_adapters(config, shard, adapters, progress)?;
    let mut sources = serde_json::Map::new();
    for (name, counts) in &loaded.sources {
        let cfg = config.sources.iter().find(|s| &s.name == name);
        sources.insert(
            name.clone(),
            serde_json::json!({
                "files": counts.files,
                "dropped_leading_frames": counts.dropped_leading_frames,
                "config": cfg,
            }),
        );
    }
    let meta = CorpusMeta {
        sources: serde_json::Value::Object(sources),
        rejections: serde_json::to_value(&loaded.rejections).unwrap_or_default(),
        build: serde_json::json!({
            "config": config_path.to_string_lossy(),
            "filters": config.filters,
            "fps": CANONICAL_FPS,
        }),
    };
    Ok(write_corpus(out, loaded.records, meta)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_texts() {
        assert_eq!(cmu_trial("7_1").as_deref(), Some("07_01"));
        assert_eq!(cmu_trial("131_03").as_deref(), Some("131_03"));
        assert_eq!(cmu_trial("acrnn_martial_01"), None);
        assert_eq!(file_stem(Path::new("a/b/07_01.bvh.gz")), "07_01");
        assert_eq!(
            bandai_text("dataset-2_raise-up-both-hands_feminine_001").as_deref(),
            Some("raise up both hands, feminine style")
        );
        assert_eq!(lafan1_text("walk4_subject1").as_deref(), Some("walk"));
        assert_eq!(lafan1_text("fallAndGetUp2_subject2").as_deref(), Some("fall and get up"));
        assert_eq!(lafan1_text("dance1_subject1").as_deref(), Some("dance"));
        assert_eq!(lafan1_text("07_01"), None);
        assert_eq!(lafan1_text("walk4_take1"), None);
    }
}
