//! The LeRobot v2.1 writer: a seeded three-episode dataset read back through the crate's reader
//! (bit-equal values, indices, timestamps, metadata, stats recomputed here in f64), openpi quantiles
//! on a hand-made example, LeRobot's image-stats sampling, the error paths (column lengths, no
//! clobbering, nothing at `root` after a failure), and an independent pyarrow check of the files
//! (`scripts/lerobot/check_dataset.py`, run with `WBWAM_PYTHON`, default `python3`; skipped with a
//! message when the interpreter or pyarrow is missing).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use wbwam_lerobot::{
    image_stats_sample_indices, list_lerobot_episodes, read_lerobot_columns, read_lerobot_info, read_lerobot_state,
    DatasetSpec, DatasetWriter, EpisodeRecord, FeatureKind, FeatureSpec, ImageStats, LerobotReadError, LerobotWriteError,
    VideoFile,
};

const STATE: &str = "observation.state";
const ACTION: &str = "action";
const ENV: &str = "observation.environment_state";
const EGO: &str = "observation.images.ego";
/// Size of the tiny RGB frames fed to the image stats (the dummy videos are not decoded).
const FRAME_W: usize = 4;
const FRAME_H: usize = 3;

/// The G1-like spec: 36-D state (29 joints + root x y z qx qy qz qw), 34-D action, 7-D object pose
/// without names, one 224x224 H.264 video.
fn g1_spec() -> DatasetSpec {
    let mut state: Vec<String> = (0..29).map(|j| format!("joint_{j:02}_joint")).collect();
    state.extend(["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw"].map(String::from));
    let action = (0..34).map(|j| format!("action_{j:02}")).collect();
    DatasetSpec {
        fps: 30,
        robot_type: "unitree_g1".into(),
        features: vec![
            FeatureSpec::float32(STATE, state),
            FeatureSpec::float32(ACTION, action),
            FeatureSpec { key: ENV.into(), kind: FeatureKind::Float32 { dim: 7 }, names: Vec::new() },
            FeatureSpec::video_h264(EGO, 224, 224),
        ],
    }
}

/// What one generated episode was made of, kept for the checks.
struct Given {
    task: &'static str,
    task_index: i64,
    frames: usize,
    columns: BTreeMap<String, Vec<f32>>,
    /// The RGB frames pushed into the image stats, each FRAME_W x FRAME_H x 3.
    rgb: Vec<Vec<u8>>,
    /// The dummy mp4's bytes.
    video: Vec<u8>,
}

/// A seeded episode `i` of the G1 spec, its dummy mp4 written under `src`.
fn g1_episode(
    i: usize,
    frames: usize,
    task: &'static str,
    task_index: i64,
    src: &Path,
    rng: &mut ChaCha8Rng,
) -> (EpisodeRecord, Given) {
    let mut columns = BTreeMap::new();
    for (key, dim) in [(STATE, 36), (ACTION, 34), (ENV, 7)] {
        let values: Vec<f32> = (0..frames * dim).map(|_| rng.gen_range(-3.0f32..3.0)).collect();
        columns.insert(key.to_owned(), values);
    }
    let mut stats = ImageStats::new();
    let rgb: Vec<Vec<u8>> = (0..3).map(|_| (0..FRAME_W * FRAME_H * 3).map(|_| rng.gen()).collect()).collect();
    for frame in &rgb {
        stats.push_rgb(frame, FRAME_W, FRAME_H).unwrap();
    }
    let video = format!("not an mp4, episode {i}").into_bytes();
    let path = src.join(format!("ego_{i}.mp4"));
    fs::write(&path, &video).unwrap();
    let mut extra = serde_json::Map::new();
    extra.insert("seed".into(), json!(1000 + i));
    extra.insert("variation".into(), json!({"object": "cube", "shift_m": 0.05 * i as f64}));
    let record = EpisodeRecord {
        task: task.into(),
        frames,
        columns: columns.clone(),
        videos: BTreeMap::from([(EGO.to_owned(), VideoFile { path, stats })]),
        extra,
    };
    (record, Given { task, task_index, frames, columns, rgb, video })
}

