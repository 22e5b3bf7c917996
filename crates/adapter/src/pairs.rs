//! The pair store: (robot joint state, canonical 63-D pose) frame pairs, made by retargeting human
//! motion onto a robot, in the corpus's shard format.
//!
//! The 63-D side *is* a corpus: it is written by [`wbwam_corpus::store::write_corpus`] into
//! `motion/`, so it gets the corpus's validation (30 fps, shapes, finite values, unique ids),
//! sharding, sequence index, train-only statistics and, above all, its split rule by capture
//! hash: a capture lands on the same side of the split here as in any corpus built from the same
//! captures (both use `split_of(capture, HELDOUT_FRACTION)`, 10 % held out), so G_e is never
//! evaluated on a capture the Motion Expert trained on, and vice versa. Every corpus tool
//! (`Corpus::open`, Python `safetensors`) reads `motion/` unchanged. The robot side is one
//! `dof` shard per corpus shard with the same rows, so no second index is needed:
//!
//! ```text
//! pairs.json                      format_version, robot, joint_names (the d_e input order), d_e,
//!                                 lacking_joints, dof shard list (frames, bytes, sha256), summary.
//!                                 Written last: its presence marks a whole store.
//! motion/                         a corpus (meta/info.json, index.jsonl, stats.json,
//!   frames/shard-NNNNN.safetensors  poses (N,63), root_orient (N,3), trans (N,3) float32)
//! dof/shard-NNNNN.safetensors     tensor dof (N, d_e) float32 little-endian: row r is the robot
//!                                 joint state (radians, joint_names order) of row r of
//!                                 motion/frames/shard-NNNNN.safetensors.
//! ```
//!
//! Python: sequence `k` of `motion/index.jsonl` has its joint states at rows
//! `offset..offset+frames` of `dof/shard-%05d.safetensors % shard`, like its poses.
//!
//! [`PairSet::open`] reads the `dof` shards into memory (for the G1, 29 floats = 116 bytes a
//! frame, 12.5 MB an hour at 30 fps) and checks their SHA-256; the poses stay memory-mapped by
//! the corpus.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use wbwam_corpus::split::Split;
use wbwam_atomic::PartialDir;
use wbwam_corpus::store::{write_corpus, Corpus, CorpusMeta, SequenceEntry, SequenceRecord, Totals};
use wbwam_engine::params::read_f32_into;
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::CanonicalMotion;

use crate::joints::lacking_joints;
use crate::{io_err, AdapterError, Result};

/// Version of the layout; [`PairSet::open`] refuses any other.
pub const FORMAT_VERSION: u32 = 1;
/// The description file, relative to the store.
pub const PAIRS_FILE: &str = "pairs.json";
/// The corpus of the 63-D side, relative to the store.
pub const MOTION_DIR: &str = "motion";
/// The folder of the joint-state shards, relative to the store.
pub const DOF_DIR: &str = "dof";
/// Name of the joint-state tensor in each `dof` shard.
pub const DOF_TENSOR: &str = "dof";

/// One retargeted sequence: the robot's joint states and the canonical motion they came from,
/// frame for frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PairSequence {
    /// Unique id in the store (the corpus sequence id it was retargeted from is a good choice).
    pub id: String,
    /// Source name (e.g. the corpus source).
    pub source: String,
    /// Input file the human motion came from, as the corpus records it.
    pub file: String,
    /// Capture id; decides the split (see the module doc).
    pub capture: String,
    /// Text descriptions (may be empty).
    pub texts: Vec<String>,
    /// Frames per second; must be the corpus's 30.
    pub fps: f64,
    /// `(T, d_e)` robot joint angles, radians, in the store's joint order.
    pub dof: Vec<f32>,
    /// `(T, 63)` canonical local axis-angle of the 21 joints, radians.
    pub poses: Vec<f32>,
    /// `(T, 3)` canonical root orientation (axis-angle), metadata beside the 63-D.
    pub root_orient: Vec<f32>,
    /// `(T, 3)` canonical root translation (metres), metadata beside the 63-D.
    pub trans: Vec<f32>,
}

