//! Layout and drawing of filmstrips.
//!
//! Picture layout, top to bottom: the caption band ([`CAPTION_HEIGHT_PX`], only with a non-blank
//! caption), then one row per track: `panel_px` of panels plus [`LABEL_HEIGHT_PX`] of frame labels.
//! Left to right: the title column ([`TITLE_WIDTH_PX`]), then `columns` panels of `panel_px`
//! (`2 * panel_px` for [`View::Both`]). All sizes in pixels.

use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::font;
use crate::{
    shade, FilmstripOptions, Track, View, VizError, CAPTION_HEIGHT_PX, HIGHLIGHT_RGB, LABEL_HEIGHT_PX, MAX_PIXELS,
    MAX_SIDE_PX, TITLE_WIDTH_PX,
};

type P3 = [f64; 3];

const BORDER_RGB: [u8; 3] = [210, 210, 210];
const DIVIDER_RGB: [u8; 3] = [232, 232, 232];
const GROUND_RGB: [u8; 3] = [165, 165, 165];
const TEXT_RGB: [u8; 3] = [35, 35, 35];
const LABEL_RGB: [u8; 3] = [100, 100, 100];
const VIEW_NAME_RGB: [u8; 3] = [160, 160, 160];

/// One orthographic camera; a panel shows one or two of them.
#[derive(Clone, Copy, Debug)]
enum Camera {
    /// At +Z looking along -Z.
    Front,
    /// At -X looking along +X.
    Side,
}

impl Camera {
    /// (screen-right coordinate, nearness to the camera) of a world point; screen up is always +Y.
    fn project(self, p: &P3) -> (f64, f64) {
        match self {
            Camera::Front => (p[0], p[2]),
            Camera::Side => (p[2], -p[0]),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Camera::Front => "front",
            Camera::Side => "side",
        }
    }
}

fn cameras(view: View) -> &'static [Camera] {
    match view {
        View::Front => &[Camera::Front],
        View::Side => &[Camera::Side],
        View::Both => &[Camera::Front, Camera::Side],
    }
}

fn has_caption(opts: &FilmstripOptions) -> bool {
    !opts.caption.trim().is_empty()
}

/// The frames shown in the columns of a track of `n_frames`: `columns` indices evenly spaced from
/// the first frame to the last (rounded to the nearest frame), with repeats removed, so a track
/// shorter than `columns` shows each of its frames once and leaves the remaining panels empty.
/// One column shows the first frame.
pub fn frame_indices(n_frames: usize, columns: usize) -> Vec<usize> {
    if n_frames == 0 || columns == 0 {
        return Vec::new();
    }
    if columns == 1 {
        return vec![0];
    }
    let (last, steps) = ((n_frames - 1) as u128, (columns - 1) as u128);
    let mut out: Vec<usize> = (0..columns as u128).map(|k| ((2 * k * last + steps) / (2 * steps)) as usize).collect();
    out.dedup();
    out
}

/// Width and height in pixels of the filmstrip [`render_filmstrip`] draws for `n_tracks` tracks
/// (see the module layout), or why it cannot be drawn.
pub fn filmstrip_size(n_tracks: usize, opts: &FilmstripOptions) -> Result<(u32, u32), VizError> {
    if opts.columns == 0 {
        return Err(VizError::InvalidOptions("columns must be at least 1"));
    }
    if opts.panel_px == 0 {
        return Err(VizError::InvalidOptions("panel_px must be at least 1"));
    }
    let panel_w = opts.panel_px as u64 * cameras(opts.view).len() as u64;
    let width = (opts.columns as u64).saturating_mul(panel_w).saturating_add(TITLE_WIDTH_PX as u64);
    let caption = if has_caption(opts) { CAPTION_HEIGHT_PX as u64 } else { 0 };
    let height =
        (n_tracks as u64).saturating_mul(opts.panel_px as u64 + LABEL_HEIGHT_PX as u64).saturating_add(caption);
    if width > MAX_SIDE_PX || height > MAX_SIDE_PX || width * height > MAX_PIXELS {
        return Err(VizError::TooLarge { width, height });
    }
    Ok((width as u32, height as u32))
}

