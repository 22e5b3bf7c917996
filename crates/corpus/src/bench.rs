//! Benchmarks behind `wbwam bench` (measured, never asserted in tests). Everything runs on one thread
//! so the figures are per core.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::{canonicalize_bvh, Canonicalizer};
use wbwam_motion::rig::detect;

use crate::sampler::{bench_fill, bench_views, WindowSampler};
use crate::store::Corpus;

/// Canonicalization throughput on a set of files, beside the parse floor.
#[derive(Clone, Debug, Serialize)]
pub struct CanonicalizationBench {
    /// Files measured.
    pub files: usize,
    /// Source frames in them.
    pub frames: usize,
    /// Inflate + parse only, source frames per second.
    pub floor_fps: f64,
    /// Inflate + parse + canonicalize + resample to 30 fps, source frames per second.
    pub end_to_end_fps: f64,
    /// end_to_end / floor time ratio (target <= 1.5).
    pub ratio: f64,
    /// Per rig: canonicalization of already parsed channel values, frames per second.
    pub per_rig: Vec<(String, usize, f64)>,
}

impl CanonicalizationBench {
    /// The figures as a text table; `data` names the files' origin.
    pub fn table(&self, data: &str) -> String {
        let mut s = format!("canonicalization, one core, {} files, {} source frames ({data}):\n", self.files, self.frames);
        s += &format!("  inflate + parse (floor):        {:>12.0} frames/s\n", self.floor_fps);
        s += &format!("  end to end (+ canonicalize):    {:>12.0} frames/s   ({:.2}x the floor's time; target <= 1.5x)\n", self.end_to_end_fps, self.ratio);
        s += "  parsed channel values -> 63-D, per rig:\n";
        for (rig, n, fps) in &self.per_rig {
            s += &format!("    {rig:<18} {n:>8} frames {fps:>12.0} frames/s\n");
        }
        s
    }
}

/// Measure canonicalization on `files` (each read once to warm the page cache first).
pub fn canonicalization(files: &[PathBuf]) -> CanonicalizationBench {
    for f in files {
        let _ = std::fs::read(f);
    }
    let t0 = Instant::now();
    let mut frames = 0;
    let mut parsed = Vec::new();
    for f in files {
        if let Ok(b) = Bvh::read(f) {
            frames += b.frames();
            parsed.push(b);
        }
    }
    let floor = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    for f in files {
        if let Ok(b) = Bvh::read(f) {
            if let Ok(p) = detect(&b) {
                std::hint::black_box(canonicalize_bvh(&b, p, 30.0).ok());
            }
        }
    }
    let e2e = t1.elapsed().as_secs_f64();
    let mut per_rig: Vec<(String, usize, f64)> = Vec::new();
    let mut groups: std::collections::BTreeMap<String, Vec<(&Bvh, Canonicalizer)>> = Default::default();
    for b in &parsed {
        if let Ok(p) = detect(b) {
            if let Ok(c) = Canonicalizer::new(b, p) {
                groups.entry(c.profile.name.clone()).or_default().push((b, c));
            }
        }
    }
    for (rig, items) in groups {
        let n: usize = items.iter().map(|(b, _)| b.frames()).sum();
        let t = Instant::now();
        for (b, c) in &items {
            std::hint::black_box(c.run(b));
        }
        per_rig.push((rig, n, n as f64 / t.elapsed().as_secs_f64()));
    }
    CanonicalizationBench {
        files: parsed.len(),
        frames,
        floor_fps: frames as f64 / floor,
        end_to_end_fps: frames as f64 / e2e,
        ratio: e2e / floor,
        per_rig,
    }
}

/// Window sampler throughput.
#[derive(Clone, Debug, Serialize)]
pub struct SamplerBench {
    /// Zero-copy window views per second.
    pub views_per_s: f64,
    /// Batch size used for filling.
    pub batch: usize,
    /// Filling a contiguous (B, 48, 63) f32 batch, GB/s.
    pub fill_gb_s: f64,
    /// memcpy of the same bytes, GB/s.
    pub memcpy_gb_s: f64,
}