/// One `dof` shard in `pairs.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DofShardInfo {
    /// Path relative to the store, `dof/shard-NNNNN.safetensors`.
    pub file: String,
    /// Rows (frames).
    pub frames: usize,
    /// File size in bytes.
    pub bytes: u64,
    /// SHA-256 of the file, lowercase hex.
    pub sha256: String,
}

/// What a store holds (returned by [`write_pairs`], also in `pairs.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairsSummary {
    /// Robot name.
    pub robot: String,
    /// Joint-state width.
    pub d_e: usize,
    /// All sequences.
    pub sequences: usize,
    /// All frames.
    pub frames: usize,
    /// The training side.
    pub train: Totals,
    /// The held-out side.
    pub heldout: Totals,
}

/// Contents of `pairs.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairsInfo {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The layout in one paragraph, for readers without this crate.
    pub layout: String,
    /// Robot name.
    pub robot: String,
    /// Joint names in input order (`d_e` of them).
    pub joint_names: Vec<String>,
    /// Joint-state width.
    pub d_e: usize,
    /// Canonical joints the robot cannot express (from [`lacking_joints`] at write time; edit to
    /// regroup the evaluation).
    pub lacking_joints: Vec<String>,
    /// The `dof` shards, one per corpus shard, in order.
    pub dof_shards: Vec<DofShardInfo>,
    /// Counts.
    pub summary: PairsSummary,
}

/// Checks the joint names: at least one, none empty, no duplicates.
fn check_joint_names(names: &[String]) -> Result<()> {
    let bad = |reason: String| Err(AdapterError::BadJointNames { reason });
    if names.is_empty() {
        return bad("no joints".into());
    }
    if let Some(i) = names.iter().position(|n| n.trim().is_empty()) {
        return bad(format!("joint {i} has an empty name"));
    }
    let mut sorted: Vec<&String> = names.iter().collect();
    sorted.sort();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return bad(format!("{:?} appears twice", w[0]));
    }
    Ok(())
}

/// Checks what the corpus does not: the joint-state array against the pose count.
fn check_sequence(s: &PairSequence, d_e: usize) -> Result<()> {
    let bad = |reason: String| Err(AdapterError::BadSequence { id: s.id.clone(), reason });
    if !s.poses.len().is_multiple_of(POSE_DIM) {
        return bad(format!("poses has {} floats, not a multiple of {POSE_DIM}", s.poses.len()));
    }
    let t = s.poses.len() / POSE_DIM;
    if s.dof.len() != t * d_e {
        return bad(format!("dof has {} floats, expected {t} frames x {d_e} joints = {}", s.dof.len(), t * d_e));
    }
    if let Some((i, v)) = s.dof.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return bad(format!("dof[{i}] = {v} is not finite"));
    }
    Ok(())
}

/// `dir` must end in a directory name (the store is built beside it as `<name>.partial`).
fn check_dir_name(dir: &Path) -> Result<()> {
    if dir.file_name().and_then(|n| n.to_str()).is_none() {
        return Err(AdapterError::BadInput { reason: format!("pairs directory {} must end in a directory name", dir.display()) });
    }
    Ok(())
}

/// An existing `dir` may be replaced only if it is an empty directory or a pair store.
fn check_replaceable(dir: &Path) -> Result<()> {
    let Ok(md) = fs::symlink_metadata(dir) else { return Ok(()) };
    if md.is_dir() && (dir.join(PAIRS_FILE).is_file() || fs::read_dir(dir).map_err(io_err(dir))?.next().is_none()) {
        return Ok(());
    }
    Err(AdapterError::RefuseOverwrite { path: dir.to_path_buf() })
}


fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `sequences` as a pair store at `dir` for `robot` with joint order `joint_names`,
/// atomically: everything goes to the sibling `<dir>.partial`, `pairs.json` last, then an
/// existing store at `dir` is swapped out by renames ([`PartialDir`]). Sequences may come in any order (they are
/// stored sorted by id). Refuses to replace a non-empty directory that is not a pair store.
pub fn write_pairs(dir: &Path, robot: &str, joint_names: &[impl AsRef<str>], sequences: Vec<PairSequence>) -> Result<PairsSummary> {
    let joint_names: Vec<String> = joint_names.iter().map(|n| n.as_ref().to_string()).collect();
    check_joint_names(&joint_names)?;
    let d_e = joint_names.len();
    for s in &sequences {
        check_sequence(s, d_e)?;
    }
    check_dir_name(dir)?;
    check_replaceable(dir)?;
    // A failed write leaves nothing behind (`build_dir` discards its partial folder).
    wbwam_atomic::build_dir(dir, |partial: &PartialDir| -> Result<PairsSummary> {
        let tmp = partial.path();
        fs::create_dir_all(tmp.join(DOF_DIR)).map_err(io_err(tmp.join(DOF_DIR)))?;

        // The 63-D side: a corpus, which validates, sorts, splits and shards the sequences.
        let mut dof_of: HashMap<String, Vec<f32>> = HashMap::with_capacity(sequences.len());
        let mut records = Vec::with_capacity(sequences.len());
        for s in sequences {
            if dof_of.insert(s.id.clone(), s.dof).is_some() {
                return Err(AdapterError::BadSequence { id: s.id, reason: "id given twice".into() });
            }
            records.push(SequenceRecord {
                id: s.id,
                source: s.source,
                file: s.file,
                capture: s.capture,
                texts: s.texts,
                weight: 1.0,
                motion: CanonicalMotion { fps: s.fps, poses: s.poses, root_orient: s.root_orient, trans: s.trans },
            });
        }
        let meta = CorpusMeta {
            sources: serde_json::Value::Null,
            rejections: serde_json::json!([]),
            build: serde_json::json!({ "pairs_for_robot": robot, "joint_names": &joint_names }),
        };
        let corpus_summary = write_corpus(&tmp.join(MOTION_DIR), records, meta)?;

        // The robot side: one dof shard per corpus shard, rows in the corpus's order.
        let corpus = Corpus::open(&tmp.join(MOTION_DIR))?;
        let mut dof_shards = Vec::with_capacity(corpus.info().shards.len());
        for (k, shard) in corpus.info().shards.iter().enumerate() {
            let mut bytes = Vec::with_capacity(shard.frames * d_e * 4);
            for e in corpus.sequences().iter().filter(|e| e.shard == k) {
                let dof = dof_of.get(&e.id).ok_or_else(|| AdapterError::BadSequence { id: e.id.clone(), reason: "not in the input".into() })?;
                debug_assert_eq!(dof.len(), e.frames * d_e, "checked against the poses above");
                bytes.extend(dof.iter().flat_map(|v| v.to_le_bytes()));
            }
            let file = format!("{DOF_DIR}/shard-{k:05}.safetensors");
            let path = tmp.join(&file);
            let st_err = |e: safetensors::SafeTensorError| AdapterError::Invalid { path: path.clone(), reason: e.to_string() };
            let view = TensorView::new(Dtype::F32, vec![shard.frames, d_e], &bytes).map_err(st_err)?;
            let st_meta = HashMap::from([("robot".to_string(), robot.to_string()), ("joint_names".to_string(), serde_json::to_string(&joint_names).expect("strings serialize"))]);
            let out = safetensors::serialize(vec![(DOF_TENSOR, view)], &Some(st_meta)).map_err(st_err)?;
            partial.write(&file, &out)?;
            dof_shards.push(DofShardInfo { file, frames: shard.frames, bytes: out.len() as u64, sha256: sha256_hex(&out) });
        }
        drop(corpus);

        let summary = PairsSummary {
            robot: robot.to_string(),
            d_e,
            sequences: corpus_summary.sequences,
            frames: corpus_summary.frames,
            train: corpus_summary.train,
            heldout: corpus_summary.heldout,
        };
        let info = PairsInfo {
            format_version: FORMAT_VERSION,
            layout: "motion/ is a wbwam corpus of the 63-D side (poses, root_orient, trans, index.jsonl, split by capture); \
                     dof/shard-NNNNN.safetensors holds tensor dof (N, d_e) float32 little-endian, row r = robot joint state \
                     (radians, joint_names order) of row r of motion/frames/shard-NNNNN.safetensors"
                .into(),
            robot: robot.to_string(),
            joint_names,
            d_e,
            lacking_joints: lacking_joints(robot),
            dof_shards,
            summary: summary.clone(),
        };
        let mut text = serde_json::to_vec_pretty(&info).expect("pairs info serializes");
        text.push(b'\n');
        partial.write(PAIRS_FILE, &text)?;
        Ok(summary)
    })
}