/// Render `tracks` as a filmstrip: one row per track, one column per sampled frame (see
/// [`frame_indices`]), orthographic, each row fitted to its own bounding box and each panel centred
/// on the root's horizontal position. See the crate documentation for the conventions.
///
/// Errors: no tracks, a track without frames, zero columns or panel size, or a picture larger
/// than [`MAX_SIDE_PX`] / [`MAX_PIXELS`]. Non-finite coordinates are skipped, never an error.
pub fn render_filmstrip(tracks: &[Track], opts: &FilmstripOptions) -> Result<Pixmap, VizError> {
    if tracks.is_empty() {
        return Err(VizError::NoTracks);
    }
    if let Some((index, t)) = tracks.iter().enumerate().find(|(_, t)| t.frames.is_empty()) {
        return Err(VizError::EmptyTrack { index, title: t.title.clone() });
    }
    let (width, height) = filmstrip_size(tracks.len(), opts)?;
    let mut pixmap =
        Pixmap::new(width, height).ok_or(VizError::TooLarge { width: width as u64, height: height as u64 })?;
    pixmap.fill(Color::WHITE);

    let mut y = 0;
    if has_caption(opts) {
        let caption = opts.caption.trim();
        // Large text when it fits the picture's width, else small (and clipped if still too long).
        let scale = if font::text_width(caption, 2) + 12 <= width { 2 } else { 1 };
        let text_y = (CAPTION_HEIGHT_PX - font::HEIGHT * scale) / 2;
        font::draw_text(&mut pixmap, caption, 6.0, text_y as f32, scale, TEXT_RGB);
        y += CAPTION_HEIGHT_PX;
    }
    for track in tracks {
        draw_row(&mut pixmap, track, opts, y);
        y += opts.panel_px + LABEL_HEIGHT_PX;
    }
    Ok(pixmap)
}

/// How a track's coordinates map into its panels: screen = centre + (u - u_root) * scale
/// horizontally, top + offset + (y_max - y) * scale vertically (pixels per track unit).
struct Fit {
    scale: f64,
    y_max: f64,
    y_min: f64,
    /// Pixels from the panel top to `y_max`.
    top: f64,
}

fn finite(p: &P3) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Index of the joint panels are centred on: the first root, else joint 0.
fn root_index(parents: &[i32]) -> usize {
    parents.iter().position(|&p| p < 0).unwrap_or(0)
}

/// Screen-right coordinate the panel is centred on: the root's, or the mean of the finite joints'
/// when the root is not finite. None when the frame has no finite joint.
fn centre_u(frame: &[P3], root: usize, cam: Camera) -> Option<f64> {
    if let Some(p) = frame.get(root).filter(|p| finite(p)) {
        return Some(cam.project(p).0);
    }
    let us: Vec<f64> = frame.iter().filter(|p| finite(p)).map(|p| cam.project(p).0).collect();
    (!us.is_empty()).then(|| us.iter().sum::<f64>() / us.len() as f64).filter(|u| u.is_finite())
}

/// Empty space kept inside each panel edge, in pixels, so joint dots and line caps stay inside.
fn margin(panel_px: u32) -> f64 {
    (panel_px as f64 / 16.0).max(4.0)
}

/// Bone stroke width in pixels: 2 px for the default 160 px panels, thinner for tiny panels.
fn bone_width(panel_px: u32) -> f32 {
    (panel_px as f32 / 80.0).clamp(1.0, 3.0)
}

/// Fit the track's bounding box over all plotted frames and cameras, root-centred horizontally,
/// into a `panel_px` square. None when no plotted frame has a finite joint.
fn fit(track: &Track, indices: &[usize], cams: &[Camera], panel_px: u32) -> Option<Fit> {
    let root = root_index(&track.parents);
    let (mut half_u, mut y_min, mut y_max, mut any) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY, false);
    for frame in indices.iter().filter_map(|&i| track.frames.get(i)) {
        for &cam in cams {
            let Some(c) = centre_u(frame, root, cam) else { continue };
            for p in frame.iter().filter(|p| finite(p)) {
                half_u = half_u.max((cam.project(p).0 - c).abs());
                y_min = y_min.min(p[1]);
                y_max = y_max.max(p[1]);
                any = true;
            }
        }
    }
    if !any {
        return None;
    }
    let avail = (panel_px as f64 - 2.0 * margin(panel_px)).max(1.0);
    let y_range = y_max - y_min;
    // A zero extent puts no limit on the scale; overflowing extents give scale 0 (a dot).
    let sx = if half_u > 0.0 { avail / (2.0 * half_u) } else { f64::INFINITY };
    let sy = if y_range > 0.0 { avail / y_range } else { f64::INFINITY };
    let mut scale = sx.min(sy);
    if !scale.is_finite() {
        scale = 1.0; // a single point: any scale will do
    }
    let used = y_range * scale;
    let used = if used.is_finite() { used } else { 0.0 };
    Some(Fit { scale, y_max, y_min, top: margin(panel_px) + (avail - used) / 2.0 })
}

