//! Pairs made by retargeting a corpus's human sequences onto a robot: for every frame, the robot
//! joint state the IK found and the canonical 63-D it was found from.

use rayon::prelude::*;
use wbwam_corpus::store::Corpus;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::retarget::{human_from_canonical, RetargetOptions, RetargetReport, Retargeter};

use crate::pairs::PairSequence;

/// One retargeted corpus sequence's outcome.
pub struct Made {
    /// The pair sequence, or why the sequence could not be retargeted.
    pub pairs: Result<PairSequence, String>,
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
                Err(e) => Made { pairs: Err(format!("{}: {e}", record.id)), report: None },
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