/// Writes the seeded three-episode G1 dataset at `dir/ds` (episodes of 5, 8 and 13 frames, tasks
/// pick / place / pick) and returns the root and what was given.
fn write_g1_dataset(dir: &Path) -> (PathBuf, Vec<Given>) {
    let root = dir.join("ds");
    let src = dir.join("encoded");
    fs::create_dir_all(&src).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut writer = DatasetWriter::create(&root, g1_spec(), false).unwrap();
    let mut given = Vec::new();
    for (i, (frames, task, task_index)) in
        [(5, "pick the cube", 0), (8, "place the cube", 1), (13, "pick the cube", 0)].into_iter().enumerate()
    {
        let (record, g) = g1_episode(i, frames, task, task_index, &src, &mut rng);
        assert_eq!(writer.add_episode(record).unwrap(), i);
        given.push(g);
    }
    let summary = writer.finish().unwrap();
    assert_eq!((summary.episodes, summary.frames, summary.tasks, summary.videos), (3, 26, 2, 3));
    assert_eq!(summary.root, root);
    (root, given)
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn read_jsonl(path: &Path) -> Vec<Value> {
    fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap_or_else(|| panic!("{v} is not an array")).iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Per component min, max, mean, population std of a frames x dim block, computed plainly in f64.
fn reference_stats(values: &[f64], dim: usize) -> [Vec<f64>; 4] {
    let n = (values.len() / dim) as f64;
    let column = |k: usize| values.iter().skip(k).step_by(dim).copied().collect::<Vec<f64>>();
    let mut out: [Vec<f64>; 4] = Default::default();
    for k in 0..dim {
        let c = column(k);
        let mean = c.iter().sum::<f64>() / n;
        out[0].push(c.iter().copied().fold(f64::INFINITY, f64::min));
        out[1].push(c.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        out[2].push(mean);
        out[3].push((c.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt());
    }
    out
}

fn assert_close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= 1e-12 * w.abs().max(1.0), "{what}[{k}]: {g} != {w}");
    }
}

/// Checks one `episodes_stats.jsonl` entry against the reference stats of `values` (frames x dim).
fn check_stats(entry: &Value, values: &[f64], dim: usize, what: &str) {
    let keys: Vec<&String> = entry.as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 5, "{what}: {keys:?}");
    let [min, max, mean, std] = reference_stats(values, dim);
    // min and max are stored values (float32 or small integers): exact after the cast back to f32,
    // which also absorbs serde_json's last-ulp f64 parsing.
    let as_f32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
    assert_eq!(as_f32(floats(&entry["min"])), as_f32(min), "{what} min");
    assert_eq!(as_f32(floats(&entry["max"])), as_f32(max), "{what} max");
    assert_close(&floats(&entry["mean"]), &mean, &format!("{what} mean"));
    assert_close(&floats(&entry["std"]), &std, &format!("{what} std"));
    assert_eq!(entry["count"], json!([values.len() / dim]), "{what} count");
}

