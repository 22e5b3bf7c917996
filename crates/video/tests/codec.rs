//! The video latent codec: PCA recovery of known low-rank data, the projection property, slot
//! projections against `encode_group`, standardization, determinism, save / load, bad files, and
//! `fit_from_demos` on a tiny LeRobot dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wbwam_video::codec::{CURRENT_PATCH, FORMAT, METADATA_KEY, SLOTS};
use wbwam_video::{
    fit_from_demos, pixel_to_unit, psnr, CodecError, EpisodeProjections, Mp4Writer, PcaCodec, PcaCodecConfig, PcaFitter, VideoCodec,
    VideoConfig, FUTURE_LATENTS, LATENT_CHANNELS,
};

const SIDE: usize = 32;

/// Every patch kept; few subspace iterations (the noisy test frames have a flat spectrum tail that
/// converges slowly, and the properties tested hold for any orthonormal basis; the exact low-rank
/// data converges within them).
fn config(side: usize) -> PcaCodecConfig {
    PcaCodecConfig { image_size: side, max_current_patches: 1 << 20, max_group_patches: 1 << 20, max_iterations: 30, ..Default::default() }
}

/// Frames whose every 16 x 16 x 3 patch takes `rank` values, one per fixed random subset of the
/// 768 patch positions (the subsets partition them): integer pixels on an exactly rank-`rank`
/// set (the span of the subsets' indicator vectors), the same subsets in every cell.
fn low_rank_episode(rank: usize, frames: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut perm: Vec<usize> = (0..CURRENT_PATCH).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for i in (1..perm.len()).rev() {
        perm.swap(i, rng.gen_range(0..=i));
    }
    // Position p of a patch belongs to subset group[p].
    let mut group = vec![0usize; CURRENT_PATCH];
    for (i, &p) in perm.iter().enumerate() {
        group[p] = i % rank;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = SIDE / 16;
    (0..frames)
        .map(|_| {
            let mut f = vec![0u8; SIDE * SIDE * 3];
            for ci in 0..n {
                for cj in 0..n {
                    let values: Vec<u8> = (0..rank).map(|_| rng.gen()).collect();
                    for py in 0..16 {
                        for px in 0..16 {
                            for c in 0..3 {
                                let p = (py * 16 + px) * 3 + c;
                                f[((ci * 16 + py) * SIDE + cj * 16 + px) * 3 + c] = values[group[p]];
                            }
                        }
                    }
                }
            }
            f
        })
        .collect()
}

/// Natural-ish frames: a moving smooth colour field plus noise, full rank.
fn smooth_episode(frames: usize, side: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (a, b, c): (f32, f32, f32) = (rng.gen_range(0.05..0.3), rng.gen_range(0.05..0.3), rng.gen_range(0.0..6.0));
    (0..frames)
        .map(|t| {
            let t = t as f32;
            (0..side * side * 3)
                .map(|i| {
                    let (y, x, ch) = ((i / 3 / side) as f32, (i / 3 % side) as f32, (i % 3) as f32);
                    let v = 128.0 + 60.0 * (a * x + 0.1 * t + c * ch).sin() + 50.0 * (b * y - 0.07 * t + ch).cos() + rng.gen_range(-20.0..20.0);
                    v.clamp(0.0, 255.0) as u8
                })
                .collect()
        })
        .collect()
}

fn fit(episodes: &[Vec<Vec<u8>>], config: &PcaCodecConfig, seed: u64) -> PcaCodec {
    let mut fitter = PcaFitter::new(config, seed).unwrap();
    for e in episodes {
        fitter.add_episode(e).unwrap();
    }
    fitter.finish().unwrap().0
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn pca_recovers_low_rank_data_exactly() {
    // Rank 12 per frame patch: current patches rank 12, group patches rank <= 48, both exact.
    let episodes: Vec<_> = (0..3).map(|s| low_rank_episode(12, 40, s)).collect();
    let (codec, stats) = {
        let mut f = PcaFitter::new(&config(SIDE), 1).unwrap();
        episodes.iter().for_each(|e| f.add_episode(e).unwrap());
        f.finish().unwrap()
    };
    assert!(stats.current.explained_variance > 1.0 - 1e-6, "{}", stats.current.explained_variance);
    assert!(stats.group.explained_variance > 1.0 - 1e-6, "{}", stats.group.explained_variance);
    for e in &episodes {
        for f in e {
            let back = codec.decode_current(&codec.encode_current(f).unwrap()).unwrap();
            assert_eq!(&back, f, "current frame not reconstructed exactly");
            let unit: Vec<f32> = f.iter().map(|&p| pixel_to_unit(p)).collect();
            let back = codec.decode_current_f32(&codec.encode_current_f32(&unit).unwrap()).unwrap();
            assert!(max_abs_diff(&back, &unit) < 1e-4);
        }
        for g in e.windows(4) {
            let back = codec.decode_group(&codec.encode_group(&std::array::from_fn(|j| g[j].as_slice())).unwrap()).unwrap();
            for j in 0..4 {
                assert_eq!(back[j], g[j], "group frame {j} not reconstructed exactly");
            }
        }
    }
    // Exactly rank 48: still exact for the current frame.
    let episodes: Vec<_> = (0..2).map(|s| low_rank_episode(48, 60, 10 + s)).collect();
    let codec = fit(&episodes, &config(SIDE), 2);
    for f in episodes.iter().flatten() {
        assert_eq!(&codec.decode_current(&codec.encode_current(f).unwrap()).unwrap(), f);
    }
    // Rank 60 cannot be: the test is not vacuous.
    let episodes: Vec<_> = (0..2).map(|s| low_rank_episode(60, 60, 20 + s)).collect();
    let codec = fit(&episodes, &config(SIDE), 2);
    let f = &episodes[0][0];
    let p = psnr(f, &codec.decode_current(&codec.encode_current(f).unwrap()).unwrap());
    assert!(p.is_finite() && p < 40.0, "rank 60 reconstructed at {p} dB");
}

#[test]
fn encoding_is_an_orthogonal_projection() {
    let episodes: Vec<_> = (0..3).map(|s| smooth_episode(30, SIDE, s)).collect();
    let codec = fit(&episodes, &config(SIDE), 5);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let len = codec.latent_len();
    assert_eq!(codec.latent_shape(), [48, 2, 2]);
    for _ in 0..5 {
        // encode(decode(z)) == z, current and group.
        let z: Vec<f32> = (0..len).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let back = codec.encode_current_f32(&codec.decode_current_f32(&z).unwrap()).unwrap();
        assert!(max_abs_diff(&back, &z) < 1e-3, "current: {}", max_abs_diff(&back, &z));
        let frames = codec.decode_group_f32(&z).unwrap();
        let back = codec.encode_group_f32(&std::array::from_fn(|j| frames[j].as_slice())).unwrap();
        assert!(max_abs_diff(&back, &z) < 1e-3, "group: {}", max_abs_diff(&back, &z));
    }
    // The residual of a projected frame is orthogonal to the subspace: <x - Px, Pa - Pb> = 0.
    let x: Vec<f32> = episodes[0][7].iter().map(|&p| pixel_to_unit(p)).collect();
    let px = codec.decode_current_f32(&codec.encode_current_f32(&x).unwrap()).unwrap();
    let r: Vec<f32> = x.iter().zip(&px).map(|(a, b)| a - b).collect();
    let za: Vec<f32> = (0..len).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let zb: Vec<f32> = (0..len).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let (pa, pb) = (codec.decode_current_f32(&za).unwrap(), codec.decode_current_f32(&zb).unwrap());
    let d: Vec<f32> = pa.iter().zip(&pb).map(|(a, b)| a - b).collect();
    let dot: f64 = r.iter().zip(&d).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum();
    let norm = |v: &[f32]| v.iter().map(|&a| f64::from(a).powi(2)).sum::<f64>().sqrt();
    assert!(norm(&r) > 1.0, "the frame is not in the subspace, the test needs a residual");
    assert!(dot.abs() < 1e-4 * norm(&r) * norm(&d), "cosine {}", dot / (norm(&r) * norm(&d)));
    // Projecting twice is projecting once.
    let ppx = codec.decode_current_f32(&codec.encode_current_f32(&px).unwrap()).unwrap();
    assert!(max_abs_diff(&ppx, &px) < 1e-4);
}

#[test]
fn slot_projections_sum_to_encode_group_and_pad_at_the_end() {
    let episodes: Vec<_> = (0..3).map(|s| smooth_episode(40, SIDE, 30 + s)).collect();
    let codec = fit(&episodes, &config(SIDE), 6);
    let e = &episodes[1];
    let proj = codec.project_episode(e).unwrap();
    assert_eq!(proj.frames(), e.len());
    assert_eq!(proj.frame(0).len(), SLOTS * codec.latent_len());
    assert_eq!(wbwam_video::projection_floats_per_frame(128), 15_360);
    let len = codec.latent_len();
    for t in [0, 5, 7] {
        let s = codec.sample_latents(&proj, t, FUTURE_LATENTS).unwrap();
        assert_eq!(s.latents.len(), 9 * len);
        assert!(s.real.iter().all(|&r| r));
        let cur = codec.encode_current(&e[t]).unwrap();
        assert!(max_abs_diff(&s.latents[..len], &cur) < 1e-4);
        for g in 0..FUTURE_LATENTS {
            let first = t + 1 + 4 * g;
            let want = codec.encode_group(&std::array::from_fn(|j| e[first + j].as_slice())).unwrap();
            let got = &s.latents[(1 + g) * len..(2 + g) * len];
            assert!(max_abs_diff(got, &want) < 1e-4, "t {t} group {g}: {}", max_abs_diff(got, &want));
        }
    }
    // Near the end: frames past it repeat the last frame, the mask says which latents are real.
    let last = e.len() - 1;
    let t = last - 10;
    let s = codec.sample_latents(&proj, t, FUTURE_LATENTS).unwrap();
    // Groups end at t + 4 (g + 1): real while <= last, i.e. g + 1 <= 2.5.
    assert_eq!(s.real, vec![true, true, true, false, false, false, false, false, false]);
    let padded = |first: usize| codec.encode_group(&std::array::from_fn(|j| e[(first + j).min(last)].as_slice())).unwrap();
    for g in 0..FUTURE_LATENTS {
        let got = &s.latents[(1 + g) * len..(2 + g) * len];
        assert!(max_abs_diff(got, &padded(t + 1 + 4 * g)) < 1e-4, "group {g}");
    }
    // The last frame is a valid start; one past it is not.
    let s = codec.sample_latents(&proj, last, 2).unwrap();
    assert_eq!(s.real, vec![true, false, false]);
    assert!(matches!(codec.sample_latents(&proj, last + 1, 2), Err(CodecError::Projections(_))));
    // Projections built from per-frame vectors are the same.
    let per: Vec<Vec<f32>> = e.iter().map(|f| codec.slot_projections(f).unwrap()).collect();
    assert_eq!(EpisodeProjections::from_frames(&per).unwrap(), proj);
}

#[test]
fn standardization_gives_zero_mean_unit_variance_on_the_fitted_data() {
    let episodes: Vec<_> = (0..3).map(|s| smooth_episode(30, SIDE, 40 + s)).collect();
    let codec = fit(&episodes, &config(SIDE), 7);
    let cells = codec.latent_side().pow(2);
    let check = |latents: Vec<Vec<f32>>, what: &str| {
        for k in 0..LATENT_CHANNELS {
            let v: Vec<f64> = latents.iter().flat_map(|z| z[k * cells..(k + 1) * cells].iter().map(|&x| f64::from(x))).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
            assert!(mean.abs() < 1e-3, "{what} channel {k}: mean {mean}");
            assert!((var - 1.0).abs() < 1e-3, "{what} channel {k}: variance {var}");
        }
    };
    check(episodes.iter().flatten().map(|f| codec.encode_current(f).unwrap()).collect(), "current");
    check(
        episodes.iter().flat_map(|e| e.windows(4).map(|g| codec.encode_group(&std::array::from_fn(|j| g[j].as_slice())).unwrap())).collect(),
        "group",
    );
}

#[test]
fn same_seed_same_bytes_and_save_load_round_trip() {
    let episodes: Vec<_> = (0..3).map(|s| smooth_episode(24, SIDE, 50 + s)).collect();
    // Caps below the candidates (3 x 24 x 4 current, 3 x 21 x 4 group): the sampling is exercised.
    let cfg = PcaCodecConfig { max_current_patches: 200, max_group_patches: 150, ..config(SIDE) };
    let a = fit(&episodes, &cfg, 11);
    let b = fit(&episodes, &cfg, 11);
    assert_eq!(a.to_bytes(), b.to_bytes());
    let c = fit(&episodes, &cfg, 12);
    let f = &episodes[0][3];
    assert_ne!(a.encode_current(f).unwrap(), c.encode_current(f).unwrap(), "another seed samples other patches");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("codec.safetensors");
    a.save(&path).unwrap();
    let loaded = PcaCodec::load(&path).unwrap();
    assert_eq!(loaded, a);
    assert_eq!(std::fs::read(&path).unwrap(), a.to_bytes());
    assert_eq!(loaded.encode_current(f).unwrap(), a.encode_current(f).unwrap());
    assert_eq!(loaded.config(), &cfg);
    assert_eq!(loaded.seed(), 11);
    // Only the file itself in the folder: the write went through a renamed temporary.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn bad_files_are_errors_naming_the_path() {
    let episodes: Vec<_> = (0..2).map(|s| smooth_episode(12, SIDE, 60 + s)).collect();
    let codec = fit(&episodes, &config(SIDE), 1);
    let dir = tempfile::tempdir().unwrap();
    let named = |path: &Path, e: CodecError, needle: &str| {
        let msg = e.to_string();
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(msg.contains(needle), "{msg} lacks {needle}");
    };
    let missing = dir.path().join("missing.safetensors");
    named(&missing, PcaCodec::load(&missing).unwrap_err(), "No such file");

    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"definitely not safetensors").unwrap();
    named(&garbage, PcaCodec::load(&garbage).unwrap_err(), FORMAT);

    let bytes = codec.to_bytes();
    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    named(&truncated, PcaCodec::load(&truncated).unwrap_err(), "safetensors");

    // The real metadata with a basis of the wrong shape.
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let metadata = header.metadata().clone();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = t
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    for (n, shape, _) in owned.iter_mut() {
        if n == "current.basis" {
            *shape = vec![24, 2 * CURRENT_PATCH];
        }
    }
    let views: Vec<_> = owned
        .iter()
        .map(|(n, s, d)| (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap()))
        .collect();
    let wrong = dir.path().join("wrong-shape.safetensors");
    std::fs::write(&wrong, safetensors::serialize(views, &metadata).unwrap()).unwrap();
    named(&wrong, PcaCodec::load(&wrong).unwrap_err(), "current.basis");

    // Without the metadata.
    let views: Vec<_> = t.tensors();
    let bare = dir.path().join("bare.safetensors");
    std::fs::write(&bare, safetensors::serialize(views, &None).unwrap()).unwrap();
    named(&bare, PcaCodec::load(&bare).unwrap_err(), METADATA_KEY);

    // Wrong input sizes are errors too.
    assert!(matches!(codec.encode_current(&[0u8; 10]), Err(CodecError::FrameLength { got: 10, .. })));
    assert!(matches!(codec.decode_current(&[0f32; 10]), Err(CodecError::LatentLength { got: 10, .. })));
    assert!(matches!(PcaFitter::new(&PcaCodecConfig { image_size: 100, ..config(SIDE) }, 0), Err(CodecError::Config(_))));
}

/// A LeRobot dataset of `episodes` smooth-video episodes of `frames` frames, `side x side` MP4s.
fn write_dataset(dir: &Path, name: &str, episodes: usize, frames: usize, side: usize) -> PathBuf {
    use wbwam_lerobot::{DatasetSpec, DatasetWriter, EpisodeRecord, FeatureSpec, ImageStats, VideoFile};
    let root = dir.join(name);
    let src = dir.join(format!("{name}-videos"));
    std::fs::create_dir_all(&src).unwrap();
    let spec = DatasetSpec {
        fps: 30,
        robot_type: "test".into(),
        features: vec![FeatureSpec::float32("observation.state", vec!["a".into(), "b".into()]), FeatureSpec::video_h264("observation.images.cam", side as u32, side as u32)],
    };
    let mut writer = DatasetWriter::create(&root, spec, false).unwrap();
    for i in 0..episodes {
        let path = src.join(format!("{i}.mp4"));
        let mut video = Mp4Writer::create(&path, VideoConfig { width: side as u32, height: side as u32, fps: 30 }).unwrap();
        let mut stats = ImageStats::new();
        for f in smooth_episode(frames, side, 100 + i as u64) {
            video.push_rgb(&f).unwrap();
            stats.push_rgb(&f, side, side).unwrap();
        }
        video.finish().unwrap();
        writer
            .add_episode(EpisodeRecord {
                task: "look".into(),
                frames,
                columns: BTreeMap::from([("observation.state".to_string(), vec![0.0; frames * 2])]),
                videos: BTreeMap::from([("observation.images.cam".to_string(), VideoFile { path, stats })]),
                extra: Default::default(),
            })
            .unwrap();
    }
    writer.finish().unwrap();
    root
}

#[test]
fn fit_from_demos_holds_out_the_last_episodes_and_reports() {
    let dir = tempfile::tempdir().unwrap();
    let a = write_dataset(dir.path(), "a", 10, 12, 64);
    let b = write_dataset(dir.path(), "b", 3, 12, 64);
    let cfg = config(32);
    let (codec, report) = fit_from_demos(&[a.clone(), b.clone()], &cfg, 3).unwrap();
    assert_eq!((report.datasets, report.train_episodes, report.heldout_episodes), (2, 9 + 2, 1 + 1));
    assert_eq!((report.train_frames, report.heldout_frames), (11 * 12, 2 * 12));
    assert_eq!(report.stats.frames, report.train_frames);
    assert_eq!(report.stats.current.candidates, 11 * 12 * 4);
    assert_eq!(report.stats.group.candidates, 11 * 9 * 4);
    assert!(report.psnr_current_db > 20.0 && report.psnr_current_db.is_finite(), "{report:?}");
    assert!(report.psnr_group_db > 15.0 && report.psnr_group_db.is_finite(), "{report:?}");
    assert!(report.stats.current.explained_variance > 0.5 && report.stats.current.explained_variance <= 1.0 + 1e-9);
    // Same inputs, same codec.
    let (again, _) = fit_from_demos(&[a.clone(), b], &cfg, 3).unwrap();
    assert_eq!(again.to_bytes(), codec.to_bytes());
    // A wrong video key names info.json.
    let cfg = PcaCodecConfig { video_key: Some("observation.images.nope".into()), ..cfg };
    let e = fit_from_demos(std::slice::from_ref(&a), &cfg, 3).unwrap_err().to_string();
    assert!(e.contains("info.json") && e.contains("observation.images.nope"), "{e}");
    // A missing video names it.
    let video = a.join("videos/chunk-000/observation.images.cam/episode_000004.mp4");
    std::fs::remove_file(&video).unwrap();
    let e = fit_from_demos(&[a], &PcaCodecConfig { video_key: None, ..cfg }, 3).unwrap_err().to_string();
    assert!(e.contains(&video.display().to_string()), "{e}");
}
