//! Humanoid joint-state sources end to end, with a fake adapter: generated Unitree CSV and npz
//! files build into a corpus at 30 fps with the robot root as metadata and the take name as the
//! capture id; sequences lacking joints or a root, and malformed files, become rejections.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use wbwam_corpus::build::{build, build_with_adapters, BuildError};
use wbwam_corpus::config::{ConfigError, CorpusConfig, Format};
use wbwam_corpus::humanoid::{AdapterFailure, JointStateAdapter};
use wbwam_corpus::report::StatsTable;
use wbwam_corpus::store::Corpus;
use wbwam_motion::motion::aa_quat;
use wbwam_motion::Quat;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::humanoid::{write_joint_npz, write_unitree_csv, JointStateMotion};

/// A deterministic stand-in for G_e: canonical joint c turns about X by half the angle of its
/// c-th input joint. It reads the G1 joints in reverse model order, so a build that fed it the
/// file's columns without reordering them would give other poses.
struct FakeAdapter {
    joints: Vec<String>,
}

impl FakeAdapter {
    fn g1_reversed() -> FakeAdapter {
        FakeAdapter { joints: g1_joints().into_iter().rev().collect() }
    }
}

impl JointStateAdapter for FakeAdapter {
    fn joint_names(&self) -> &[String] {
        &self.joints
    }

    fn apply(&self, dof: &[f32], frames: usize) -> Result<Vec<f32>, AdapterFailure> {
        let d = self.joints.len();
        assert_eq!(dof.len(), frames * d, "the corpus passes whole frames of the adapter's joints");
        let mut out = vec![0.0f32; frames * 63];
        for (row, pose) in dof.chunks_exact(d).zip(out.chunks_exact_mut(63)) {
            for c in 0..21 {
                pose[3 * c] = 0.5 * row[c];
            }
        }
        Ok(out)
    }
}

fn g1_joints() -> Vec<String> {
    RobotSpec::g1().unwrap().model.joint_names().into_iter().map(String::from).collect()
}

/// Joint j of frame t (fps-independent time, so the 60 fps file halves onto the same curve).
fn dof_value(j: usize, seconds: f64) -> f64 {
    0.02 * j as f64 + 0.15 * seconds
}

/// Robot root at time `seconds`: moving along world X at 0.3 m/s at height 0.8 m, turned +90
/// degrees about the world Z (up) axis.
fn root_pose(seconds: f64) -> ([f64; 3], Quat) {
    let h = std::f64::consts::FRAC_PI_4;
    ([1.0 + 0.3 * seconds, 2.0, 0.8], Quat { w: h.cos(), x: 0.0, y: 0.0, z: h.sin() })
}

/// A G1 motion of `frames` frames at `fps` with the joints `joints` (model names), with or
/// without a root pose.
fn motion(frames: usize, fps: f64, joints: &[String], with_root: bool) -> JointStateMotion {
    let all = g1_joints();
    let mut dof_pos = Vec::new();
    for t in 0..frames {
        dof_pos.extend(joints.iter().map(|n| dof_value(all.iter().position(|a| a == n).unwrap(), t as f64 / fps)));
    }
    let roots: Vec<_> = (0..frames).map(|t| root_pose(t as f64 / fps)).collect();
    JointStateMotion {
        fps,
        joint_names: joints.to_vec(),
        root_pos: with_root.then(|| roots.iter().map(|r| r.0).collect()),
        root_quat: with_root.then(|| roots.iter().map(|r| r.1).collect()),
        dof_pos,
        source: PathBuf::new(),
    }
}

/// `root/configs/corpus.toml` with four humanoid sources over `root/data`, adapter `root/runs/fake`.
fn write_config(root: &Path) -> PathBuf {
    let configs = root.join("configs");
    std::fs::create_dir_all(&configs).unwrap();
    let path = configs.join("corpus.toml");
    let text = r#"
root = "../data"

[[source]]
name = "g1-30"
paths = ["g1_30/*.csv"]
format = "humanoid"
robot = "g1"
layout = "unitree-csv"
fps = 30
adapter = "../runs/fake"

[[source]]
name = "g1-60"
paths = ["g1_60/*.csv.gz"]
format = "humanoid"
robot = "g1"
layout = "unitree-csv"
fps = 60
adapter = "../runs/fake"

[[source]]
name = "g1-npz"
paths = ["npz/*.npz"]
format = "humanoid"
robot = "g1"
layout = "npz"
adapter = "../runs/fake"

[[source]]
name = "g1-lerobot"
paths = ["lerobot/*"]
format = "humanoid"
robot = "g1"
layout = "lerobot"
adapter = "../runs/fake"
"#;
    std::fs::write(&path, text).unwrap();
    path
}