/// Three seeded episodes: the reader gives back every value bit for bit, the indices and
/// timestamps LeRobot defines, the moved videos, and meta files whose totals and stats agree with
/// what was written (stats recomputed here).
#[test]
fn round_trip_three_episodes_reads_back_bit_equal() {
    let dir = tempfile::tempdir().unwrap();
    let (root, given) = write_g1_dataset(dir.path());
    assert!(!dir.path().join("ds.partial").exists(), "the partial directory is renamed away");
    for i in 0..given.len() {
        assert!(!dir.path().join(format!("encoded/ego_{i}.mp4")).exists(), "video {i} was moved, not copied");
    }

    let info = read_lerobot_info(&root).unwrap();
    assert_eq!((info.fps, info.chunks_size, info.total_episodes), (30.0, 1000, Some(3)));
    assert_eq!((info.codebase_version.as_deref(), info.robot_type.as_deref()), (Some("v2.1"), Some("unitree_g1")));
    assert_eq!(info.state_names.len(), 36);
    assert_eq!((info.state_names[0].as_str(), info.state_names[35].as_str()), ("joint_00_joint", "root_qw"));
    assert_eq!(list_lerobot_episodes(&root).unwrap(), [0, 1, 2]);

    let mut first_index = 0i64;
    for (e, g) in given.iter().enumerate() {
        let path = info.episode_path(e).unwrap();
        assert!(path.ends_with(format!("data/chunk-000/episode_{e:06}.parquet")), "{}", path.display());
        let cols = read_lerobot_columns(&path).unwrap();
        assert_eq!(cols.rows, g.frames);
        assert!(cols.other.is_empty(), "{:?}", cols.other);
        let keys: Vec<&str> = cols.float32.keys().map(String::as_str).collect();
        assert_eq!(keys, [ACTION, ENV, STATE, "timestamp"]);
        for (key, values) in &g.columns {
            let (dim, got) = &cols.float32[key];
            assert_eq!(*dim, values.len() / g.frames, "{key} dim");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(got), bits(values), "episode {e} {key}");
        }
        let (dim, ts) = &cols.float32["timestamp"];
        assert_eq!(*dim, 1);
        let want_ts: Vec<f32> = (0..g.frames).map(|t| (t as f64 / 30.0) as f32).collect();
        assert_eq!(ts, &want_ts, "timestamps are frame / fps as float32");
        let frames = g.frames as i64;
        assert_eq!(cols.int64["frame_index"], (0..frames).collect::<Vec<_>>());
        assert_eq!(cols.int64["episode_index"], vec![e as i64; g.frames]);
        assert_eq!(cols.int64["index"], (first_index..first_index + frames).collect::<Vec<_>>());
        assert_eq!(cols.int64["task_index"], vec![g.task_index; g.frames]);
        first_index += frames;

        // The state reader sees the 36 state values of every frame, in order.
        let state = read_lerobot_state(&root, e).unwrap();
        assert_eq!((state.path.as_path(), state.info.state_names.len(), state.info.fps), (path.as_path(), 36, 30.0));
        let want: Vec<f64> = g.columns[STATE].iter().map(|&v| f64::from(v)).collect();
        assert_eq!(state.values, want);

        let video = root.join(format!("videos/chunk-000/{EGO}/episode_{e:06}.mp4"));
        assert_eq!(fs::read(&video).unwrap(), g.video, "{}", video.display());
    }

    let info_json = read_json(&root.join("meta/info.json"));
    let want = json!({"total_episodes": 3, "total_frames": 26, "total_tasks": 2, "total_videos": 3,
                      "total_chunks": 1, "chunks_size": 1000, "fps": 30, "splits": {"train": "0:3"}});
    for (key, value) in want.as_object().unwrap() {
        assert_eq!(&info_json[key], value, "info.json {key}");
    }
    assert_eq!(info_json["video_path"], "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4");
    let features = &info_json["features"];
    assert_eq!(features[ACTION]["shape"], json!([34]));
    assert_eq!(features[ENV]["names"], Value::Null);
    assert_eq!(features[EGO]["shape"], json!([224, 224, 3]));
    assert_eq!(features[EGO]["names"], json!(["height", "width", "channel"]));
    let want_video = json!({"video.height": 224, "video.width": 224, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                            "video.is_depth_map": false, "video.fps": 30, "video.channels": 3, "has_audio": false});
    assert_eq!(features[EGO]["info"], want_video);
    for (key, dtype) in
        [("timestamp", "float32"), ("frame_index", "int64"), ("index", "int64"), ("task_index", "int64")]
    {
        assert_eq!(features[key], json!({"dtype": dtype, "shape": [1], "names": null}), "{key}");
    }

    let tasks = read_jsonl(&root.join("meta/tasks.jsonl"));
    assert_eq!(
        tasks,
        [json!({"task_index": 0, "task": "pick the cube"}), json!({"task_index": 1, "task": "place the cube"})]
    );
    let episodes = read_jsonl(&root.join("meta/episodes.jsonl"));
    for (e, (line, g)) in episodes.iter().zip(&given).enumerate() {
        let want = json!({"episode_index": e, "tasks": [g.task], "length": g.frames, "seed": 1000 + e,
                          "variation": {"object": "cube", "shift_m": 0.05 * e as f64}});
        assert_eq!(line, &want);
    }

    let stats = read_jsonl(&root.join("meta/episodes_stats.jsonl"));
    assert_eq!(stats.len(), 3);
    let mut first_index = 0usize;
    for (e, (line, g)) in stats.iter().zip(&given).enumerate() {
        assert_eq!(line["episode_index"], e);
        let s = &line["stats"];
        let keys: Vec<&String> = s.as_object().unwrap().keys().collect();
        assert_eq!(keys.len(), 9, "4 features + timestamp + 4 index columns: {keys:?}");
        for (key, values) in &g.columns {
            let values: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
            check_stats(&s[key], &values, values.len() / g.frames, &format!("episode {e} {key}"));
        }
        let ts: Vec<f64> = (0..g.frames).map(|t| f64::from((t as f64 / 30.0) as f32)).collect();
        check_stats(&s["timestamp"], &ts, 1, "timestamp");
        let range = |a: usize, n: usize| (a..a + n).map(|v| v as f64).collect::<Vec<_>>();
        check_stats(&s["frame_index"], &range(0, g.frames), 1, "frame_index");
        check_stats(&s["index"], &range(first_index, g.frames), 1, "index");
        check_stats(&s["episode_index"], &vec![e as f64; g.frames], 1, "episode_index");
        check_stats(&s["task_index"], &vec![g.task_index as f64; g.frames], 1, "task_index");
        assert!(s["index"]["min"][0].is_i64(), "int64 columns keep integer min/max: {}", s["index"]);
        first_index += g.frames;

        // Image stats: per channel over every pixel of the pushed frames, /255, shape [3, 1, 1].
        let pixels: Vec<f64> = g.rgb.iter().flatten().map(|&v| f64::from(v) / 255.0).collect();
        let [min, max, mean, std] = reference_stats(&pixels, 3);
        let ego = &s[EGO];
        for (name, want) in [("min", &min), ("max", &max), ("mean", &mean), ("std", &std)] {
            let got: Vec<f64> = (0..3).map(|c| ego[name][c][0][0].as_f64().unwrap()).collect();
            assert_eq!(ego[name][0].as_array().unwrap().len(), 1, "shape [3, 1, 1]");
            assert_close(&got, want, &format!("episode {e} image {name}"));
        }
        assert_eq!(ego["count"], json!([3]), "frames the stats saw");
    }

    // norm_stats.json: openpi's layout, over all 26 frames.
    let norm = read_json(&root.join("meta/norm_stats.json"));
    let keys: Vec<&String> = norm["norm_stats"].as_object().unwrap().keys().collect();
    assert_eq!(keys, ["actions", "state"]);
    for (name, key, dim) in [("state", STATE, 36), ("actions", ACTION, 34)] {
        let all: Vec<f64> = given.iter().flat_map(|g| g.columns[key].iter().map(|&v| f64::from(v))).collect();
        let [min, max, mean, std] = reference_stats(&all, dim);
        let entry = &norm["norm_stats"][name];
        assert_close(&floats(&entry["mean"]), &mean, &format!("{name} mean"));
        assert_close(&floats(&entry["std"]), &std, &format!("{name} std"));
        let (q01, q99) = (floats(&entry["q01"]), floats(&entry["q99"]));
        for k in 0..dim {
            assert!(min[k] <= q01[k] && q01[k] <= q99[k] && q99[k] <= max[k], "{name}[{k}] quantiles out of order");
        }
    }
}

