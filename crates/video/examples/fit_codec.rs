//! Fits the PCA video codec on demonstration datasets and prints the report; optionally measures
//! what H.264 costs against raw frames.
//!
//! ```sh
//! cargo run --release -p wbwam-video --example fit_codec -- [--size 128] [--seed 0] \
//!     [--out codec.safetensors] [--raw FRAMES.rgb [--raw-side 224]]... DATASET...
//! ```
//!
//! `--raw` takes raw RGB frames (`raw-side x raw-side x 3` u8 each, concatenated; e.g. rendered by
//! the simulator): they are encoded to MP4 as `wbwam sim demos` does (`Mp4Writer`, 30 fps, QP 20),
//! decoded back, and both versions are compared at full size, at the codec's size and through the codec.

use std::path::PathBuf;
use std::time::Instant;

use wbwam_video::{
    dataset_videos, fit_from_demos, projection_floats_per_frame, read_frames_resized, read_mp4_rgb, resize_rgb_area, Mp4Writer, PcaCodec,
    PcaCodecConfig, PooledError, VideoCodec, VideoConfig, FUTURE_LATENTS,
};

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut config, mut seed, mut out, mut raw, mut raw_side, mut dirs) = (PcaCodecConfig::default(), 0u64, None, Vec::new(), 224usize, Vec::new());
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--size" => config.image_size = value().parse().expect("--size"),
            "--seed" => seed = value().parse().expect("--seed"),
            "--max-current" => config.max_current_patches = value().parse().expect("--max-current"),
            "--max-group" => config.max_group_patches = value().parse().expect("--max-group"),
            "--out" => out = Some(PathBuf::from(value())),
            "--raw" => raw.push(PathBuf::from(value())),
            "--raw-side" => raw_side = value().parse().expect("--raw-side"),
            _ => dirs.push(PathBuf::from(a)),
        }
    }
    let started = Instant::now();
    let (codec, r) = fit_from_demos(&dirs, &config, seed).unwrap_or_else(|e| panic!("{e}"));
    println!("fit on {} datasets: {} episodes ({} frames) fitted, {} episodes ({} frames) held out", r.datasets, r.train_episodes, r.train_frames, r.heldout_episodes, r.heldout_frames);
    for (name, b) in [("current", &r.stats.current), ("group", &r.stats.group)] {
        println!(
            "  {name:7}: {} of {} patches sampled; explained variance of 48 components {:.4}; {} subspace iterations (residual {:.1e}); covariance {:.2} s, eigenvectors {:.2} s",
            b.patches, b.candidates, b.explained_variance, b.iterations, b.residual, b.covariance_seconds, b.eigen_seconds
        );
    }
    println!(
        "  seconds: read+decode+resize+sample {:.2}, fit {:.2}, held-out eval {:.2}, total {:.2}",
        r.read_seconds,
        r.fit_seconds,
        r.eval_seconds,
        started.elapsed().as_secs_f64()
    );
    println!(
        "  held-out PSNR at {0}x{0}: current {1:.2} dB (min frame {2:.2}), group {3:.2} dB (min group {4:.2})",
        config.image_size, r.psnr_current_db, r.psnr_current_min_db, r.psnr_group_db, r.psnr_group_min_db
    );
    if let Some(out) = &out {
        codec.save(out).unwrap_or_else(|e| panic!("{e}"));
        println!("  codec written to {}", out.display());
    }
    cache_cost(&codec, &dirs[0]);
    for path in &raw {
        raw_gap(&codec, path, raw_side);
    }
}

/// Time and memory of the slot-projection cache on the last episode of `dir`.
fn cache_cost(codec: &PcaCodec, dir: &std::path::Path) {
    let d = dataset_videos(dir, codec.config().video_key.as_deref()).expect("dataset");
    let (_, path) = d.episodes.last().expect("an episode");
    let frames = read_frames_resized(path, codec.image_size()).expect("frames");
    let started = Instant::now();
    let proj = codec.project_episode(&frames).expect("projections");
    let project_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let mut checksum = 0f64;
    for t in 0..proj.frames() {
        let s = codec.sample_latents(&proj, t, FUTURE_LATENTS).expect("sample");
        checksum += f64::from(s.latents[0]);
    }
    let sample_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    for t in (0..frames.len().saturating_sub(33)).step_by(8) {
        std::hint::black_box(codec.encode_current(&frames[t]).expect("encode"));
        for g in 0..FUTURE_LATENTS {
            let f = t + 1 + 4 * g;
            std::hint::black_box(codec.encode_group(&std::array::from_fn(|j| frames[f + j].as_slice())).expect("encode"));
        }
    }
    let direct = frames.len().saturating_sub(33).div_ceil(8);
    let direct_s = started.elapsed().as_secs_f64();
    let floats = projection_floats_per_frame(codec.image_size());
    println!(
        "slot-projection cache ({} frames of {}): {floats} floats ({:.1} kB) per frame; projecting {:.2} ms/frame; a 1+8-latent sample from it {:.3} ms, encoded afresh {:.2} ms (checksum {checksum:.1})",
        frames.len(),
        path.display(),
        floats as f64 * 4.0 / 1e3,
        project_s * 1e3 / frames.len() as f64,
        sample_s * 1e3 / proj.frames() as f64,
        direct_s * 1e3 / direct.max(1) as f64
    );
}

