//! The retarget preview: the canonical human skeleton beside the robot's bodies, as a filmstrip.

use std::path::Path;

use anyhow::Result;
use wbwam_motion::Quat;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::kinematics::forward_trajectory;
use wbwam_robot::retarget::{Retargeted, Y_UP_TO_Z_UP};
use wbwam_viz::{canonical_track, render_filmstrip, save_png, FilmstripOptions, Track, View};

use crate::RigArgs;

/// Writes `png`: row 1 the canonical human (as the motion library reads `input`), row 2 the robot.
pub fn write(png: &Path, input: &Path, rig: &RigArgs, spec: &RobotSpec, done: &Retargeted) -> Result<()> {
    let loaded = crate::load_any(input, rig, 30.0)?;
    let human = canonical_track("human (canonical)", &loaded.motion, [40, 90, 200]);
    // The pictures are Y up: undo the retarget's turn into the Z-up robot world.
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
    let opts = FilmstripOptions {
        columns: 8,
        view: View::Both,
        caption: format!("{}: human vs {} retarget", input.display(), spec.name),
        ..Default::default()
    };
    let pix = render_filmstrip(&[human, robot], &opts)?;
    save_png(&pix, png)?;
    Ok(())
}
