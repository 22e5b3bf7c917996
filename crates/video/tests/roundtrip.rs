//! Encode -> MP4 -> decode round trips through the public API, and the writer's error and atomicity
//! behaviour.

mod common;

use std::path::Path;

use wbwam_video::{psnr, read_mp4_rgb, Mp4Writer, VideoConfig, VideoError};

const CONFIG: VideoConfig = VideoConfig { width: 224, height: 224, fps: 30 };

/// Minimum per-frame RGB PSNR (dB) of OpenH264-decoded frames against the source.
///
/// Measured over the 90 frames of `common::frame` at QP 20: min 28.36 dB, mean 31.27 dB. That is close
/// to the 4:2:0 ceiling of this saturated scene (29.2 dB min with no codec at all), so the threshold is
/// set 3 dB below the measured minimum.
const MIN_PSNR_DB: f64 = 25.0;

fn write_video(path: &Path, config: VideoConfig, frames: &[Vec<u8>]) -> wbwam_video::VideoSummary {
    let mut writer = Mp4Writer::create(path, config).expect("create writer");
    for frame in frames {
        writer.push_rgb(frame).expect("push frame");
    }
    writer.finish().expect("finish video")
}

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("dir entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn every_frame_arrives_in_order_at_i_over_fps() {
    let n = 90;
    let src: Vec<Vec<u8>> = (0..n).map(|i| common::frame(i, 224, 224)).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000000.mp4");
    let summary = write_video(&path, CONFIG, &src);

    assert_eq!(summary.frames, n);
    assert_eq!((summary.width, summary.height, summary.fps), (224, 224, 30));
    assert_eq!((summary.codec, summary.pix_fmt), ("h264", "yuv420p"));
    assert_eq!(summary.bytes, std::fs::metadata(&path).unwrap().len());
    // Only the final file remains: the temporary sibling was renamed, not copied.
    assert_eq!(dir_entries(dir.path()), ["episode_000000.mp4"]);

    let video = read_mp4_rgb(&path).expect("decode");
    assert_eq!((video.width, video.height), (224, 224));
    assert!((video.fps - 30.0).abs() < 1e-9, "fps {}", video.fps);
    assert_eq!(video.frames.len(), n, "decoded frame count");
    assert_eq!(video.timestamps_s.len(), n);
    for (i, t) in video.timestamps_s.iter().enumerate() {
        assert!((t - i as f64 / 30.0).abs() < 1e-6, "frame {i}: t = {t}");
    }

    let psnrs: Vec<f64> = video.frames.iter().zip(&src).map(|(d, s)| psnr(s, d)).collect();
    let min = psnrs.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = psnrs.iter().sum::<f64>() / n as f64;
    println!("openh264 decode: PSNR min {min:.2} dB, mean {mean:.2} dB, {} bytes", summary.bytes);
    for (i, p) in psnrs.iter().enumerate() {
        assert!(*p >= MIN_PSNR_DB, "frame {i}: PSNR {p:.2} dB < {MIN_PSNR_DB}");
    }

    // Order: decoded frame i matches source i better than either neighbour (the squares move 3-5 px
    // per frame), so no frame was dropped, duplicated or swapped.
    for (i, decoded) in video.frames.iter().enumerate() {
        for j in [i.wrapping_sub(1), i + 1].into_iter().filter(|&j| j < n) {
            let other = psnr(&src[j], decoded);
            assert!(psnrs[i] > other + 1.0, "frame {i}: {:.2} dB vs source {j} {other:.2} dB", psnrs[i]);
        }
    }
}

#[test]
fn other_sizes_and_rates_round_trip() {
    // 24 fps (timescale 12288) and a non-square, non-multiple-of-16 size (the encoder pads to
    // macroblocks internally and crops in the SPS).
    let config = VideoConfig { width: 90, height: 50, fps: 24 };
    let src: Vec<Vec<u8>> = (0..13).map(|i| common::frame(i, 90, 50)).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.mp4");
    assert_eq!(write_video(&path, config, &src).frames, 13);
    let video = read_mp4_rgb(&path).unwrap();
    assert_eq!((video.width, video.height, video.frames.len()), (90, 50, 13));
    for (i, (t, (d, s))) in video.timestamps_s.iter().zip(video.frames.iter().zip(&src)).enumerate() {
        assert!((t - i as f64 / 24.0).abs() < 1e-6, "frame {i}: t = {t}");
        assert!(psnr(s, d) >= MIN_PSNR_DB - 5.0, "frame {i}: {:.2} dB", psnr(s, d));
    }
}