fn paint(rgb: [u8; 3], anti_alias: bool) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(rgb[0], rgb[1], rgb[2], 255);
    p.anti_alias = anti_alias;
    p
}

pub(crate) fn line(pixmap: &mut Pixmap, a: (f32, f32), b: (f32, f32), width: f32, rgb: [u8; 3], round: bool) {
    let mut pb = PathBuilder::new();
    pb.move_to(a.0, a.1);
    pb.line_to(b.0, b.1);
    if let Some(path) = pb.finish() {
        let stroke =
            Stroke { width, line_cap: if round { LineCap::Round } else { LineCap::Butt }, ..Stroke::default() };
        pixmap.stroke_path(&path, &paint(rgb, true), &stroke, Transform::identity(), None);
    }
}

fn dot(pixmap: &mut Pixmap, c: (f32, f32), r: f32, rgb: [u8; 3]) {
    if let Some(path) = PathBuilder::from_circle(c.0, c.1, r) {
        pixmap.fill_path(&path, &paint(rgb, true), FillRule::Winding, Transform::identity(), None);
    }
}

/// 1 px outline of a rectangle, on pixel centres so it stays crisp.
pub(crate) fn outline(pixmap: &mut Pixmap, x: f32, y: f32, w: f32, h: f32, rgb: [u8; 3]) {
    if let Some(r) = Rect::from_xywh(x + 0.5, y + 0.5, w - 1.0, h - 1.0) {
        let path = PathBuilder::from_rect(r);
        pixmap.stroke_path(
            &path,
            &paint(rgb, false),
            &Stroke { width: 1.0, ..Stroke::default() },
            Transform::identity(),
            None,
        );
    }
}

fn draw_row(pixmap: &mut Pixmap, track: &Track, opts: &FilmstripOptions, row_y: u32) {
    let cams = cameras(opts.view);
    let panel = opts.panel_px;
    let panel_w = panel * cams.len() as u32;
    draw_title(pixmap, &track.title, shade(track.color, 0.3), row_y as f32, panel);

    let indices = frame_indices(track.frames.len(), opts.columns);
    let fit = fit(track, &indices, cams, panel);
    for col in 0..opts.columns {
        let x0 = TITLE_WIDTH_PX + col as u32 * panel_w;
        outline(pixmap, x0 as f32, row_y as f32, panel_w as f32, panel as f32, BORDER_RGB);
        if cams.len() > 1 {
            for k in 1..cams.len() as u32 {
                let x = (x0 + k * panel) as f32 + 0.5;
                line(pixmap, (x, row_y as f32 + 1.0), (x, (row_y + panel) as f32 - 1.0), 1.0, DIVIDER_RGB, false);
            }
            for (k, cam) in cams.iter().enumerate() {
                let x = (x0 + k as u32 * panel) as f32 + 4.0;
                font::draw_text(pixmap, cam.name(), x, row_y as f32 + 4.0, 1, VIEW_NAME_RGB);
            }
        }
        let Some(&frame_index) = indices.get(col) else { continue };
        let label = format!("t={frame_index}");
        let label_x = x0 as f32 + (panel_w as f32 - font::text_width(&label, 1) as f32) / 2.0;
        let label_y = (row_y + panel) as f32 + ((LABEL_HEIGHT_PX - font::HEIGHT) / 2) as f32;
        font::draw_text(pixmap, &label, label_x.max(x0 as f32), label_y, 1, LABEL_RGB);
        let (Some(fit), Some(frame)) = (fit.as_ref(), track.frames.get(frame_index)) else { continue };
        for (k, &cam) in cams.iter().enumerate() {
            let px0 = (x0 + k as u32 * panel) as f64;
            draw_skeleton(pixmap, track, frame, cam, fit, px0, row_y as f64, panel);
        }
    }
}

