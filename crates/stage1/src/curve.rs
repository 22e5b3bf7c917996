//! The learning curve of a run: its `metrics.jsonl` (see [`crate::train`]) drawn as a PNG.

use std::path::Path;

use wbwam_viz::curves::{render_curves, Panel, Series};

use crate::{io_err, Result};

/// Plots `metrics`: training loss (mean per 1 % of the steps) with the held-out loss, and the
/// periodic held-out MPJRE at H32 of the model beside Static; writes the PNG `png` atomically.
pub fn write_learning_curve(metrics: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(metrics).map_err(io_err(metrics))?;
    let rows: Vec<serde_json::Value> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    let get = |r: &serde_json::Value, k: &str| r[k].as_f64();
    let train: Vec<(f64, f64)> = rows.iter().filter_map(|r| Some((get(r, "step")?, get(r, "loss")?))).collect();
    let bucket = (train.len() / 100).max(1);
    let smoothed: Vec<(f64, f64)> = train.chunks(bucket).map(|c| (c[c.len() - 1].0, c.iter().map(|p| p.1).sum::<f64>() / c.len() as f64)).collect();
    let series = |k: &str| -> Vec<(f64, f64)> { rows.iter().filter_map(|r| Some((get(r, "step")?, get(r, k)?))).collect() };
    let panels = [
        Panel {
            title: "flow-matching loss".into(),
            x_label: "step".into(),
            series: vec![
                Series { name: "train".into(), rgb: [31, 119, 180], points: smoothed },
                Series { name: "held-out".into(), rgb: [214, 39, 40], points: series("heldout_loss") },
            ],
        },
        Panel {
            title: "held-out MPJRE H32 (deg)".into(),
            x_label: "step".into(),
            series: vec![
                Series { name: "model, 4 steps".into(), rgb: [31, 119, 180], points: series("mpjre_h32/Motion Expert (4 steps)") },
                Series { name: "Static".into(), rgb: [120, 120, 120], points: series("mpjre_h32/Static") },
            ],
        },
    ];
    wbwam_viz::save_png(&render_curves(&panels)?, png)?;
    Ok(())
}