/// openpi quantiles on values chosen by hand: 51 frames over two episodes, state 0..=50 (shuffled),
/// action = state^2. q01 sits at position 0.5 and q99 at 49.5 of the sorted values.
/// The compact-thrift zigzag varint of `v`, as the parquet footer stores an i64.
fn zigzag_varint(v: i64) -> Vec<u8> {
    let mut z = ((v << 1) ^ (v >> 63)) as u64;
    let mut out = Vec::new();
    loop {
        let byte = (z & 0x7f) as u8;
        z >>= 7;
        if z == 0 {
            out.push(byte);
            return out;
        }
        out.push(byte | 0x80);
    }
}

/// Issue 20: the footer's `num_rows` is a claim, checked against its row groups before anything is
/// read (and not used to size an allocation): a file whose footer says more rows than its row groups
/// hold is an error naming the field, the value and what the file holds, for both readers.
#[test]
fn a_footer_that_lies_about_its_rows_is_an_error_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let (root, given) = write_g1_dataset(dir.path());
    let path = read_lerobot_info(&root).unwrap().episode_path(0).unwrap();
    let frames = given[0].frames as i64;
    let mut bytes = fs::read(&path).unwrap();
    // FileMetaData's field 3 (`num_rows`, i64) follows field 2 (the schema): header byte 0x16, then
    // the value. It comes before the row groups, whose own `num_rows` has the same encoding.
    let footer_len = u32::from_le_bytes(bytes[bytes.len() - 8..bytes.len() - 4].try_into().unwrap()) as usize;
    let footer_start = bytes.len() - 8 - footer_len;
    let mut field = vec![0x16];
    field.extend(zigzag_varint(frames));
    let lie = if zigzag_varint(frames + 1).len() == field.len() - 1 { frames + 1 } else { frames - 1 };
    let at = footer_start
        + bytes[footer_start..].windows(field.len()).position(|w| w == field.as_slice()).expect("num_rows in the footer");
    bytes[at + 1..at + field.len()].copy_from_slice(&zigzag_varint(lie));
    fs::write(&path, &bytes).unwrap();

    let err = read_lerobot_columns(&path).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(&err, LerobotReadError::Footer { field, value, .. } if field == "num_rows" && *value == lie), "{msg}");
    assert!(msg.contains("episode_000000.parquet") && msg.contains(&format!("row groups hold {frames} rows")), "{msg}");
    let msg = read_lerobot_state(&root, 0).unwrap_err().to_string();
    assert!(msg.contains("num_rows") && msg.contains(&lie.to_string()), "{msg}");
    // The other episodes are untouched and still read.
    read_lerobot_columns(read_lerobot_info(&root).unwrap().episode_path(1).unwrap()).unwrap();
}