/// The canonical root a robot root pose maps to, worked out by hand: the Z-up world turns back to
/// Y up by -90 degrees about X, so (x, y, z) becomes (x, z, -y); the robot facing world +Y (yawed
/// +90 degrees) faces canonical -Z, which for the SMPL pelvis frame (identity faces +Z, GMR's
/// pelvis offset) is a half turn about the canonical Y (up) axis.
fn expected_root(seconds: f64) -> ([f64; 3], Quat) {
    let (p, _) = root_pose(seconds);
    ([p[0], p[2], -p[1]], Quat::from_axis_angle([0.0, std::f64::consts::PI, 0.0]))
}

#[test]
fn humanoid_sources_build_at_30fps_with_root_metadata_and_report_rejections() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    // A LeRobot "dataset" without meta/info.json: its listing fails, which is a rejection.
    for d in ["g1_30", "g1_60", "npz", "lerobot/no_info/data"] {
        std::fs::create_dir_all(data.join(d)).unwrap();
    }
    let all = g1_joints();
    write_unitree_csv(data.join("g1_30/take_a.csv"), &motion(40, 30.0, &all, true)).unwrap();
    write_unitree_csv(data.join("g1_60/take_b.csv.gz"), &motion(81, 60.0, &all, true)).unwrap();
    write_joint_npz(data.join("npz/full.npz"), &motion(51, 50.0, &all, true)).unwrap();
    let lacking: Vec<String> = all.iter().filter(|n| *n != "left_knee_joint" && *n != "right_elbow_joint").cloned().collect();
    write_joint_npz(data.join("npz/short_joints.npz"), &motion(40, 30.0, &lacking, true)).unwrap();
    write_joint_npz(data.join("npz/rootless.npz"), &motion(40, 30.0, &all, false)).unwrap();
    // A CSV whose line 3 has a field (column 9) that is not a number.
    write_unitree_csv(tmp.path().join("good.csv"), &motion(40, 30.0, &all, true)).unwrap();
    let mut lines: Vec<String> = std::fs::read_to_string(tmp.path().join("good.csv")).unwrap().lines().map(String::from).collect();
    let mut fields: Vec<&str> = lines[2].split(',').collect();
    fields[8] = "abc";
    lines[2] = fields.join(",");
    std::fs::write(data.join("g1_30/broken.csv"), lines.join("\n")).unwrap();

    let cfg_path = write_config(tmp.path());
    let cfg = CorpusConfig::from_file(&cfg_path).unwrap();
    let expected_adapter = tmp.path().join("configs").join("../runs/fake");
    let loads = std::sync::atomic::AtomicUsize::new(0);
    let loader = |p: &Path| -> Result<Arc<dyn JointStateAdapter>, AdapterFailure> {
        loads.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if p != expected_adapter {
            return Err(format!("adapter path {} is not relative to the config file", p.display()).into());
        }
        Ok(Arc::new(FakeAdapter::g1_reversed()))
    };
    let out = tmp.path().join("corpus");
    build_with_adapters(&cfg, &cfg_path, &out, None, Some(&loader), &|_, _| {}).expect("build");
    assert_eq!(loads.load(std::sync::atomic::Ordering::Relaxed), 4, "one adapter per humanoid source");
    let corpus = Corpus::open(&out).unwrap();
    let table = StatsTable::of(&corpus);
    let rendered = table.render();
    print!("{rendered}");

    // Kept sequences: ids, rates, frame counts, capture ids.
    let by_id: BTreeMap<&str, usize> = corpus.sequences().iter().enumerate().map(|(i, s)| (s.id.as_str(), i)).collect();
    assert_eq!(by_id.keys().copied().collect::<Vec<_>>(), ["g1-30/take_a", "g1-60/take_b", "g1-npz/full"]);
    for (id, frames, capture) in [("g1-30/take_a", 40, "take_a"), ("g1-60/take_b", 41, "take_b"), ("g1-npz/full", 31, "full")] {
        let s = &corpus.sequences()[by_id[id]];
        assert_eq!(s.fps, 30.0, "{id}");
        assert_eq!(s.frames, frames, "{id}: 40 frames at 30 fps, 81 at 60 fps -> 41, 51 at 50 fps -> 31");
        assert_eq!(s.capture, capture, "{id}: the capture id is the bare file stem");
        assert!(s.texts.is_empty(), "{id}");
    }

    // Poses: the adapter's output on the reordered joints, sampled at 30 fps; root metadata from
    // the robot root pose.
    for id in ["g1-30/take_a", "g1-60/take_b", "g1-npz/full"] {
        let r = corpus.record(by_id[id]);
        for t in 0..r.motion.frames() {
            let seconds = t as f64 / 30.0;
            let pose = r.motion.pose(t);
            for c in 0..21 {
                // Adapter input c is model joint 28 - c (reversed order).
                let want = 0.5 * dof_value(28 - c, seconds);
                assert!((pose[3 * c] as f64 - want).abs() < 1e-4, "{id} frame {t} joint {c}: {} vs {want}", pose[3 * c]);
                assert!(pose[3 * c + 1].abs() < 1e-6 && pose[3 * c + 2].abs() < 1e-6);
            }
            let (trans, orient) = expected_root(seconds);
            let got = r.motion.root_trans(t);
            for k in 0..3 {
                assert!((got[k] - trans[k]).abs() < 1e-4, "{id} frame {t}: trans {got:?} vs {trans:?}");
            }
            let angle = aa_quat(&r.motion.root_orient[3 * t..]).angle_to(orient);
            assert!(angle < 1e-4, "{id} frame {t}: root orientation off by {angle} rad");
        }
    }

    // The stats table: one row per humanoid source, with its rejections.
    for (name, files, sequences) in [("g1-30", 2, 1), ("g1-60", 1, 1), ("g1-npz", 3, 1), ("g1-lerobot", 1, 0)] {
        let row = &table.sources[name];
        assert_eq!((row.files, row.sequences), (files, sequences), "{name}");
        assert!(rendered.lines().any(|l| l.split_whitespace().next() == Some(name)), "no `{name}` row:\n{rendered}");
    }
    assert_eq!(table.sources["g1-30"].rejections, BTreeMap::from([("unreadable".to_string(), 1)]));
    assert_eq!(
        table.sources["g1-npz"].rejections,
        BTreeMap::from([("missing-joints".to_string(), 1), ("no-root".to_string(), 1)])
    );

    // The rejection report names the missing joints (adapter order) and the bad CSV line.
    let rejections = corpus.info().rejections.as_array().unwrap();
    let find = |file: &str| {
        rejections
            .iter()
            .find(|r| r["file"].as_str().is_some_and(|f| f.ends_with(file)))
            .unwrap_or_else(|| panic!("no rejection for {file}: {rejections:#?}"))
    };
    let short = find("short_joints.npz");
    assert_eq!(short["reason"], "missing-joints", "{short}");
    assert_eq!(short["source"], "g1-npz");
    assert_eq!(short["joints"], serde_json::json!(["right_elbow_joint", "left_knee_joint"]), "{short}");
    assert_eq!(find("rootless.npz")["reason"], "no-root");
    let bad = find("broken.csv");
    assert_eq!(bad["reason"], "unreadable", "{bad}");
    let error = bad["error"].as_str().unwrap();
    let no_info = find("no_info");
    assert_eq!((no_info["reason"].as_str(), no_info["source"].as_str()), (Some("unreadable"), Some("g1-lerobot")));
    assert!(no_info["error"].as_str().unwrap().contains("info.json"), "{no_info}");
    let named = error.contains("broken.csv:3:") && error.contains("column 9") && error.contains("abc");
    assert!(named, "the error names file, line, column and value: {error}");
}

