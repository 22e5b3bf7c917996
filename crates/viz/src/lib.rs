//! Pictures of motion: skeleton filmstrips, the commands' previews of files, corpora and retargets
//! ([`preview`]), image grids ([`grid`]) and learning curves ([`curves`]).
//!
//! A filmstrip is a grid of small panels: one row per [`Track`] (a skeleton over time), one column per
//! sampled frame. It is meant for eyeballing motion data (did the retarget put the arms where they
//! belong, does the walk walk, do two sources of different units agree in pose) without a 3-D
//! viewer, so every choice favours "readable at a glance" over fidelity:
//!
//! * orthographic projection (no perspective to confuse limb lengths),
//! * each row scaled to fit its own bounding box (so centimetres and meters look alike),
//! * the horizontal root translation removed per panel (a walking figure stays in its panel),
//! * left limbs in a lighter and right limbs in a darker tint (see [`canonical_track`]).
//!
//! Coordinates follow the canonical world of [`wbwam_motion::skeleton`]: Y up, the body faces +Z,
//! its left is +X. See [`View`] for how that lands on the screen.
//!
//! Text is drawn with a small built-in bitmap font (module `font`) to avoid a font dependency.

pub mod curves;
mod font;
pub mod grid;
pub mod preview;
mod render;

use std::path::{Path, PathBuf};

use tiny_skia::Pixmap;
use wbwam_motion::skeleton::{JOINT_NAMES, NUM_SKELETON_JOINTS, PARENTS, POSE_DIM};
use wbwam_motion::CanonicalMotion;

pub use render::{filmstrip_size, frame_indices, render_filmstrip};

/// Width in pixels of the column at the left of every row that holds the track's title.
pub const TITLE_WIDTH_PX: u32 = 136;
/// Height in pixels of the caption band at the top; present only when the caption is non-blank.
pub const CAPTION_HEIGHT_PX: u32 = 24;
/// Height in pixels of the band under each row's panels that holds the frame labels ("t=12").
pub const LABEL_HEIGHT_PX: u32 = 12;
/// Largest width or height, in pixels, that [`render_filmstrip`] will allocate.
pub const MAX_SIDE_PX: u64 = 32_768;
/// Largest pixel count (width x height) that [`render_filmstrip`] will allocate: 2^26 pixels is
/// 256 MiB of RGBA, already far beyond a useful filmstrip.
pub const MAX_PIXELS: u64 = 1 << 26;
/// Colour of the dot drawn on highlighted joints ([`Track::highlight`]): an orange that stands out
/// against the blues and greys that tracks are usually drawn in.
pub const HIGHLIGHT_RGB: [u8; 3] = [255, 140, 0];

/// One row of the filmstrip: a skeleton over time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Track {
    /// Drawn at the left of the row (wrapped to fit [`TITLE_WIDTH_PX`]).
    pub title: String,
    /// Parent index per joint, -1 for roots. Bones are drawn from each joint to its parent; the
    /// first root is the joint each panel is centred on. Out-of-range parents are ignored.
    pub parents: Vec<i32>,
    /// World joint positions per frame, any units, Y up (the scale is fitted per row). Frames may
    /// hold non-finite coordinates: such joints, and the bones touching them, are skipped.
    pub frames: Vec<Vec<[f64; 3]>>,
    /// Base colour of the bones (RGB).
    pub color: [u8; 3],
    /// Optional, may be empty: `highlight[j]` true draws joint j with a larger dot in
    /// [`HIGHLIGHT_RGB`] (e.g. the joints of a source rig that map to the canonical skeleton).
    pub highlight: Vec<bool>,
    /// Optional, may be empty: colour of the bone that ends at joint j (the bone from `parents[j]`
    /// to j). Joints beyond its length use [`Track::color`]. Lets left and right limbs differ.
    pub bone_colors: Vec<[u8; 3]>,
}

impl Track {
    /// A track with no highlights and all bones in `color`.
    pub fn new(title: impl Into<String>, parents: Vec<i32>, frames: Vec<Vec<[f64; 3]>>, color: [u8; 3]) -> Self {
        Track { title: title.into(), parents, frames, color, highlight: Vec::new(), bone_colors: Vec::new() }
    }
}