#[test]
fn norm_stats_quantiles_on_a_hand_made_example() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("hand");
    let spec = DatasetSpec {
        fps: 10,
        robot_type: "toy".into(),
        features: vec![FeatureSpec::float32(STATE, vec!["x".into()]), FeatureSpec::float32(ACTION, vec!["x2".into()])],
    };
    let mut values: Vec<f32> = (0..=50).map(|v| v as f32).collect();
    values.reverse();
    values.swap(3, 40);
    let mut writer = DatasetWriter::create(&root, spec, false).unwrap();
    for part in [&values[..30], &values[30..]] {
        let columns = BTreeMap::from([
            (STATE.to_owned(), part.to_vec()),
            (ACTION.to_owned(), part.iter().map(|v| v * v).collect()),
        ]);
        writer
            .add_episode(EpisodeRecord { task: "count".into(), frames: part.len(), columns, ..Default::default() })
            .unwrap();
    }
    writer.finish().unwrap();
    let norm = read_json(&root.join("meta/norm_stats.json"));
    let state = &norm["norm_stats"]["state"];
    assert_eq!((floats(&state["q01"]), floats(&state["q99"])), (vec![0.5], vec![49.5]));
    assert_eq!(floats(&state["mean"]), [25.0]);
    assert_close(&floats(&state["std"]), &[(2600.0f64 / 12.0).sqrt()], "state std"); // (n^2 - 1) / 12, n = 51
    let actions = &norm["norm_stats"]["actions"];
    assert_eq!((floats(&actions["q01"]), floats(&actions["q99"])), (vec![0.5], vec![(49.0 * 49.0 + 2500.0) / 2.0]));
    assert_close(&floats(&actions["mean"]), &[50.0 * 101.0 / 6.0], "mean of k^2, k = 0..=50");
    // No video features: LeRobot writes a null video_path and no videos.
    let info = read_json(&root.join("meta/info.json"));
    assert_eq!((info["video_path"].clone(), info["total_videos"].clone()), (Value::Null, json!(0)));
}

/// ImageStats on frames computed by hand, its size checks, and LeRobot's frame sampling (numpy's
/// values of `sample_indices` for these lengths).
#[test]
fn image_stats_by_hand_and_lerobot_sampling() {
    let mut stats = ImageStats::new();
    assert!(stats.summary().is_none());
    // Two 1x2 frames: R = 0, 255, 51, 51; G = 10 throughout; B = 0, 0, 0, 255.
    stats.push_rgb(&[0, 10, 0, 255, 10, 0], 2, 1).unwrap();
    stats.push_rgb(&[51, 10, 0, 51, 10, 255], 2, 1).unwrap();
    let s = stats.summary().unwrap();
    assert_eq!(s.count, 2);
    assert_eq!(s.min, [0.0, 10.0 / 255.0, 0.0]);
    assert_eq!(s.max, [1.0, 10.0 / 255.0, 1.0]);
    assert_close(&s.mean, &[357.0 / 4.0 / 255.0, 10.0 / 255.0, 0.25], "mean");
    let r_mean = 357.0 / 4.0;
    let r_var = [0.0, 255.0, 51.0, 51.0].iter().map(|v: &f64| (v - r_mean).powi(2)).sum::<f64>() / 4.0;
    assert_close(&s.std, &[r_var.sqrt() / 255.0, 0.0, 3f64.sqrt() / 4.0], "std");

    let err = stats.push_rgb(&[0; 5], 2, 1).unwrap_err();
    assert!(matches!(err, LerobotWriteError::Frame { .. }) && err.to_string().contains("2x1"), "{err}");
    let err = stats.push_rgb(&[0; 6], 1, 2).unwrap_err();
    assert!(err.to_string().contains("earlier frames are 2x1"), "{err}");
    assert_eq!(stats.count(), 2, "rejected frames are not counted");

    assert!(image_stats_sample_indices(0).is_empty());
    assert_eq!(image_stats_sample_indices(1), [0]);
    assert_eq!(image_stats_sample_indices(7), [0, 1, 2, 3, 4, 5, 6]);
    // (frames, samples, first 6, last 3, sum) from numpy.
    for (frames, samples, head, tail, sum) in [
        (101, 100, [0, 1, 2, 3, 4, 5], [98, 99, 100], 5000),
        (333, 100, [0, 3, 7, 10, 13, 17], [325, 329, 332], 16600),
        (1000, 177, [0, 6, 11, 17, 23, 28], [988, 993, 999], 88412),
        (4321, 532, [0, 8, 16, 24, 33, 41], [4304, 4312, 4320], 1_149_120),
    ] {
        let idx = image_stats_sample_indices(frames);
        assert_eq!(idx.len(), samples, "{frames} frames");
        assert_eq!((&idx[..6], &idx[samples - 3..]), (&head[..], &tail[..]), "{frames} frames");
        assert_eq!(idx.iter().sum::<usize>(), sum, "{frames} frames");
    }
}

/// A toy spec (2-D state, 3-D action, one video) and a valid 4-frame episode of it.
fn toy(dir: &Path, tag: &str) -> (DatasetSpec, EpisodeRecord) {
    let spec = DatasetSpec {
        fps: 30,
        robot_type: "toy".into(),
        features: vec![
            FeatureSpec::float32(STATE, vec!["a".into(), "b".into()]),
            FeatureSpec::float32(ACTION, vec!["a".into(), "b".into(), "c".into()]),
            FeatureSpec::video_h264(EGO, 2, 1),
        ],
    };
    let path = dir.join(format!("{tag}.mp4"));
    fs::write(&path, tag).unwrap();
    let mut stats = ImageStats::new();
    stats.push_rgb(&[1, 2, 3, 4, 5, 6], 2, 1).unwrap();
    let episode = EpisodeRecord {
        task: format!("task {tag}"),
        frames: 4,
        columns: BTreeMap::from([(STATE.to_owned(), vec![0.5; 8]), (ACTION.to_owned(), vec![0.25; 12])]),
        videos: BTreeMap::from([(EGO.to_owned(), VideoFile { path, stats })]),
        extra: Default::default(),
    };
    (spec, episode)
}

