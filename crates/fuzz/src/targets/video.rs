//! The MP4 reader (`read_mp4_rgb`): the box tree through the `mp4` crate, the H.264 samples through
//! OpenH264's decoder. Seeds are tiny videos written by the project's own `Mp4Writer`.

use wbwam_video::{read_mp4_rgb, DecodedVideo, Mp4Writer, VideoConfig};

use super::{input_path, scratch, write_input, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;

/// The video target.
pub fn targets() -> Vec<TargetDef> {
    vec![TargetDef { name: "mp4", entry: "wbwam_video::read_mp4_rgb", make: mp4 }]
}

fn check_video(v: &DecodedVideo) -> Result<(), String> {
    finite::positive("fps", v.fps)?;
    finite::all("timestamps_s", &v.timestamps_s)?;
    let frame = v.width as usize * v.height as usize * 3;
    if v.frames.len() != v.timestamps_s.len() || v.frames.iter().any(|f| f.len() != frame) {
        return Err(format!("inconsistent video: {} frames, {} timestamps, {}x{}", v.frames.len(), v.timestamps_s.len(), v.width, v.height));
    }
    Ok(())
}

/// A video of `frames` frames of `width` x `height`, a moving gradient.
fn video(dir: &std::path::Path, name: &str, width: u32, height: u32, frames: usize) -> anyhow::Result<Vec<u8>> {
    let path = dir.join(name);
    let mut w = Mp4Writer::create(&path, VideoConfig { width, height, fps: 30 })?;
    for t in 0..frames {
        let rgb: Vec<u8> = (0..(width * height * 3) as usize).map(|i| ((i / 3 + t * 7) % 251) as u8).collect();
        w.push_rgb(&rgb)?;
    }
    w.finish()?;
    Ok(std::fs::read(&path)?)
}

fn mp4(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("mp4")?;
    let seeds = vec![
        Seed::one("synthetic 32x32, 3 frames (Mp4Writer)", video(dir.path(), "a.mp4", 32, 32, 3)?, Enc::Plain),
        Seed::one("synthetic 16x16, 1 frame (Mp4Writer)", video(dir.path(), "b.mp4", 16, 16, 1)?, Enc::Plain),
    ];
    let path = input_path(&dir, "input.mp4");
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_mp4_rgb(&path), check_video)
    };
    Ok(Box::new(Simple::new(seeds, Kind::Mp4, &[], Box::new(run))))
}