/// Raw frames vs. the same frames through H.264, at full size, at the codec's size and through the codec.
fn raw_gap(codec: &PcaCodec, path: &std::path::Path, side: usize) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let frame = side * side * 3;
    assert!(bytes.len().is_multiple_of(frame) && !bytes.is_empty(), "{}: not a whole number of {side}x{side} frames", path.display());
    let raw: Vec<&[u8]> = bytes.chunks_exact(frame).collect();
    let dir = tempfile::tempdir().expect("temp dir");
    let mp4 = dir.path().join("raw.mp4");
    let mut w = Mp4Writer::create(&mp4, VideoConfig { width: side as u32, height: side as u32, fps: 30 }).expect("writer");
    raw.iter().for_each(|f| w.push_rgb(f).expect("push"));
    let summary = w.finish().expect("finish");
    let decoded = read_mp4_rgb(&mp4).expect("read back").frames;
    let s = codec.image_size();
    let small = |f: &[u8]| resize_rgb_area(f, side, side, s, s);
    let (raw_s, mp4_s): (Vec<Vec<u8>>, Vec<Vec<u8>>) = (raw.iter().map(|f| small(f)).collect(), decoded.iter().map(|f| small(f)).collect());
    let pooled = |a: &[Vec<u8>], b: &[Vec<u8>]| {
        let mut e = PooledError::default();
        a.iter().zip(b).for_each(|(x, y)| e.add(x, y));
        e
    };
    let full = pooled(&raw.iter().map(|f| f.to_vec()).collect::<Vec<_>>(), &decoded);
    let at_size = pooled(&raw_s, &mp4_s);
    let rec = |f: &Vec<u8>| codec.decode_current(&codec.encode_current(f).unwrap()).unwrap();
    let rec_raw: Vec<Vec<u8>> = raw_s.iter().map(rec).collect();
    let rec_mp4: Vec<Vec<u8>> = mp4_s.iter().map(rec).collect();
    let (mut dz, mut n) = (0f64, 0usize);
    let (mut dzg, mut ng) = (0f64, 0usize);
    for (a, b) in raw_s.iter().zip(&mp4_s) {
        let (za, zb) = (codec.encode_current(a).unwrap(), codec.encode_current(b).unwrap());
        dz += za.iter().zip(&zb).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>();
        n += za.len();
    }
    for (a, b) in raw_s.chunks_exact(4).zip(mp4_s.chunks_exact(4)) {
        let za = codec.encode_group(&std::array::from_fn(|j| a[j].as_slice())).unwrap();
        let zb = codec.encode_group(&std::array::from_fn(|j| b[j].as_slice())).unwrap();
        dzg += za.iter().zip(&zb).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>();
        ng += za.len();
    }
    println!("raw frames {} ({} frames of {side}x{side}, MP4 {:.1} kB):", path.display(), raw.len(), summary.bytes as f64 / 1e3);
    println!("  MP4 vs raw PSNR: {:.2} dB at {side}x{side} (min frame {:.2}), {:.2} dB at {s}x{s} (min {:.2})", full.psnr(), full.min_db, at_size.psnr(), at_size.min_db);
    println!(
        "  codec (current) PSNR at {s}x{s}: raw input vs raw {:.2} dB, MP4 input vs MP4 {:.2} dB, MP4 input vs raw {:.2} dB",
        pooled(&rec_raw, &raw_s).psnr(),
        pooled(&rec_mp4, &mp4_s).psnr(),
        pooled(&rec_mp4, &raw_s).psnr()
    );
    println!(
        "  latent RMS difference raw vs MP4 (standardized units, 1 = one channel std): current {:.4}, group {:.4}; decoded-latent PSNR raw vs MP4 {:.2} dB",
        (dz / n as f64).sqrt(),
        (dzg / ng as f64).sqrt(),
        pooled(&rec_raw, &rec_mp4).psnr()
    );
}