/// One frame of a store: frame `frame` of sequence `seq` (an index into [`PairSet::sequences`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameRef {
    /// Sequence index.
    pub seq: usize,
    /// Frame within the sequence.
    pub frame: usize,
}

/// The frames of a set of sequences, addressable by one flat index (for uniform sampling).
#[derive(Clone, Debug)]
pub struct FrameSet {
    /// Sequence indices, ascending.
    seqs: Vec<usize>,
    /// `starts[i]` = frames before `seqs[i]`; one extra entry holds the total.
    starts: Vec<usize>,
}

impl FrameSet {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.starts.last().copied().unwrap_or(0)
    }

    /// True when there is no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The sequences, ascending.
    pub fn sequences(&self) -> &[usize] {
        &self.seqs
    }

    /// Frame `k` of the set, `k < len()`.
    ///
    /// # Panics
    /// If `k` is out of range.
    pub fn get(&self, k: usize) -> FrameRef {
        assert!(k < self.len(), "frame {k} of {}", self.len());
        // The last start <= k.
        let i = self.starts.partition_point(|&s| s <= k) - 1;
        FrameRef { seq: self.seqs[i], frame: k - self.starts[i] }
    }

    /// At most `max` frames spread evenly over the set (all of them when it has no more).
    pub fn evenly(&self, max: usize) -> Vec<FrameRef> {
        let n = self.len();
        let take = n.min(max);
        (0..take).map(|i| self.get(i * n / take)).collect()
    }
}

/// An opened pair store: the corpus of the 63-D side (memory-mapped) and the joint states.
#[derive(Debug)]
pub struct PairSet {
    dir: PathBuf,
    info: PairsInfo,
    corpus: Corpus,
    /// Per dof shard, `(frames, d_e)`.
    dof: Vec<Vec<f32>>,
}