/// Bad episodes and specs are refused with errors naming what is wrong, and the writer stays usable.
#[test]
fn bad_episodes_and_specs_name_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let (spec, good) = toy(dir.path(), "good");
    let mut writer = DatasetWriter::create(dir.path().join("ds"), spec.clone(), false).unwrap();

    let mut short = good.clone();
    short.columns.get_mut(ACTION).unwrap().pop();
    let err = writer.add_episode(short).unwrap_err();
    match &err {
        LerobotWriteError::ColumnLength { feature, expected, got, episode, .. } => {
            assert_eq!((feature.as_str(), *expected, *got, *episode), (ACTION, 12, 11, 0));
        }
        other => panic!("expected ColumnLength, got {other}"),
    }
    let message = err.to_string();
    assert!(message.contains("`action`") && message.contains("11 values, expected 12"), "{message}");

    type Breaker = Box<dyn Fn(&mut EpisodeRecord)>;
    let cases: Vec<(&str, Breaker)> = vec![
        ("no column for feature `observation.state`", Box::new(|e: &mut EpisodeRecord| drop(e.columns.remove(STATE)))),
        (
            "column `extra` is not a float32 feature",
            Box::new(|e: &mut EpisodeRecord| drop(e.columns.insert("extra".into(), vec![0.0; 4]))),
        ),
        (
            "frame 1, value 0: NaN is not finite",
            Box::new(|e: &mut EpisodeRecord| e.columns.get_mut(STATE).unwrap()[2] = f32::NAN),
        ),
        ("no video for feature `observation.images.ego`", Box::new(|e: &mut EpisodeRecord| e.videos.clear())),
        (
            "is not a file",
            Box::new(|e: &mut EpisodeRecord| e.videos.get_mut(EGO).unwrap().path = PathBuf::from("/nonexistent/x.mp4")),
        ),
        (
            "image stats saw no frames",
            Box::new(|e: &mut EpisodeRecord| e.videos.get_mut(EGO).unwrap().stats = ImageStats::new()),
        ),
        ("has no frames", Box::new(|e: &mut EpisodeRecord| e.frames = 0)),
        ("has no task text", Box::new(|e: &mut EpisodeRecord| e.task = " ".into())),
        ("extra field `length`", Box::new(|e: &mut EpisodeRecord| drop(e.extra.insert("length".into(), json!(3))))),
    ];
    for (want, break_it) in cases {
        let mut bad = good.clone();
        break_it(&mut bad);
        let err = writer.add_episode(bad).unwrap_err();
        assert!(matches!(err, LerobotWriteError::Episode { episode: 0, .. }), "{err}");
        assert!(err.to_string().contains(want), "`{err}` should say `{want}`");
    }
    assert_eq!(writer.add_episode(good).unwrap(), 0, "refused episodes leave no trace");
    assert_eq!(writer.finish().unwrap().frames, 4);

    let spec_err = |edit: &dyn Fn(&mut DatasetSpec)| {
        let mut s = spec.clone();
        edit(&mut s);
        DatasetWriter::create(dir.path().join("other"), s, false).unwrap_err().to_string()
    };
    assert!(spec_err(&|s| s.features[1].key = "index".into()).contains("`index` is one of LeRobot's own"));
    assert!(spec_err(&|s| s.features[1].key = STATE.into()).contains("appears twice"));
    assert!(spec_err(&|s| {
        s.features[0].names.pop();
    })
    .contains("dim 2 but 1 names"));
    assert!(spec_err(&|s| s.fps = 0).contains("fps is 0"));
    assert!(spec_err(&|s| s.features[2].key = "a/b".into()).contains("directory name"));
    assert!(!dir.path().join("other.partial").exists(), "a refused spec creates nothing");
}

