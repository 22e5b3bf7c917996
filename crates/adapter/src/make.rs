//! Pairs made by retargeting a corpus's human sequences onto a robot: for every frame, the robot
//! joint state the IK found and the canonical 63-D it was found from.

use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use wbwam_corpus::store::Corpus;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::retarget::{human_from_canonical, RetargetError, RetargetOptions, RetargetReport, Retargeter};

use crate::pairs::{write_pairs, PairSequence, PairsSummary};

/// A corpus sequence the retargeter refused.
#[derive(Debug, thiserror::Error)]
#[error("{id}: {source}")]
pub struct Unretargetable {
    /// The sequence id.
    pub id: String,
    /// What the retargeter said.
    pub source: RetargetError,
}

/// One retargeted corpus sequence's outcome.
pub struct Made {
    /// The pair sequence, or why the sequence could not be retargeted.
    pub pairs: Result<PairSequence, Unretargetable>,
    /// Retargeting quality, when it ran.
    pub report: Option<RetargetReport>,
}

/// Retargets every sequence of `corpus` whose source is not in `exclude` onto `spec`'s robot with
/// its SMPL-X IK configuration, in parallel; `progress` is called once per finished sequence.
pub fn pairs_from_corpus(
    corpus: &Corpus,
    spec: &RobotSpec,
    options: RetargetOptions,
    exclude: &[String],
    progress: &(dyn Fn() + Sync),
) -> Vec<Made> {
    let chosen: Vec<usize> = (0..corpus.sequences().len()).filter(|&i| !exclude.contains(&corpus.sequences()[i].source)).collect();
    chosen
        .par_iter()
        .map(|&i| {
            let record = corpus.record(i);
            let human = human_from_canonical(&record.motion);
            let out = Retargeter::new(spec, &spec.smplx_config, options).run(&human);
            progress();
            match out {
                Err(source) => Made { pairs: Err(Unretargetable { id: record.id, source }), report: None },
                Ok(done) => {
                    let dof = done.states.iter().flat_map(|s| s.q.iter().map(|&q| q as f32)).collect();
                    let m = record.motion;
                    Made {
                        pairs: Ok(PairSequence {
                            id: record.id,
                            source: record.source,
                            file: record.file,
                            capture: record.capture,
                            texts: record.texts,
                            fps: m.fps,
                            dof,
                            poses: m.poses,
                            root_orient: m.root_orient,
                            trans: m.trans,
                        }),
                        report: Some(done.report),
                    }
                }
            }
        })
        .collect()
}

/// Retargeting quality over the sequences that made pairs.
#[derive(Clone, Copy, Debug)]
pub struct MadeQuality {
    /// Frames retargeted.
    pub frames: usize,
    /// Mean body position error, frame-weighted, cm.
    pub mean_position_error_cm: f64,
    /// Joint-limit violations.
    pub limit_violations: usize,
    /// Frames whose root was raised off the ground.
    pub lifted_frames: usize,
    /// Lowest sole height over all frames, m.
    pub min_sole_height_m: f64,
}

impl MadeQuality {
    /// The figures in one line, for reports.
    pub fn summary(&self) -> String {
        format!(
            "body position error {:.1} cm (frame-weighted); limit violations {}; lowest sole {:.3} m; {} frames lifted off the ground",
            self.mean_position_error_cm, self.limit_violations, self.min_sole_height_m, self.lifted_frames
        )
    }
}

/// Splits [`pairs_from_corpus`]'s outcomes into the pair sequences (to store), their quality, and
/// the sequences that could not be retargeted.
pub fn collect(made: Vec<Made>) -> (Vec<PairSequence>, MadeQuality, Vec<Unretargetable>) {
    let mut q = MadeQuality { frames: 0, mean_position_error_cm: 0.0, limit_violations: 0, lifted_frames: 0, min_sole_height_m: f64::INFINITY };
    let (mut sequences, mut skipped) = (Vec::new(), Vec::new());
    for m in made {
        match m.pairs {
            Ok(p) => {
                if let Some(r) = &m.report {
                    q.frames += r.frames;
                    q.mean_position_error_cm += r.mean_position_error_cm * r.frames as f64;
                    q.limit_violations += r.limit_violations;
                    q.lifted_frames += r.lifted_frames;
                    q.min_sole_height_m = q.min_sole_height_m.min(r.min_sole_height_m);
                }
                sequences.push(p);
            }
            Err(e) => skipped.push(e),
        }
    }
    q.mean_position_error_cm /= q.frames.max(1) as f64;
    (sequences, q, skipped)
}

/// What [`make_pair_store`] did.
pub struct MadeStore {
    /// Sequences retargeted (stored or skipped).
    pub sequences: usize,
    /// Retargeting quality over the stored sequences.
    pub quality: MadeQuality,
    /// The sequences the retargeter refused (reported, not stored).
    pub skipped: Vec<Unretargetable>,
    /// The written store.
    pub store: PairsSummary,
    /// Seconds spent retargeting.
    pub seconds: f64,
}

impl MadeStore {
    /// Speed, quality and the store, for a terminal.
    pub fn summary(&self, robot: &str, out: &Path) -> String {
        let (q, threads) = (&self.quality, rayon::current_num_threads());
        let fps = q.frames as f64 / self.seconds;
        format!(
            "{} sequences, {} frames retargeted onto {robot} in {:.1} s ({fps:.0} frames/s on {threads} threads) -> {}\n  {}\n  {:?}",
            self.sequences,
            q.frames,
            self.seconds,
            out.display(),
            q.summary(),
            self.store
        )
    }
}

/// [`pairs_from_corpus`], then the pair store of what it made written at `out`.
pub fn make_pair_store(corpus: &Corpus, spec: &RobotSpec, options: RetargetOptions, exclude: &[String], out: &Path, progress: &(dyn Fn() + Sync)) -> crate::Result<MadeStore> {
    let start = Instant::now();
    let made = pairs_from_corpus(corpus, spec, options, exclude, progress);
    let (seconds, count) = (start.elapsed().as_secs_f64(), made.len());
    let (sequences, quality, skipped) = collect(made);
    let store = write_pairs(out, &spec.name, &spec.model.joint_names(), sequences)?;
    Ok(MadeStore { sequences: count, quality, skipped, store, seconds })
}
