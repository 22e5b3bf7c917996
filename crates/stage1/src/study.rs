//! The scaling study: one preset trained on nested subsets of the training hours (same steps),
//! each evaluated on the same held-out windows, as in the paper's scaling study.

use serde::Serialize;
use wbwam_corpus::store::Corpus;

use crate::checkpoint;
use crate::config::Stage1Config;
use crate::eval::{evaluate, EvalOptions, EvalReport};
use crate::batch::TextTable;
use crate::train::{pretrain, Event};
use crate::Result;

/// One row of the study.
#[derive(Clone, Debug, Serialize)]
pub struct StudyRow {
    /// Subset percent.
    pub percent: u32,
    /// Training hours in the subset.
    pub hours: f64,
    /// Wall-clock seconds of training.
    pub train_seconds: f64,
    /// The evaluation.
    pub eval: EvalReport,
}

/// Trains `base` once per subset percent (output under `base.train.out/subset-P`) and evaluates.
pub fn scaling_study(base: &Stage1Config, corpus: &Corpus, percents: &[u32], eval: &EvalOptions, on_event: &mut dyn FnMut(u32, Event<'_>)) -> Result<Vec<StudyRow>> {
    let mut rows = vec![];
    let text = TextTable::open(corpus, &base.data.encoder, false)?;
    for &p in percents {
        let mut c = base.clone();
        c.data.subset = p;
        c.train.out = base.train.out.join(format!("subset-{p:03}"));
        let summary = pretrain(&c, corpus, false, &mut |e| on_event(p, e))?;
        let ck = checkpoint::load(&summary.checkpoint)?;
        let report = evaluate(&ck.model, &ck.store, corpus, &text, &ck.normalizer, eval, &mut |_| {});
        let hours = corpus.info().subsets.iter().find(|s| s.percent == p).map_or(0.0, |s| s.hours);
        rows.push(StudyRow { percent: p, hours, train_seconds: summary.seconds, eval: report });
    }
    Ok(rows)
}

/// The study as a Markdown table: Static and the model at 4 steps, sampled from true noise and
/// from the noise's mean.
pub fn study_table(rows: &[StudyRow]) -> String {
    let mut s = String::from(
        "| subset | train hours | train s | Static H16 / H32 | model H16 / H32 (vs Static) | model, noise x0, H16 / H32 (vs Static) |\n|---|---|---|---|---|---|\n",
    );
    let cell = |m: Option<&crate::eval::MethodRow>| {
        m.map_or("-".to_string(), |m| format!("{:.2} / {:.2} ({:+.1} % / {:+.1} %)", m.h16, m.h32, m.reduction_h16, m.reduction_h32))
    };
    for r in rows {
        let st = r.eval.row("Static").map_or("-".to_string(), |m| format!("{:.2} / {:.2}", m.h16, m.h32));
        s += &format!(
            "| {} % | {:.3} | {:.0} | {} | {} | {} |\n",
            r.percent,
            r.hours,
            r.train_seconds,
            st,
            cell(r.eval.row("Motion Expert (4 steps)")),
            cell(r.eval.row("Motion Expert (4 steps, noise x0)"))
        );
    }
    s
}