/// Which way the camera looks. All views are orthographic with world +Y up on the screen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum View {
    /// Camera in front of the canonical body (at +Z) looking along -Z: screen right is world +X.
    /// The body's left (+X) therefore appears on the right of the picture, as when a person faces
    /// you.
    #[default]
    Front,
    /// Camera at the body's right (at -X) looking along +X: screen right is world +Z, so the body
    /// faces right and walks forward to the right. The right limbs are nearest and drawn on top.
    Side,
    /// Each panel is twice as wide and split: front view on the left half, side view on the right
    /// half, both at the same scale.
    Both,
}

/// Layout of a filmstrip.
#[derive(Clone, Debug, PartialEq)]
pub struct FilmstripOptions {
    /// Number of sampled frames per row (default 8), evenly spaced over each track, first and last
    /// included; see [`frame_indices`].
    pub columns: usize,
    /// Side of a square panel in pixels (default 160); [`View::Both`] panels are `2 * panel_px`
    /// wide.
    pub panel_px: u32,
    /// Camera direction (default [`View::Front`]).
    pub view: View,
    /// Drawn at the top, e.g. "synthetic walk, 30 fps"; blank leaves out the caption band.
    pub caption: String,
}

impl Default for FilmstripOptions {
    fn default() -> Self {
        FilmstripOptions { columns: 8, panel_px: 160, view: View::Front, caption: String::new() }
    }
}