impl PairSet {
    /// Opens the store at `dir`; refuses another format version, a missing `pairs.json`, and
    /// shards inconsistent with `pairs.json` or with the corpus (size, SHA-256, shape).
    pub fn open(dir: &Path) -> Result<PairSet> {
        let path = dir.join(PAIRS_FILE);
        if !path.is_file() {
            return Err(AdapterError::NotPairs { path: dir.to_path_buf() });
        }
        let bytes = fs::read(&path).map_err(io_err(&path))?;
        let raw: serde_json::Value = serde_json::from_slice(&bytes).map_err(|source| AdapterError::Json { path: path.clone(), source })?;
        let found = raw.get("format_version").and_then(|v| v.as_u64());
        if found != Some(FORMAT_VERSION as u64) {
            return Err(AdapterError::UnsupportedVersion { path, found, expected: FORMAT_VERSION });
        }
        let info: PairsInfo = serde_json::from_value(raw).map_err(|source| AdapterError::Json { path: path.clone(), source })?;
        let invalid = |p: &Path, reason: String| AdapterError::Invalid { path: p.to_path_buf(), reason };
        if info.d_e != info.joint_names.len() {
            return Err(invalid(&path, format!("d_e {} but {} joint names", info.d_e, info.joint_names.len())));
        }
        let corpus = Corpus::open(&dir.join(MOTION_DIR))?;
        let shards = &corpus.info().shards;
        if shards.len() != info.dof_shards.len() {
            return Err(invalid(&path, format!("{} dof shards, the corpus has {} shards", info.dof_shards.len(), shards.len())));
        }
        let mut dof = Vec::with_capacity(shards.len());
        for (s, c) in info.dof_shards.iter().zip(shards) {
            let p = dir.join(&s.file);
            if s.frames != c.frames {
                return Err(invalid(&p, format!("{} frames, corpus shard {} has {}", s.frames, c.file, c.frames)));
            }
            let bytes = fs::read(&p).map_err(io_err(&p))?;
            if bytes.len() as u64 != s.bytes {
                return Err(invalid(&p, format!("{} bytes, pairs.json says {}", bytes.len(), s.bytes)));
            }
            let sha = sha256_hex(&bytes);
            if sha != s.sha256 {
                return Err(invalid(&p, format!("sha256 {sha}, pairs.json records {}", s.sha256)));
            }
            let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| invalid(&p, e.to_string()))?;
            let t = st.tensor(DOF_TENSOR).map_err(|_| invalid(&p, format!("no tensor {DOF_TENSOR:?}")))?;
            if t.dtype() != Dtype::F32 || t.shape() != [s.frames, info.d_e] {
                return Err(invalid(&p, format!("tensor dof is {:?} {:?}, expected F32 [{}, {}]", t.dtype(), t.shape(), s.frames, info.d_e)));
            }
            let mut v = vec![0.0f32; s.frames * info.d_e];
            read_f32_into(t.data(), &mut v);
            dof.push(v);
        }
        Ok(PairSet { dir: dir.to_path_buf(), info, corpus, dof })
    }

    /// The directory it was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Contents of `pairs.json`.
    pub fn info(&self) -> &PairsInfo {
        &self.info
    }

    /// The corpus of the 63-D side.
    pub fn corpus(&self) -> &Corpus {
        &self.corpus
    }

    /// Joint-state width.
    pub fn d_e(&self) -> usize {
        self.info.d_e
    }

    /// The index rows (sorted by id); sequence `i` everywhere means `sequences()[i]`.
    pub fn sequences(&self) -> &[SequenceEntry] {
        self.corpus.sequences()
    }

    /// `(T, d_e)` joint states of sequence `i`.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn dof(&self, i: usize) -> &[f32] {
        let e = &self.corpus.sequences()[i];
        let d = self.info.d_e;
        &self.dof[e.shard][e.offset * d..(e.offset + e.frames) * d]
    }

    /// `(T, 63)` poses of sequence `i`, radians.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn poses(&self, i: usize) -> &[f32] {
        self.corpus.poses(i)
    }

    /// The `d_e` joint angles of one frame.
    pub fn dof_frame(&self, r: FrameRef) -> &[f32] {
        let d = self.info.d_e;
        &self.dof(r.seq)[r.frame * d..(r.frame + 1) * d]
    }

    /// The 63 floats of one frame's pose.
    pub fn pose_frame(&self, r: FrameRef) -> &[f32] {
        &self.poses(r.seq)[r.frame * POSE_DIM..(r.frame + 1) * POSE_DIM]
    }

    /// The frames of one side of the split.
    pub fn frames(&self, split: Split) -> FrameSet {
        let seqs = self.corpus.split_indices(split);
        let mut starts = Vec::with_capacity(seqs.len() + 1);
        let mut total = 0;
        for &i in &seqs {
            starts.push(total);
            total += self.corpus.sequences()[i].frames;
        }
        starts.push(total);
        FrameSet { seqs, starts }
    }

    /// The frames of one side, or [`AdapterError::EmptySplit`] when it has none.
    pub fn nonempty_frames(&self, split: Split) -> Result<FrameSet> {
        let f = self.frames(split);
        if f.is_empty() {
            let (side, hint) = match split {
                Split::Train => ("train", "every capture hashed to the held-out side; add captures".to_string()),
                Split::Heldout => ("heldout", "about 10 % of captures are held out; a store with few captures may have none".to_string()),
            };
            return Err(AdapterError::EmptySplit { path: self.dir.clone(), side, hint });
        }
        Ok(f)
    }

    /// Sequence `i` copied out (what was written for it; `fps` is the corpus's 30).
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn sequence(&self, i: usize) -> PairSequence {
        let r = self.corpus.record(i);
        PairSequence {
            id: r.id,
            source: r.source,
            file: r.file,
            capture: r.capture,
            texts: r.texts,
            fps: r.motion.fps,
            dof: self.dof(i).to_vec(),
            poses: r.motion.poses,
            root_orient: r.motion.root_orient,
            trans: r.motion.trans,
        }
    }
}