#[test]
fn humanoid_config_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg_path = write_config(tmp.path());
    let cfg = CorpusConfig::from_file(&cfg_path).unwrap();
    assert_eq!(cfg.sources[2].format, Format::Humanoid);

    // No loader: a config error naming the source, before any file is read.
    match build(&cfg, &cfg_path, &tmp.path().join("out"), None, &|_, _| {}) {
        Err(BuildError::Humanoid { source_name, source }) => {
            assert_eq!(source_name, "g1-30");
            let message = source.to_string();
            assert!(message.contains("no adapter loader"), "{message}");
        }
        other => panic!("expected a humanoid config error, got {:?}", other.map(|s| s.sequences)),
    }
    // A loader that fails, and an adapter reading joints the robot lacks.
    let failing = |_: &Path| -> Result<Arc<dyn JointStateAdapter>, AdapterFailure> { Err("no checkpoint here".into()) };
    let err = build_with_adapters(&cfg, &cfg_path, &tmp.path().join("out"), None, Some(&failing), &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("no checkpoint here"), "{err}");
    let foreign = |_: &Path| -> Result<Arc<dyn JointStateAdapter>, AdapterFailure> {
        Ok(Arc::new(FakeAdapter { joints: vec!["left_knee_joint".into(), "tail_joint".into()] }))
    };
    let err = build_with_adapters(&cfg, &cfg_path, &tmp.path().join("out"), None, Some(&foreign), &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("tail_joint") && !err.to_string().contains("left_knee"), "{err}");

    let parse = |body: &str| {
        let text = format!("[[source]]\nname = \"h\"\npaths = [\"*.csv\"]\n{body}");
        CorpusConfig::from_toml(&text, Path::new("t.toml"), Path::new("."))
    };
    let invalid = |body: &str| match parse(body) {
        Err(ConfigError::Invalid { message, .. }) => message,
        other => panic!("{body}: expected an invalid config, got {other:?}"),
    };
    let humanoid = "format = \"humanoid\"\nrobot = \"g1\"\nadapter = \"a\"\n";
    assert!(invalid(&format!("{humanoid}layout = \"unitree-csv\"")).contains("needs fps"));
    assert!(invalid("format = \"humanoid\"\nlayout = \"npz\"\nadapter = \"a\"").contains("needs robot"));
    assert!(invalid("format = \"bvh\"\nrobot = \"g1\"").contains("robot only apply to format = \"humanoid\""));
    assert!(invalid(&format!("{humanoid}layout = \"npz\"\nrig = \"lafan1\"")).contains("rig and mapping"));
    assert!(matches!(parse(&format!("{humanoid}layout = \"npz\"\nadaptor = \"a\"")), Err(ConfigError::Parse { .. })), "unknown field");
    assert!(matches!(parse(&format!("{humanoid}layout = \"csv\"")), Err(ConfigError::Parse { .. })), "unknown layout");
    let ok = parse(&format!("{humanoid}layout = \"npz\"")).unwrap();
    assert_eq!(ok.sources[0].capture, Some(wbwam_corpus::config::CaptureRule::Stem), "humanoid default capture rule");
    let bvh = parse("format = \"bvh\"").unwrap();
    assert_eq!(bvh.sources[0].capture, Some(wbwam_corpus::config::CaptureRule::File), "BVH default unchanged");
}