impl SamplerBench {
    /// The figures as a text table.
    pub fn table(&self) -> String {
        format!(
            "window sampler (48 frames = 16 history + 32 future), one core:\n  views:        {:>12.0} windows/s\n  batch fill:   {:>12.2} GB/s (B = {})   memcpy of the same bytes: {:.2} GB/s\n",
            self.views_per_s, self.fill_gb_s, self.batch, self.memcpy_gb_s
        )
    }
}

/// Measure the sampler on the training split of `corpus`.
pub fn sampler(corpus: &Corpus, batch: usize) -> Result<SamplerBench, crate::sampler::SamplerError> {
    let train = corpus.split_indices(crate::split::Split::Train);
    let mut s = WindowSampler::new(corpus, &train, 0)?;
    let views_per_s = bench_views(&mut s, 2_000_000);
    let mut buf = vec![0f32; batch * crate::sampler::WINDOW_FLOATS];
    let (fill_gb_s, memcpy_gb_s) = bench_fill(&mut s, &mut buf, 200);
    Ok(SamplerBench { views_per_s, batch, fill_gb_s, memcpy_gb_s })
}

/// Why `wbwam bench --only corpus` could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The shared config could not be read or rooted at the data folder.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The files could not be listed, or the synthetic corpus built.
    #[error(transparent)]
    Build(#[from] crate::build::BuildError),
    /// The corpus could not be opened.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The sampler could not start.
    #[error(transparent)]
    Sampler(#[from] crate::sampler::SamplerError),
    /// The synthetic source could not be written.
    #[error(transparent)]
    Synthetic(#[from] wbwam_atomic::AtomicError),
    /// No temporary folder could be made for the synthetic inputs.
    #[error("a temporary folder in {}: {source}", std::env::temp_dir().display())]
    Temp {
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The data folder does not exist.
    #[error("data folder {path}: {source}")]
    Data {
        /// The folder.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
}

/// Both corpus benchmarks and what they ran on.
#[derive(Clone, Debug, Serialize)]
pub struct CorpusBench {
    /// The canonicalized files' origin (the data folder, or "synthetic").
    pub data: String,
    /// Canonicalization beside the parse floor.
    pub canonicalization: CanonicalizationBench,
    /// The window sampler.
    pub sampler: SamplerBench,
}

impl CorpusBench {
    /// Both tables.
    pub fn table(&self) -> String {
        self.canonicalization.table(&self.data) + &self.sampler.table()
    }
}

/// `wbwam bench --only corpus` on the current thread pool: canonicalization of the files of
/// `config` (run from the repo root: `configs/shared-data.toml`) rooted at `data`, or of the
/// synthetic source when `data` is `None`; the sampler on `corpus`, or on a synthetic corpus
/// built in a temporary folder.
pub fn corpus_bench(config: &Path, data: Option<&Path>, corpus: Option<&Path>) -> Result<CorpusBench, BenchError> {
    let tmp = tempfile::tempdir().map_err(|source| BenchError::Temp { source })?;
    let tmp = tmp.path();
    let files: Vec<PathBuf> = match data {
        Some(d) => {
            let root = std::fs::canonicalize(d).map_err(|source| BenchError::Data { path: d.to_path_buf(), source })?;
            let cfg = crate::config::CorpusConfig::from_file_with_root(config, &root)?;
            crate::build::list_files(&cfg)?.into_iter().map(|(_, f)| f).collect()
        }
        None => wbwam_motion::synthetic::write_dataset(&tmp.join("bvh"), 0, 8, 6.0, 120.0)?,
    };
    let canonicalization = canonicalization(&files);
    let corpus_dir = match corpus {
        Some(c) => c.to_path_buf(),
        None => {
            let bvh = wbwam_motion::synthetic::write_dataset(&tmp.join("synth"), 0, 16, 10.0, 30.0)?;
            let sources = vec![crate::config::SourceConfig::synthetic(bvh.iter().map(|p| p.to_string_lossy().into_owned()).collect(), None)];
            let cfg = crate::config::CorpusConfig { root: None, filters: Default::default(), sources };
            let dir = tmp.join("corpus");
            crate::build::build(&cfg, Path::new("<bench>"), &dir, None, &|_, _| {})?;
            dir
        }
    };
    let sampler = sampler(&Corpus::open(&corpus_dir)?, 256)?;
    let data = data.map_or("synthetic".into(), |d| d.display().to_string());
    Ok(CorpusBench { data, canonicalization, sampler })
}