/// The title, wrapped, vertically centred on the row's panels: large text when it fits, else
/// small text, with lines that still do not fit dropped.
fn draw_title(pixmap: &mut Pixmap, title: &str, rgb: [u8; 3], row_y: f32, panel: u32) {
    let avail_h = panel.saturating_sub(8);
    for scale in [2, 1] {
        let line_h = (font::HEIGHT + 3) * scale;
        let max_chars = ((TITLE_WIDTH_PX - 12) / (font::ADVANCE * scale)) as usize;
        let mut lines = font::wrap(title, max_chars);
        let fits = (avail_h / line_h) as usize;
        if scale == 2 && lines.len() > fits {
            continue;
        }
        lines.truncate(fits.max(1));
        let block_h = lines.len() as u32 * line_h - 3 * scale;
        let y0 = row_y + (panel as f32 - block_h as f32) / 2.0;
        for (i, l) in lines.iter().enumerate() {
            font::draw_text(pixmap, l, 6.0, (y0 + (i as u32 * line_h) as f32).max(row_y), scale, rgb);
        }
        return;
    }
}

/// One skeleton in the `panel` x `panel` square at (`px0`, `py0`): ground line, bones far to near,
/// joint dots, highlighted joints on top.
#[allow(clippy::too_many_arguments)]
fn draw_skeleton(
    pixmap: &mut Pixmap,
    track: &Track,
    frame: &[P3],
    cam: Camera,
    fit: &Fit,
    px0: f64,
    py0: f64,
    panel: u32,
) {
    let Some(c) = centre_u(frame, root_index(&track.parents), cam) else { return };
    let centre_x = px0 + panel as f64 / 2.0;
    let to_screen = |p: &P3| -> Option<(f32, f32)> {
        if !finite(p) {
            return None;
        }
        let x = centre_x + (cam.project(p).0 - c) * fit.scale;
        let y = py0 + fit.top + (fit.y_max - p[1]) * fit.scale;
        (x.is_finite() && y.is_finite()).then_some((x as f32, y as f32))
    };
    let screen: Vec<Option<(f32, f32)>> = frame.iter().map(to_screen).collect();

    // Ground at the lowest Y of the track's plotted frames, across the panel.
    let ground = py0 + fit.top + (fit.y_max - fit.y_min) * fit.scale;
    if ground.is_finite() {
        let gy = ground.round() as f32 + 0.5;
        line(pixmap, (px0 as f32 + 2.0, gy), ((px0 + panel as f64) as f32 - 2.0, gy), 1.0, GROUND_RGB, false);
    }

    let width = bone_width(panel);
    let mut bones: Vec<(f64, usize, usize)> = Vec::new();
    for (j, &parent) in track.parents.iter().enumerate() {
        let Ok(p) = usize::try_from(parent) else { continue };
        if p == j || screen.get(j).copied().flatten().is_none() || screen.get(p).copied().flatten().is_none() {
            continue;
        }
        let near = (cam.project(&frame[j]).1 + cam.project(&frame[p]).1) / 2.0;
        bones.push((near, p, j));
    }
    // Far bones first so the near limbs are drawn over them.
    bones.sort_by(|a, b| a.0.total_cmp(&b.0));
    for &(_, p, j) in &bones {
        let rgb = track.bone_colors.get(j).copied().unwrap_or(track.color);
        if let (Some(a), Some(b)) = (screen[p], screen[j]) {
            line(pixmap, a, b, width, rgb, true);
        }
    }
    let joint_rgb = shade(track.color, 0.45);
    for s in screen.iter().flatten() {
        dot(pixmap, *s, width, joint_rgb);
    }
    for (j, s) in screen.iter().enumerate() {
        if let (Some(s), Some(true)) = (s, track.highlight.get(j)) {
            dot(pixmap, *s, width * 1.5, HIGHLIGHT_RGB);
        }
    }
}