/// An existing dataset survives a create without `overwrite`; with it, the old one stays readable
/// until `finish` puts the new one in its place. A plain file is never replaced.
#[test]
fn existing_dataset_is_not_clobbered_without_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let (spec, first) = toy(dir.path(), "first");
    let mut writer = DatasetWriter::create(&root, spec.clone(), false).unwrap();
    writer.add_episode(first).unwrap();
    writer.finish().unwrap();
    let info_before = fs::read(root.join("meta/info.json")).unwrap();

    let err = DatasetWriter::create(&root, spec.clone(), false).unwrap_err();
    assert!(matches!(err, LerobotWriteError::Exists { .. }) && err.to_string().contains("pass overwrite"), "{err}");
    assert_eq!(fs::read(root.join("meta/info.json")).unwrap(), info_before);
    assert!(!dir.path().join("ds.partial").exists());

    let (_, second) = toy(dir.path(), "second");
    let mut writer = DatasetWriter::create(&root, spec.clone(), true).unwrap();
    for _ in 0..2 {
        let (_, mut e) = toy(dir.path(), "second");
        e.task = second.task.clone();
        writer.add_episode(e).unwrap();
    }
    assert_eq!(fs::read(root.join("meta/info.json")).unwrap(), info_before, "untouched until finish");
    assert_eq!(read_lerobot_info(&root).unwrap().total_episodes, Some(1));
    writer.finish().unwrap();
    assert_eq!(read_lerobot_info(&root).unwrap().total_episodes, Some(2));
    assert_eq!(read_jsonl(&root.join("meta/tasks.jsonl")), [json!({"task_index": 0, "task": "task second"})]);
    assert!(!dir.path().join("ds.replaced").exists() && !dir.path().join("ds.partial").exists());

    let file = dir.path().join("plain");
    fs::write(&file, "keep me").unwrap();
    let err = DatasetWriter::create(&file, spec.clone(), true).unwrap_err();
    assert!(err.to_string().contains("not a directory"), "{err}");
    assert_eq!(fs::read_to_string(&file).unwrap(), "keep me");

    // An empty directory is not a dataset: it is taken without overwrite.
    let empty = dir.path().join("empty");
    fs::create_dir(&empty).unwrap();
    let (_, e) = toy(dir.path(), "third");
    let mut writer = DatasetWriter::create(&empty, spec, false).unwrap();
    writer.add_episode(e).unwrap();
    writer.finish().unwrap();
    assert!(empty.join("meta/info.json").is_file());
}

/// A failure part way (a bad episode, then the writer dropped; or `finish` with no episodes) leaves
/// no `root`, only `root.partial`, which the next `create` clears.
#[test]
fn failure_midway_leaves_no_root_and_create_cleans_partial() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let partial = dir.path().join("ds.partial");
    let (spec, good) = toy(dir.path(), "a");
    let mut writer = DatasetWriter::create(&root, spec.clone(), false).unwrap();
    assert_eq!(writer.partial_dir(), partial);
    writer.add_episode(good).unwrap();
    let (_, mut bad) = toy(dir.path(), "b");
    bad.videos.get_mut(EGO).unwrap().path = dir.path().join("never-encoded.mp4");
    assert!(writer.add_episode(bad).is_err());
    drop(writer);
    assert!(!root.exists(), "no dataset at root after a failed run");
    assert!(partial.join("data/chunk-000/episode_000000.parquet").is_file(), "the partial work is left for inspection");
    assert!(read_lerobot_info(&root).is_err());

    let writer = DatasetWriter::create(&root, spec.clone(), false).unwrap();
    assert!(!partial.join("data/chunk-000").exists(), "create cleared the stale partial directory");
    let err = writer.finish().unwrap_err();
    assert!(matches!(err, LerobotWriteError::Empty { .. }), "{err}");
    assert!(!root.exists());

    let mut writer = DatasetWriter::create(&root, spec, false).unwrap();
    let (_, c) = toy(dir.path(), "c");
    writer.add_episode(c).unwrap();
    writer.finish().unwrap();
    assert_eq!(list_lerobot_episodes(&root).unwrap(), [0]);
    assert!(!partial.exists());
}

/// The generic column reader on the LeRobot G1 sample (written by LeRobot itself): every column
/// decoded, with the shapes info.json states and the indices LeRobot defines.
#[test]
fn read_lerobot_columns_reads_the_g1_sample() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/humanoid/lerobot_g1_sample");
    let Ok(info) = read_lerobot_info(&root) else {
        eprintln!("skipping: no LeRobot G1 sample at {}", root.display());
        return;
    };
    let cols = read_lerobot_columns(info.episode_path(0).unwrap()).unwrap();
    assert_eq!(cols.rows, 479);
    assert!(cols.other.is_empty(), "{:?}", cols.other);
    let dims: Vec<(&str, usize, usize)> =
        cols.float32.iter().map(|(k, (dim, v))| (k.as_str(), *dim, v.len())).collect();
    assert_eq!(dims, [(ACTION, 26, 479 * 26), (STATE, 26, 479 * 26), ("timestamp", 1, 479)]);
    // Golden value from pyarrow (see tests/humanoid.rs): state[0][0] as float32 bits.
    assert_eq!(cols.float32[STATE].1[0].to_bits(), 0xbf34_00e2);
    assert_eq!(cols.int64["frame_index"], (0..479).collect::<Vec<i64>>());
    assert_eq!(cols.int64["index"], (0..479).collect::<Vec<i64>>());
    assert!(cols.int64["episode_index"].iter().chain(&cols.int64["task_index"]).all(|&v| v == 0));
    assert_eq!(cols.float32["timestamp"].1[1], (1.0f64 / 30.0) as f32);
}

