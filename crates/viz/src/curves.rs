//! Learning curves: line plots of metrics over training steps, side by side in panels.

use tiny_skia::{Color, Pixmap};

use crate::font::{draw_text, text_width};
use crate::render::{line, outline};
use crate::VizError;

/// One line of a panel.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// Line colour.
    pub rgb: [u8; 3],
    /// (x, y) points in drawing order; non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
}

/// One plot: a title and its series, on shared axes fitted to the data.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

const PANEL_W: u32 = 420;
const PANEL_H: u32 = 280;
const PAD_L: f32 = 56.0;
const PAD_R: f32 = 12.0;
const PAD_T: f32 = 28.0;
const PAD_B: f32 = 40.0;
const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [220, 220, 220];

fn bounds(p: &Panel) -> Option<(f64, f64, f64, f64)> {
    let pts = p.series.iter().flat_map(|s| s.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return None;
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    Some((x0, x1, y0 - pad, y1 + pad))
}

fn label(v: f64) -> String {
    if v.abs() >= 1000.0 {
        format!("{:.0}", v)
    } else if v.abs() >= 10.0 {
        format!("{:.1}", v)
    } else {
        format!("{:.3}", v)
    }
}

/// Draws the panels in one row on a white background.
pub fn render_curves(panels: &[Panel]) -> Result<Pixmap, VizError> {
    let w = PANEL_W * panels.len().max(1) as u32;
    let mut pm = Pixmap::new(w, PANEL_H).ok_or(VizError::TooLarge { width: w as u64, height: PANEL_H as u64 })?;
    pm.fill(Color::WHITE);
    for (i, p) in panels.iter().enumerate() {
        let ox = (i as u32 * PANEL_W) as f32;
        let (px, py, pw, ph) = (ox + PAD_L, PAD_T, PANEL_W as f32 - PAD_L - PAD_R, PANEL_H as f32 - PAD_T - PAD_B);
        draw_text(&mut pm, &p.title, ox + PAD_L, 8.0, 2, INK);
        outline(&mut pm, px, py, pw, ph, INK);
        let Some((x0, x1, y0, y1)) = bounds(p) else { continue };
        let to = |x: f64, y: f64| (px + ((x - x0) / (x1 - x0)) as f32 * pw, py + ph - ((y - y0) / (y1 - y0)) as f32 * ph);
        for k in 0..=4 {
            let f = k as f64 / 4.0;
            let (yv, xv) = (y0 + f * (y1 - y0), x0 + f * (x1 - x0));
            let (_, yy) = to(x0, yv);
            let (xx, _) = to(xv, y0);
            if k > 0 && k < 4 {
                line(&mut pm, (px + 1.0, yy), (px + pw - 1.0, yy), 1.0, GRID, false);
            }
            let yl = label(yv);
            draw_text(&mut pm, &yl, px - 4.0 - text_width(&yl, 1) as f32, yy - 3.0, 1, INK);
            let xl = label(xv);
            draw_text(&mut pm, &xl, xx - text_width(&xl, 1) as f32 / 2.0, py + ph + 4.0, 1, INK);
        }
        draw_text(&mut pm, &p.x_label, px + pw / 2.0 - text_width(&p.x_label, 1) as f32 / 2.0, py + ph + 16.0, 1, INK);
        for (k, s) in p.series.iter().enumerate() {
            let pts: Vec<(f32, f32)> = s.points.iter().filter(|(x, y)| x.is_finite() && y.is_finite()).map(|&(x, y)| to(x, y)).collect();
            for seg in pts.windows(2) {
                line(&mut pm, seg[0], seg[1], 1.5, s.rgb, true);
            }
            let ly = py + ph + 28.0;
            let lx = px + k as f32 * (pw / p.series.len().max(1) as f32);
            line(&mut pm, (lx, ly + 3.0), (lx + 12.0, ly + 3.0), 2.0, s.rgb, false);
            draw_text(&mut pm, &s.name, lx + 16.0, ly, 1, INK);
        }
    }
    Ok(pm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_lines_where_the_data_is() {
        let p = Panel {
            title: "loss".into(),
            x_label: "step".into(),
            series: vec![Series { name: "train".into(), rgb: [200, 0, 0], points: vec![(0.0, 1.0), (10.0, 0.0), (f64::NAN, 2.0)] }],
        };
        let pm = render_curves(&[p]).unwrap();
        assert_eq!((pm.width(), pm.height()), (PANEL_W, PANEL_H));
        // The line runs from the top-left to the bottom-right of the plot area: red pixels there.
        let red = |x: u32, y: u32| {
            let c = pm.pixel(x, y).unwrap();
            c.red() > 150 && c.green() < 100
        };
        let (px, py, pw, ph) = (PAD_L, PAD_T, PANEL_W as f32 - PAD_L - PAD_R, PANEL_H as f32 - PAD_T - PAD_B);
        let mid = (px + pw / 2.0, py + ph / 2.0);
        assert!((-2..=2).any(|d| red(mid.0 as u32, (mid.1 as i32 + d) as u32)), "no line through the middle");
        assert!(!red((px + pw * 0.9) as u32, (py + ph * 0.1) as u32), "ink where there is no data");
    }
}