#[test]
fn wrong_frame_length_names_expected_and_got() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.mp4");
    let mut writer = Mp4Writer::create(&path, CONFIG).unwrap();
    let err = writer.push_rgb(&[0u8; 1000]).unwrap_err();
    assert!(
        matches!(err, VideoError::FrameLength { expected: 150528, got: 1000, index: 0, .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains("150528") && msg.contains("1000") && msg.contains("v.mp4"), "{msg}");
    // The rejected frame did not reach the encoder: the writer stays usable.
    writer.push_rgb(&common::frame(0, 224, 224)).unwrap();
    assert_eq!(writer.finish().unwrap().frames, 1);
}

#[test]
fn odd_or_zero_dimensions_are_rejected_before_any_file_is_made() {
    let dir = tempfile::tempdir().unwrap();
    for config in [
        VideoConfig { width: 223, height: 224, fps: 30 },
        VideoConfig { width: 224, height: 75, fps: 30 },
        VideoConfig { width: 0, height: 224, fps: 30 },
        VideoConfig { width: 224, height: 224, fps: 0 },
    ] {
        let err = Mp4Writer::create(&dir.path().join("v.mp4"), config).err().expect("must fail");
        assert!(matches!(err, VideoError::BadConfig { .. }), "{config:?}: {err:?}");
    }
    assert!(dir_entries(dir.path()).is_empty());
}

#[test]
fn missing_directory_is_an_io_error_with_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no_such_dir").join("v.mp4");
    let err = Mp4Writer::create(&path, CONFIG).err().expect("must fail");
    match &err {
        VideoError::Io { path: p, source, .. } => {
            assert!(p.starts_with(dir.path().join("no_such_dir")), "{p:?}");
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("expected Io, got {other:?}"),
    }
    assert!(err.to_string().contains("no_such_dir"), "{err}");
}

#[test]
fn dropped_or_empty_writer_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.mp4");
    {
        let mut writer = Mp4Writer::create(&path, CONFIG).unwrap();
        for i in 0..5 {
            writer.push_rgb(&common::frame(i, 224, 224)).unwrap();
        }
        // The temporary sibling exists while writing, the target does not.
        assert!(!path.exists());
        assert_eq!(dir_entries(dir.path()).len(), 1);
    }
    assert!(dir_entries(dir.path()).is_empty(), "{:?}", dir_entries(dir.path()));

    let err = Mp4Writer::create(&path, CONFIG).unwrap().finish().unwrap_err();
    assert!(matches!(err, VideoError::NoFrames { .. }), "{err:?}");
    assert!(dir_entries(dir.path()).is_empty(), "{:?}", dir_entries(dir.path()));
}

#[test]
fn existing_file_is_replaced_only_on_finish() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.mp4");
    std::fs::write(&path, b"previous").unwrap();
    let mut writer = Mp4Writer::create(&path, CONFIG).unwrap();
    for i in 0..3 {
        writer.push_rgb(&common::frame(i, 224, 224)).unwrap();
    }
    assert_eq!(std::fs::read(&path).unwrap(), b"previous");
    writer.finish().unwrap();
    assert_eq!(read_mp4_rgb(&path).unwrap().frames.len(), 3);
    assert_eq!(dir_entries(dir.path()), ["v.mp4"]);
}

#[test]
fn reading_a_non_mp4_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not_a_video.mp4");
    std::fs::write(&path, b"this is not an mp4 file at all").unwrap();
    let err = read_mp4_rgb(&path).unwrap_err();
    assert!(matches!(err, VideoError::Mp4 { .. }), "{err:?}");
    assert!(err.to_string().contains("not_a_video.mp4"), "{err}");

    let err = read_mp4_rgb(&dir.path().join("absent.mp4")).unwrap_err();
    assert!(matches!(err, VideoError::Io { .. }) && err.to_string().contains("absent.mp4"), "{err}");
}

#[test]
fn identical_input_gives_identical_bytes() {
    let src: Vec<Vec<u8>> = (0..20).map(|i| common::frame(i, 224, 224)).collect();
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mp4"), dir.path().join("b.mp4"));
    write_video(&a, CONFIG, &src);
    write_video(&b, CONFIG, &src);
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "encoder output is not deterministic");
}

/// A 64x64 video of two frames and its bytes, with the offset of box `name`'s size field.
fn video_with_box(dir: &Path, name: &[u8; 4]) -> (std::path::PathBuf, Vec<u8>, usize) {
    let config = VideoConfig { width: 64, height: 64, fps: 30 };
    let path = dir.join("v.mp4");
    write_video(&path, config, &[common::frame(0, 64, 64), common::frame(1, 64, 64)]);
    let bytes = std::fs::read(&path).unwrap();
    let at = bytes.windows(4).position(|w| w == name).expect("box present") - 4;
    (path, bytes, at)
}

/// Issue 20 (found by wbwam-fuzz): a box of size 0 inside `moov` made mp4 0.14 seek back into
/// itself forever; it is an error naming the file. Run on a thread so a regression fails the
/// test instead of hanging it.
#[test]
fn a_box_smaller_than_its_header_is_an_error_not_a_hang() {
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes, at) = video_with_box(dir.path(), b"mvhd");
    bytes[at..at + 4].copy_from_slice(&0u32.to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let p = path.clone();
    std::thread::spawn(move || tx.send(read_mp4_rgb(&p).map(|_| ()).map_err(|e| e.to_string())));
    let result = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("read_mp4_rgb returned within 20 s");
    let msg = result.unwrap_err();
    assert!(msg.contains("v.mp4") && msg.contains("smaller than its header"), "{msg}");
}

/// Issue 20 (found by wbwam-fuzz): an `stts` table that times none of the samples made mp4 0.14
/// panic (track.rs:553) when the first sample was read; it is an error naming the table.
#[test]
fn sample_tables_must_cover_every_sample() {
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes, at) = video_with_box(dir.path(), b"stts");
    // size, "stts", version and flags, then the entry count.
    let good = bytes.clone();
    bytes[at + 12..at + 16].copy_from_slice(&0u32.to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let msg = read_mp4_rgb(&path).unwrap_err().to_string();
    assert!(msg.contains("v.mp4") && msg.contains("stts covers 0 of the track's 2 samples"), "{msg}");
    // An entry count that overflows mp4's running sum from 1 (it unwrapped that error too): the
    // first entry's sample count (after the entry count) set to u32::MAX.
    let mut bytes = good;
    bytes[at + 16..at + 20].copy_from_slice(&u32::MAX.to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let msg = read_mp4_rgb(&path).unwrap_err().to_string();
    assert!(msg.contains("stts counts sum to 4294967295, past 2^32 - 2"), "{msg}");
}