/// Why a filmstrip could not be rendered or saved.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// A BVH could not be mapped onto the canonical skeleton for its preview.
    #[error(transparent)]
    Rig(#[from] wbwam_motion::rig::RigError),
    /// The track list was empty.
    #[error("no tracks to draw")]
    NoTracks,
    /// A track had no frames.
    #[error("track {index} ({title:?}) has no frames")]
    EmptyTrack {
        /// Position of the track in the list.
        index: usize,
        /// Its title.
        title: String,
    },
    /// An image grid had no tiles, tiles of different sizes, or zero size.
    #[error("invalid image grid: {0}")]
    BadGrid(&'static str),
    /// Zero columns or a zero panel size.
    #[error("invalid filmstrip options: {0}")]
    InvalidOptions(&'static str),
    /// The picture would exceed [`MAX_SIDE_PX`] or [`MAX_PIXELS`].
    #[error("filmstrip of {width}x{height} pixels is too large (at most {MAX_SIDE_PX} a side, {MAX_PIXELS} pixels)")]
    TooLarge {
        /// Width in pixels that was asked for.
        width: u64,
        /// Height in pixels that was asked for.
        height: u64,
    },
    /// Writing the PNG failed.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The destination path.
        path: PathBuf,
        /// The underlying error (PNG encoding errors are wrapped as `io::ErrorKind::Other`).
        source: std::io::Error,
    },
}

/// Save `pixmap` as a PNG at `path`, atomically ([`wbwam_atomic::write`]): a reader never sees a
/// half-written picture.
pub fn save_png(pixmap: &Pixmap, path: &Path) -> Result<(), VizError> {
    let bytes = pixmap
        .encode_png()
        .map_err(|e| VizError::Io { path: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })?;
    // The error names the picture asked for, not the temporary file.
    wbwam_atomic::write(path, &bytes).map_err(|e| VizError::Io { path: path.to_path_buf(), source: e.source })
}

/// Mix `rgb` towards white by `t` in 0..=1 (0 = unchanged, 1 = white).
pub fn tint(rgb: [u8; 3], t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    rgb.map(|c| (c as f64 + (255.0 - c as f64) * t).round() as u8)
}

/// Mix `rgb` towards black by `t` in 0..=1 (0 = unchanged, 1 = black).
pub fn shade(rgb: [u8; 3], t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    rgb.map(|c| (c as f64 * (1.0 - t)).round() as u8)
}

/// A track of a canonical motion: world joint positions of the 22 skeleton joints per frame by
/// forward kinematics on the canonical rest skeleton (meters), with the SMPL tree of
/// [`PARENTS`]. Bones of the left limbs (joint names starting with `left_`) are a lighter tint of
/// `color` and those of the right limbs (`right_`) a darker shade, so the sides can be told apart.
///
/// A motion whose arrays disagree in length is read up to its shortest array (whole frames only).
pub fn canonical_track(title: &str, motion: &CanonicalMotion, color: [u8; 3]) -> Track {
    let n = (motion.poses.len() / POSE_DIM).min(motion.root_orient.len() / 3).min(motion.trans.len() / 3);
    let frames = (0..n).map(|t| motion.joint_positions(t).to_vec()).collect();
    let bone_colors = JOINT_NAMES
        .iter()
        .map(|name| {
            if name.starts_with("left_") {
                tint(color, 0.5)
            } else if name.starts_with("right_") {
                shade(color, 0.4)
            } else {
                color
            }
        })
        .collect();
    debug_assert_eq!(PARENTS.len(), NUM_SKELETON_JOINTS);
    Track { title: title.to_string(), parents: PARENTS.to_vec(), frames, color, highlight: Vec::new(), bone_colors }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiny_skia::PremultipliedColorU8;

    const BLUE: [u8; 3] = [30, 80, 200];

    fn is_white(p: PremultipliedColorU8) -> bool {
        p.red() == 255 && p.green() == 255 && p.blue() == 255
    }

    /// Drawn in a colour rather than grey: bones and dots, not borders, ground or labels.
    fn is_coloured(p: PremultipliedColorU8) -> bool {
        let (lo, hi) = (p.red().min(p.green()).min(p.blue()), p.red().max(p.green()).max(p.blue()));
        hi - lo > 30
    }

    fn px(p: &Pixmap, x: u32, y: u32) -> PremultipliedColorU8 {
        p.pixel(x, y).expect("pixel inside the pixmap")
    }

    /// Largest channel difference between two pictures of the same size (rounding in the fit may
    /// move an anti-aliased edge by a hair, never more).
    fn max_diff(a: &Pixmap, b: &Pixmap) -> u8 {
        assert_eq!((a.width(), a.height()), (b.width(), b.height()));
        a.data().iter().zip(b.data()).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0)
    }

    /// A 2-joint vertical stick: root at the origin, child one unit up.
    fn stick(frames: usize) -> Track {
        Track::new("stick", vec![-1, 0], vec![vec![[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]; frames], BLUE)
    }

    fn opts(columns: usize, panel_px: u32, view: View, caption: &str) -> FilmstripOptions {
        FilmstripOptions { columns, panel_px, view, caption: caption.to_string() }
    }

    /// A canonical motion of `n` frames: all joints at rest, identity root, pelvis at (0, 0.9, 0).
    fn rest_motion(n: usize) -> CanonicalMotion {
        CanonicalMotion {
            fps: 30.0,
            poses: vec![0.0; n * POSE_DIM],
            root_orient: vec![0.0; n * 3],
            trans: [0.0f32, 0.9, 0.0].repeat(n),
        }
    }

    #[test]
    fn size_follows_columns_panels_and_tracks() {
        let tracks = vec![stick(5), stick(9), stick(2)];
        let p = render_filmstrip(&tracks, &opts(4, 100, View::Front, "a caption")).unwrap();
        assert_eq!(p.width(), TITLE_WIDTH_PX + 4 * 100);
        assert_eq!(p.height(), CAPTION_HEIGHT_PX + 3 * (100 + LABEL_HEIGHT_PX));
        // No caption band without a caption; Both doubles the panel width.
        let p = render_filmstrip(&tracks[..1], &opts(3, 80, View::Both, "  ")).unwrap();
        assert_eq!((p.width(), p.height()), (TITLE_WIDTH_PX + 3 * 160, 80 + LABEL_HEIGHT_PX));
        assert_eq!(filmstrip_size(1, &opts(3, 80, View::Both, "")).unwrap(), (p.width(), p.height()));
        let d = render_filmstrip(&tracks[..1], &FilmstripOptions::default()).unwrap();
        assert_eq!((d.width(), d.height()), (TITLE_WIDTH_PX + 8 * 160, 160 + LABEL_HEIGHT_PX));
    }

    #[test]
    fn stick_is_drawn_on_its_line_and_nowhere_far() {
        let p = render_filmstrip(&[stick(1)], &opts(1, 100, View::Front, "")).unwrap();
        // The stick is vertical through the panel centre (the root's horizontal position).
        let cx = TITLE_WIDTH_PX + 50;
        let on = px(&p, cx, 50);
        assert!(!is_white(on), "bone pixel is white");
        // ... in the track colour (antialiasing may lighten it, never change its hue order).
        assert!(on.blue() > on.red() && on.blue() > on.green(), "bone pixel {on:?} is not blue");
        // Off the line, inside the panel, and the far corner of the picture: white.
        assert!(is_white(px(&p, cx - 25, 50)));
        assert!(is_white(px(&p, cx + 25, 30)));
        assert!(is_white(px(&p, p.width() - 1, p.height() - 1)));
        // The panel border is light grey, not white and not dark.
        let border = px(&p, TITLE_WIDTH_PX, 50);
        assert!(!is_white(border) && border.red() > 180, "border {border:?}");
    }

    #[test]
    fn front_view_puts_body_left_on_screen_right_and_side_view_puts_front_right() {
        // Root, a joint up and to +X (the body's left), and a joint up and to +Z (in front).
        let track =
            Track::new("axes", vec![-1, 0, 0], vec![vec![[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]]], BLUE);
        // Ink strictly left and right of the centre column (the vertical bone), inside the panel.
        let sides = |p: &Pixmap| {
            let cx = TITLE_WIDTH_PX + 50;
            let count = |xs: std::ops::Range<u32>| {
                xs.flat_map(|x| (8..92).map(move |y| (x, y))).filter(|&(x, y)| is_coloured(px(p, x, y))).count()
            };
            (count(TITLE_WIDTH_PX + 8..cx - 3), count(cx + 4..TITLE_WIDTH_PX + 92))
        };
        // Front: the +X bone goes to the right of the centre, nothing to the left.
        let (left, right) =
            sides(&render_filmstrip(std::slice::from_ref(&track), &opts(1, 100, View::Front, "")).unwrap());
        assert!(right > 30 && left == 0, "front: ink left {left}, right {right}");
        // Side: the +Z bone goes to the right.
        let (left, right) = sides(&render_filmstrip(&[track], &opts(1, 100, View::Side, "")).unwrap());
        assert!(right > 30 && left == 0, "side: ink left {left}, right {right}");
    }

    #[test]
    fn units_do_not_matter_and_root_translation_is_removed() {
        let pose = |k: f64, dx: f64| {
            vec![[dx, k * 0.9, 0.0], [dx + k * 0.3, k * 0.5, 0.1 * k], [dx - k * 0.2, 0.0, 0.0], [dx, k * 1.7, 0.0]]
        };
        let parents = vec![-1, 0, 0, 0];
        let meters = Track::new("m", parents.clone(), vec![pose(1.0, 0.0), pose(1.0, 0.0)], BLUE);
        let centimetres = Track::new("m", parents.clone(), vec![pose(100.0, 0.0), pose(100.0, 0.0)], BLUE);
        // The same pose walked 5 m sideways in the second frame.
        let walked = Track::new("m", parents, vec![pose(1.0, 0.0), pose(1.0, 5.0)], BLUE);
        for view in [View::Front, View::Side, View::Both] {
            let o = opts(2, 90, view, "x");
            let a = render_filmstrip(std::slice::from_ref(&meters), &o).unwrap();
            let b = render_filmstrip(std::slice::from_ref(&centimetres), &o).unwrap();
            let c = render_filmstrip(std::slice::from_ref(&walked), &o).unwrap();
            assert!(a.data().iter().any(|&v| v < 200), "{view:?}: nothing drawn");
            assert!(max_diff(&a, &b) <= 8, "{view:?}: units changed the picture");
            assert!(max_diff(&a, &c) <= 8, "{view:?}: root translation not removed");
        }
    }

    #[test]
    fn png_round_trip() {
        let p = render_filmstrip(&[stick(3)], &opts(3, 64, View::Both, "round trip")).unwrap();
        let dir = std::env::temp_dir().join(format!("wbwam-viz-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("strip.png");
        save_png(&p, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let back = Pixmap::load_png(&path).unwrap();
        assert_eq!((back.width(), back.height()), (p.width(), p.height()));
        assert!(back.data() == p.data(), "opaque picture did not survive the round trip");
        // Only the picture is left in the directory: the temporary file was renamed away.
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("strip.png")]);
        // A directory that does not exist is an IO error naming the path.
        let bad = dir.join("missing").join("x.png");
        match save_png(&p, &bad) {
            Err(VizError::Io { path, .. }) => assert_eq!(path, bad),
            other => panic!("expected an IO error, got {other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn empty_inputs_are_errors() {
        assert!(matches!(render_filmstrip(&[], &FilmstripOptions::default()), Err(VizError::NoTracks)));
        let empty = Track::new("nothing", vec![-1], vec![], BLUE);
        match render_filmstrip(&[stick(2), empty], &FilmstripOptions::default()) {
            Err(VizError::EmptyTrack { index, title }) => assert_eq!((index, title.as_str()), (1, "nothing")),
            other => panic!("expected EmptyTrack, got {other:?}"),
        }
        assert!(matches!(
            render_filmstrip(&[stick(2)], &opts(0, 100, View::Front, "")),
            Err(VizError::InvalidOptions(_))
        ));
        assert!(matches!(
            render_filmstrip(&[stick(2)], &opts(2, 0, View::Front, "")),
            Err(VizError::InvalidOptions(_))
        ));
        assert!(matches!(
            render_filmstrip(&[stick(2)], &opts(usize::MAX, 160, View::Both, "")),
            Err(VizError::TooLarge { .. })
        ));
        assert!(matches!(
            render_filmstrip(&[stick(2)], &opts(200, 200, View::Front, "")),
            Err(VizError::TooLarge { .. })
        ));
    }

    #[test]
    fn nan_and_ragged_input_do_not_panic() {
        let nan = f64::NAN;
        let t = Track {
            title: "nan".into(),
            parents: vec![-1, 0, 1, 7, 2],
            frames: vec![
                vec![[nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]],
                vec![[0.0, 0.0, 0.0], [nan, nan, nan], [f64::INFINITY, 2.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]],
                vec![[nan; 3]; 5],
                vec![],
            ],
            color: BLUE,
            highlight: vec![true],
            bone_colors: vec![[0, 0, 0]; 2],
        };
        let all_nan = Track::new("all nan", vec![-1, 0], vec![vec![[nan; 3]; 2]; 3], BLUE);
        let no_parents = Track::new("dots", vec![], vec![vec![[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]], BLUE);
        let huge = Track::new("huge", vec![-1, 0], vec![vec![[0.0, -1e300, 0.0], [1e300, 1e300, 1e300]]], BLUE);
        for view in [View::Front, View::Side, View::Both] {
            let tracks = [t.clone(), all_nan.clone(), no_parents.clone(), huge.clone()];
            let p = render_filmstrip(&tracks, &opts(4, 60, view, "nan")).unwrap();
            assert_eq!(p.height(), CAPTION_HEIGHT_PX + 4 * (60 + LABEL_HEIGHT_PX));
        }
    }

    #[test]
    fn frame_indices_are_even_and_include_the_ends() {
        assert_eq!(frame_indices(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(frame_indices(100, 8), vec![0, 14, 28, 42, 57, 71, 85, 99]);
        // Fewer frames than columns: each frame once, the remaining panels stay empty.
        assert_eq!(frame_indices(3, 8), vec![0, 1, 2]);
        assert_eq!(frame_indices(5, 1), vec![0]);
        assert!(frame_indices(0, 8).is_empty());
        assert!(frame_indices(5, 0).is_empty());
    }

    #[test]
    fn canonical_track_of_a_rest_motion() {
        let t = canonical_track("rest", &rest_motion(3), BLUE);
        assert_eq!(t.frames.len(), 3);
        assert_eq!(t.parents, PARENTS.to_vec());
        let head = wbwam_motion::skeleton::joint_index("head").unwrap();
        for f in &t.frames {
            assert_eq!(f.len(), 22);
            assert!((f[0][1] - 0.9).abs() < 1e-6, "pelvis at the translation");
            assert!(f[head][1] > f[0][1] + 0.3, "head {} not above pelvis {}", f[head][1], f[0][1]);
        }
        // Left limbs lighter, right limbs darker, the spine in the base colour.
        let lw = wbwam_motion::skeleton::joint_index("left_wrist").unwrap();
        let rw = wbwam_motion::skeleton::joint_index("right_wrist").unwrap();
        let sum = |c: [u8; 3]| c.iter().map(|&v| v as u32).sum::<u32>();
        assert!(sum(t.bone_colors[lw]) > sum(BLUE) && sum(t.bone_colors[rw]) < sum(BLUE));
        assert_eq!(t.bone_colors[head], BLUE);
        // A motion with ragged arrays is read up to its whole frames.
        let mut m = rest_motion(3);
        m.trans.truncate(7);
        assert_eq!(canonical_track("ragged", &m, BLUE).frames.len(), 2);
    }

    #[test]
    fn canonical_t_pose_renders_upright_with_arms_out() {
        let t = canonical_track("T-pose", &rest_motion(1), BLUE);
        let p = render_filmstrip(&[t], &opts(1, 160, View::Front, "")).unwrap();
        // Arms span the picture horizontally at shoulder height; the legs below and the head above
        // the centre line. Find the rows and columns with ink inside the panel.
        let (x0, x1) = (TITLE_WIDTH_PX + 1, TITLE_WIDTH_PX + 159);
        let ink = |x: u32, y: u32| is_coloured(px(&p, x, y));
        let widest_row = (1..159).max_by_key(|&y| (x0..x1).filter(|&x| ink(x, y)).count()).unwrap();
        let row_ink = (x0..x1).filter(|&x| ink(x, widest_row)).count();
        assert!(row_ink > 100, "arms are not out: widest row has {row_ink} ink pixels");
        assert!(widest_row < 70, "arms (row {widest_row}) not in the upper half");
        let cx = TITLE_WIDTH_PX + 80;
        // The body's left arm (lighter tint) is on the right of the picture in the front view.
        // Mid upper arm is about 0.38 m from the pelvis, 34 px at this scale: away from any joint dot.
        let core = |x: u32| {
            let sum = |y: u32| px(&p, x, y).red() as u32 + px(&p, x, y).green() as u32 + px(&p, x, y).blue() as u32;
            (widest_row - 2..=widest_row + 2).map(sum).min().unwrap()
        };
        assert!(core(cx + 34) > core(cx - 34) + 60, "left arm not on the screen's right");
        assert!((widest_row + 5..150).filter(|&y| ink(cx - 6, y) || ink(cx + 6, y)).count() > 60, "no legs");
    }

    /// Writes the canonical T-pose filmstrip for a visual check:
    /// `VIZ_SAMPLE_PNG=/tmp/viz_sample.png cargo test -p wbwam-viz -- --ignored`.
    #[test]
    #[ignore]
    fn write_sample_picture() {
        let path = std::env::var_os("VIZ_SAMPLE_PNG")
            .map(PathBuf::from)
            .unwrap_or_else(|| std::env::temp_dir().join("viz_sample.png"));
        // The brief's sample: a 1-frame motion of zeros (pelvis on the ground; the fit ignores it).
        let zeros =
            CanonicalMotion { fps: 30.0, poses: vec![0.0; POSE_DIM], root_orient: vec![0.0; 3], trans: vec![0.0; 3] };
        let mut t = canonical_track("canonical T-pose (zeros, 1.70 m)", &zeros, BLUE);
        t.highlight = vec![true; 22];
        t.highlight[15] = false;
        let mut side = canonical_track("same, 2 frames", &zeros, [200, 40, 40]);
        side.frames.push(side.frames[0].clone());
        let o = FilmstripOptions {
            columns: 2,
            panel_px: 160,
            view: View::Both,
            caption: "T-pose, 1 frame: ABC xyz 0-9 !?".into(),
        };
        let p = render_filmstrip(&[t, side], &o).unwrap();
        save_png(&p, &path).unwrap();
    }
}
