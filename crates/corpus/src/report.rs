//! The corpus stats table (like the paper's Table A1: sequences per source), with frames, hours and
//! rejections by reason.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::split::Split;
use crate::store::Corpus;

/// One row of the table.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SourceRow {
    /// Input files.
    pub files: u64,
    /// Kept sequences.
    pub sequences: usize,
    /// Kept frames (30 fps).
    pub frames: usize,
    /// Kept hours.
    pub hours: f64,
    /// Held-out sequences.
    pub heldout_sequences: usize,
    /// Rejections by reason.
    pub rejections: BTreeMap<String, usize>,
}

/// The whole table.
#[derive(Clone, Debug, Serialize)]
pub struct StatsTable {
    /// Per source name.
    pub sources: BTreeMap<String, SourceRow>,
    /// All sources.
    pub total: SourceRow,
    /// Every rejection: source, file, reason and value, as the build recorded it.
    pub rejections: serde_json::Value,
}

impl StatsTable {
    /// Compute the table from an opened corpus.
    pub fn of(corpus: &Corpus) -> StatsTable {
        let mut sources: BTreeMap<String, SourceRow> = BTreeMap::new();
        let info = corpus.info();
        if let Some(obj) = info.sources.as_object() {
            for (name, v) in obj {
                sources.entry(name.clone()).or_default().files = v.get("files").and_then(|f| f.as_u64()).unwrap_or(0);
            }
        }
        for s in corpus.sequences() {
            let row = sources.entry(s.source.clone()).or_default();
            row.sequences += 1;
            row.frames += s.frames;
            row.hours += s.seconds / 3600.0;
            if s.split == Split::Heldout {
                row.heldout_sequences += 1;
            }
        }
        for r in info.rejections.as_array().into_iter().flatten() {
            let source = r.get("source").and_then(|v| v.as_str()).unwrap_or("?").to_string();
            let reason = r.get("reason").and_then(|v| v.as_str()).unwrap_or("?").to_string();
            *sources.entry(source).or_default().rejections.entry(reason).or_default() += 1;
        }
        let mut total = SourceRow::default();
        for row in sources.values() {
            total.files += row.files;
            total.sequences += row.sequences;
            total.frames += row.frames;
            total.hours += row.hours;
            total.heldout_sequences += row.heldout_sequences;
            for (k, v) in &row.rejections {
                *total.rejections.entry(k.clone()).or_default() += v;
            }
        }
        StatsTable { sources, total, rejections: info.rejections.clone() }
    }

    /// A plain-text table.
    pub fn render(&self) -> String {
        let mut s = format!(
            "{:<22} {:>6} {:>9} {:>10} {:>7} {:>8}  rejections\n",
            "source", "files", "sequences", "frames", "hours", "heldout"
        );
        let line = |name: &str, r: &SourceRow| {
            let rej: Vec<String> = r.rejections.iter().map(|(k, v)| format!("{k} {v}")).collect();
            format!(
                "{:<22} {:>6} {:>9} {:>10} {:>7.3} {:>8}  {}\n",
                name,
                r.files,
                r.sequences,
                r.frames,
                r.hours,
                r.heldout_sequences,
                if rej.is_empty() { "-".to_string() } else { rej.join(", ") }
            )
        };
        for (name, r) in &self.sources {
            s.push_str(&line(name, r));
        }
        s.push_str(&line("TOTAL", &self.total));
        s
    }
}

/// `wbwam corpus inspect`: format, shards, split, nested subsets and the first sequences.
pub fn overview(c: &Corpus, dir: &std::path::Path) -> String {
    use std::fmt::Write as _;
    let info = c.info();
    let mut s = format!("corpus {} (format {}, {} fps, {}-D)\n", dir.display(), info.format_version, info.fps, info.pose_dim);
    let _ = writeln!(s, "  {} sequences, {} frames, {:.3} h in {} shards", info.sequences, info.frames, info.hours, info.shards.len());
    let train = c.split_indices(Split::Train).len();
    let _ = writeln!(s, "  split: {train} train, {} held out (by capture hash)", info.sequences - train);
    for p in [25, 50, 100] {
        let idx = c.subset(p);
        let hours: f64 = idx.iter().map(|&i| c.sequences()[i].seconds / 3600.0).sum();
        let _ = writeln!(s, "  subset {p:>3}%: {} sequences, {hours:.3} h", idx.len());
    }
    s += "  first sequences:\n";
    for e in c.sequences().iter().take(5) {
        let _ = writeln!(s, "    {:<40} {:>6} frames  {:?}  {}", e.id, e.frames, e.split, e.texts.first().map(String::as_str).unwrap_or("-"));
    }
    s
}
