//! Encode throughput of `Mp4Writer` on 224x224 frames (the simulator's camera size), single-threaded.
//!
//! `cargo bench -p wbwam-video --bench encode` prints frames per second over 300 frames (10 s of 30 fps
//! video), including RGB -> YUV conversion, H.264 encoding and MP4 muxing, excluding frame synthesis.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use wbwam_video::{Mp4Writer, VideoConfig};

fn main() {
    let (n, side) = (300, 224);
    let config = VideoConfig { width: side as u32, height: side as u32, fps: 30 };
    let frames: Vec<Vec<u8>> = (0..n).map(|i| common::frame(i, side, side)).collect();
    let path = std::env::temp_dir().join(format!("wbwam-video-bench-{}.mp4", std::process::id()));

    let start = Instant::now();
    let mut writer = Mp4Writer::create(&path, config).expect("create writer");
    for frame in &frames {
        writer.push_rgb(frame).expect("push frame");
    }
    let summary = writer.finish().expect("finish video");
    let seconds = start.elapsed().as_secs_f64();
    // Best effort: a leftover file in the temp dir is harmless.
    let _ = std::fs::remove_file(&path);

    let video_s = n as f64 / f64::from(config.fps);
    println!(
        "encode {side}x{side}: {n} frames in {:.3} s = {:.0} frames/s; {} bytes = {:.0} kbit/s",
        seconds,
        n as f64 / seconds,
        summary.bytes,
        summary.bytes as f64 * 8.0 / video_s / 1000.0
    );
}
