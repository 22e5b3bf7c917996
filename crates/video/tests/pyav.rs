//! The MP4 read by PyAV (ffmpeg's decoder, what LeRobot uses) rather than by our own decoder:
//! frame count, timestamps and quality, via `scripts/video/check_mp4.py`.
//!
//! The interpreter is `$WBWAM_PYTHON` (default `python3`); without it, or without `av` / `numpy`, the
//! test prints why it skips and passes.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use wbwam_video::{Mp4Writer, VideoConfig};

/// Minimum per-frame RGB PSNR (dB) of PyAV-decoded frames against the source.
///
/// Measured over the 90 frames of `common::frame` (PyAV 18.1): min 28.19 dB, mean 30.86 dB, bounded by
/// 4:2:0 chroma on this saturated scene as for OpenH264's decoder; threshold 3 dB below the minimum.
const MIN_PSNR_DB: f64 = 25.0;

/// Exit status of the script when PyAV or numpy cannot be imported.
const EXIT_MISSING_MODULE: i32 = 3;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/video/check_mp4.py")
}

#[test]
fn pyav_decodes_every_frame_at_i_over_fps() {
    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    let (n, config) = (90, VideoConfig { width: 224, height: 224, fps: 30 });
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("episode.mp4");
    let raw = dir.path().join("episode.rgb");

    let mut writer = Mp4Writer::create(&video, config).unwrap();
    let mut raw_file = std::io::BufWriter::new(std::fs::File::create(&raw).unwrap());
    for i in 0..n {
        let frame = common::frame(i, 224, 224);
        writer.push_rgb(&frame).unwrap();
        raw_file.write_all(&frame).unwrap();
    }
    writer.finish().unwrap();
    raw_file.flush().unwrap();

    let output = match Command::new(&python)
        .arg(script())
        .args([&video, &raw])
        .args(["224", "224", "30"])
        .output()
    {
        Ok(output) => output,
        Err(e) => {
            println!("skip: cannot run {python} ({e}); set WBWAM_PYTHON to an interpreter with av and numpy");
            return;
        }
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if output.status.code() == Some(EXIT_MISSING_MODULE) {
        println!("skip: {python} lacks PyAV or numpy: {}", stderr.trim());
        return;
    }
    assert!(output.status.success(), "check_mp4.py failed ({}):\n{stderr}\n{stdout}", output.status);

    let psnrs: Vec<f64> = stdout
        .lines()
        .filter(|l| l.starts_with("frame "))
        .map(|l| {
            let psnr = l.rsplit(' ').next().expect("psnr field");
            psnr.parse::<f64>().unwrap_or_else(|e| panic!("bad line {l:?}: {e}"))
        })
        .collect();
    assert_eq!(psnrs.len(), n, "per-frame lines:\n{stdout}");
    assert!(stdout.lines().any(|l| l == format!("ok frames {n}")), "{stdout}");
    let min = psnrs.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = psnrs.iter().sum::<f64>() / n as f64;
    println!("PyAV decode: PSNR min {min:.2} dB, mean {mean:.2} dB");
    for (i, p) in psnrs.iter().enumerate() {
        assert!(*p >= MIN_PSNR_DB, "frame {i}: PyAV PSNR {p:.2} dB < {MIN_PSNR_DB}");
    }
}
