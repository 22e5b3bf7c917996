//! The filmstrips the commands draw: a BVH's source skeleton beside its canonical conversion, a few
//! sequences of a corpus, and a retarget's human beside the robot's bodies.

use tiny_skia::Pixmap;
use wbwam_corpus::store::Corpus;
use wbwam_motion::bvh::Bvh;
use wbwam_motion::canonicalize::{canonicalize_bvh, mapping_table, Canonicalizer};
use wbwam_motion::rig::RigProfile;
use wbwam_motion::skeleton::Z_UP_TO_Y_UP;
use wbwam_motion::{Axis, CanonicalMotion, Quat};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::kinematics::forward_trajectory;
use wbwam_robot::retarget::{Retargeted, Y_UP_TO_Z_UP};

use crate::{canonical_track, render_filmstrip, FilmstripOptions, Track, View, VizError};

/// The colour of canonical skeletons in every picture.
pub const CANONICAL_RGB: [u8; 3] = [30, 90, 200];

/// `wbwam motion preview`'s picture and what it shows.
pub struct MotionPreview {
    /// Row 1 the source skeleton (mapped joints marked), row 2 the canonical one.
    pub pixmap: Pixmap,
    /// The rig profile that mapped the file.
    pub rig: String,
    /// Leading source frames dropped as non-motion.
    pub dropped: usize,
    /// Each canonical joint and the source joint(s) mapped to it.
    pub mapping: Vec<(&'static str, String)>,
}

/// The source skeleton of `bvh` (only the pelvis subtree) above its canonical conversion with
/// `profile`, at the canonical frames' times; `name` heads the caption.
pub fn motion_preview(bvh: &Bvh, profile: RigProfile, columns: usize, name: &str) -> Result<MotionPreview, VizError> {
    let conv = Canonicalizer::new(bvh, profile.clone())?;
    let c = canonicalize_bvh(bvh, profile, wbwam_motion::CANONICAL_FPS)?;
    let start = c.dropped.len();
    let world = if conv.profile.up == Axis::Z { Z_UP_TO_Y_UP } else { Quat::IDENTITY };
    // Only the pelvis subtree is drawn: joints above it (a root at the world origin) would squash the figure.
    let pelvis = conv.mapping()[0].unwrap_or(0);
    let mut in_body = vec![false; bvh.joints.len()];
    for (j, joint) in bvh.joints.iter().enumerate() {
        in_body[j] = j == pelvis || joint.parent.is_some_and(|p| in_body[p]);
    }
    // Source frames at the canonical frames' times (the canonical motion starts after dropped frames).
    let step = bvh.fps() / c.motion.fps;
    let frames: Vec<Vec<[f64; 3]>> = (0..c.motion.frames())
        .map(|k| {
            let t = ((start as f64 + k as f64 * step).round() as usize).min(bvh.frames().saturating_sub(1));
            let pos = bvh.world(t).1.into_iter().map(|p| world.rotate(p));
            pos.zip(&in_body).map(|(p, &keep)| if keep { p } else { [f64::NAN; 3] }).collect()
        })
        .collect();
    let parents: Vec<i32> =
        bvh.joints.iter().enumerate().map(|(j, b)| if j == pelvis { -1 } else { b.parent.map_or(-1, |p| p as i32) }).collect();
    let mut source = Track::new(format!("source ({})", c.rig), parents, frames, [90, 90, 90]);
    let mut mapped = vec![false; bvh.joints.len()];
    for s in conv.mapping().iter().flatten() {
        mapped[*s] = true;
    }
    source.highlight = mapped;
    let canonical = canonical_track("canonical", &c.motion, CANONICAL_RGB);
    let opts = FilmstripOptions {
        columns,
        view: View::Both,
        caption: format!("{name}: source skeleton (mapped joints marked) above, canonical below; {start} leading frames dropped"),
        ..FilmstripOptions::default()
    };
    let pixmap = render_filmstrip(&[source, canonical], &opts)?;
    Ok(MotionPreview { pixmap, rig: c.rig, dropped: start, mapping: mapping_table(&conv, bvh) })
}

/// Four sequences of a corpus spread over its index, one row each, titled by id and first text.
pub fn corpus_preview(corpus: &Corpus, caption: &str) -> Result<Pixmap, VizError> {
    let n = corpus.sequences().len();
    let tracks: Vec<Track> = (0..n)
        .step_by((n / 4).max(1))
        .take(4)
        .map(|i| {
            let e = &corpus.sequences()[i];
            let title = format!("{} {}", e.id, e.texts.first().map(String::as_str).unwrap_or(""));
            canonical_track(&title, &corpus.record(i).motion, CANONICAL_RGB)
        })
        .collect();
    let opts = FilmstripOptions { view: View::Both, caption: caption.to_string(), ..FilmstripOptions::default() };
    render_filmstrip(&tracks, &opts)
}

/// Row 1 the canonical human, row 2 the robot's bodies of its retarget `done` (pictures are Y up,
/// so the retarget's turn into the Z-up robot world is undone).
pub fn retarget_preview(human: &CanonicalMotion, spec: &RobotSpec, done: &Retargeted, caption: &str) -> Result<Pixmap, VizError> {
    let human = canonical_track("human (canonical)", human, [40, 90, 200]);
    let back: Quat = Y_UP_TO_Z_UP.conj();
    let model = &spec.model;
    let frames = forward_trajectory(model, &done.states)
        .into_iter()
        .map(|poses| poses.iter().map(|p| back.rotate(p.pos)).collect())
        .collect();
    let parents = model.bodies.iter().map(|b| b.parent.map_or(-1, |p| p as i32)).collect();
    let robot = Track {
        title: format!("{} (retarget)", spec.name),
        parents,
        frames,
        color: [200, 80, 30],
        highlight: Vec::new(),
        bone_colors: vec![[200, 80, 30]; model.bodies.len()],
    };
    let opts = FilmstripOptions { columns: 8, view: View::Both, caption: caption.to_string(), ..Default::default() };
    render_filmstrip(&[human, robot], &opts)
}