/// The interpreter for the Python check, or `None` (with the reason printed) when it or pyarrow is
/// missing.
fn python_with_pyarrow() -> Option<String> {
    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    match Command::new(&python).args(["-c", "import pyarrow, numpy"]).output() {
        Ok(out) if out.status.success() => Some(python),
        Ok(out) => {
            let why = String::from_utf8_lossy(&out.stderr);
            let why = why.trim().lines().last().unwrap_or("import failed");
            eprintln!("skipping the pyarrow check: `{python}` has no pyarrow/numpy ({why}); set WBWAM_PYTHON");
            None
        }
        Err(e) => {
            eprintln!("skipping the pyarrow check: cannot run `{python}` ({e}); set WBWAM_PYTHON");
            None
        }
    }
}

/// pyarrow, not this crate, opens the written dataset: column types as in the LeRobot G1 sample
/// (when shared data is present), the `huggingface` metadata, values equal to what was given,
/// info.json totals and episode stats recomputed with numpy.
#[test]
fn pyarrow_reads_the_written_dataset_like_lerobot() {
    let Some(python) = python_with_pyarrow() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (root, given) = write_g1_dataset(dir.path());
    let mut first_index = 0;
    let episodes: Vec<Value> = given
        .iter()
        .enumerate()
        .map(|(e, g)| {
            // f32 -> f64 so the JSON numbers are the exact stored values.
            let columns: serde_json::Map<String, Value> = g
                .columns
                .iter()
                .map(|(key, values)| {
                    let dim = values.len() / g.frames;
                    let rows: Vec<Vec<f64>> =
                        values.chunks(dim).map(|r| r.iter().map(|&v| f64::from(v)).collect()).collect();
                    (key.clone(), json!(rows))
                })
                .collect();
            let entry = json!({"episode_index": e, "frames": g.frames, "task_index": g.task_index,
                               "first_index": first_index, "columns": columns});
            first_index += g.frames;
            entry
        })
        .collect();
    let expected = json!({"fps": 30, "float_features": [[STATE, 36], [ACTION, 34], [ENV, 7]], "video_features": [EGO],
                          "total_tasks": 2, "episodes": episodes});
    let expected_path = dir.path().join("expected.json");
    fs::write(&expected_path, serde_json::to_string(&expected).unwrap()).unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/lerobot/check_dataset.py");
    let mut command = Command::new(&python);
    command.arg(&script).arg(&root).arg(&expected_path);
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/humanoid/lerobot_g1_sample");
    if sample.join("data/chunk-000/episode_000000.parquet").is_file() {
        command.arg("--sample").arg(&sample);
    } else {
        eprintln!("no LeRobot G1 sample at {}: types checked against the fixed expectations only", sample.display());
    }
    let out = command.output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "check_dataset.py failed:\n{stdout}\n{stderr}");
    eprintln!("{}", stdout.trim());
    assert!(stdout.contains("all checks passed"), "{stdout}");
}

/// Issue 20 (found by wbwam-fuzz): NaN and infinities in a float32 column written by another tool
/// (the writer here refuses them) are errors naming the file, the row, the column and the value;
/// before, they were returned bit for bit.
#[test]
fn non_finite_floats_are_errors_naming_row_and_column() {
    use parquet::data_type::FloatType;
    use parquet::file::writer::SerializedFileWriter;
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, values: &[f32]| -> PathBuf {
        let path = dir.path().join(name);
        let schema = Arc::new(parquet::schema::parser::parse_message_type("message schema { REQUIRED FLOAT timestamp; }").unwrap());
        let mut w = SerializedFileWriter::new(fs::File::create(&path).unwrap(), schema, Default::default()).unwrap();
        let mut group = w.next_row_group().unwrap();
        let mut column = group.next_column().unwrap().unwrap();
        column.typed::<FloatType>().write_batch(values, None, None).unwrap();
        column.close().unwrap();
        group.close().unwrap();
        w.close().unwrap();
        path
    };
    let good = write("good.parquet", &[0.0, 1.0 / 30.0]);
    assert_eq!(read_lerobot_columns(&good).unwrap().float32["timestamp"].1, [0.0, 1.0 / 30.0]);
    for (value, shown) in [(f32::NAN, "NaN"), (f32::INFINITY, "inf"), (f32::NEG_INFINITY, "-inf")] {
        let path = write("bad.parquet", &[0.0, value]);
        let msg = read_lerobot_columns(&path).unwrap_err().to_string();
        assert!(msg.contains("bad.parquet: row 1, column `timestamp`") && msg.contains(&format!("{shown} is not a finite number")), "{msg}");
    }
}