/// `configs/shared-data-humanoid.toml` on `../shared/data`, humanoid sources only, with the fake
/// adapter standing in for the trained one.
#[test]
fn shared_humanoid_sources() {
    let Some(_) = common::shared_data() else { return };
    let cfg_path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/shared-data-humanoid.toml");
    let mut cfg = CorpusConfig::from_file(&cfg_path).expect("config");
    let base = CorpusConfig::from_file(&cfg_path.with_file_name("shared-data.toml")).unwrap();
    assert_eq!(cfg.sources[..base.sources.len()], base.sources[..], "every shared-data.toml source, unchanged");
    cfg.sources.retain(|s| s.format == Format::Humanoid);
    let names: Vec<&str> = cfg.sources.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["g1-lafan1", "g1-moves", "g1-lerobot"]);
    let loader = |p: &Path| -> Result<Arc<dyn JointStateAdapter>, AdapterFailure> {
        assert!(p.ends_with("configs/../runs/adapter-g1"), "{}", p.display());
        Ok(Arc::new(FakeAdapter::g1_reversed()))
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("humanoid");
    build_with_adapters(&cfg, &cfg_path, &out, None, Some(&loader), &|_, _| {}).expect("build");
    let corpus = Corpus::open(&out).unwrap();
    let table = StatsTable::of(&corpus);
    print!("{}", table.render());
    assert_eq!(table.sources["g1-lafan1"].files, 5);
    assert_eq!(table.sources["g1-moves"].files, 6);
    assert_eq!(table.sources["g1-lerobot"].files, 1, "the one episode on disk");
    let get = |id: &str| corpus.sequences().iter().find(|s| s.id == id).unwrap_or_else(|| panic!("no {id}"));
    let dance = get("g1-lafan1/dance1_subject1");
    assert_eq!((dance.frames, dance.capture.as_str()), (3945, "dance1_subject1"));
    // 442 frames at 60 fps span 441/60 s: 221 frames at 30 fps.
    assert_eq!(get("g1-moves/B_HandsUp").frames, 221);
    let lerobot = &corpus.info().rejections.as_array().unwrap().iter().find(|r| r["source"] == "g1-lerobot").expect("lerobot rejected");
    assert_eq!(lerobot["reason"], "missing-joints", "{lerobot}");
    let missing: Vec<&str> = lerobot["joints"].as_array().unwrap().iter().filter_map(|j| j.as_str()).collect();
    assert_eq!(missing.len(), 15, "legs and waist: {missing:?}");
    assert!(missing.contains(&"left_knee_joint") && missing.contains(&"waist_yaw_joint") && !missing.contains(&"left_elbow_joint"));
    assert!(lerobot["file"].as_str().unwrap().ends_with("episode_000000.parquet"));
}
