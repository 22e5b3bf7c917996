//! Humanoid joint-state readers and writers: every layout read on the real shared files
//! (`../shared/data/humanoid`, skipped with a message when absent), generated fixtures in a temp
//! directory for round trips and malformed input, and the joint-name alias rule. Then the two
//! LAFAN1 pairs retargeted and compared with Unitree's own retarget of the same clips.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use npyz::npz::NpzWriter;
use npyz::{DType, WriterBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use wbwam_motion::npz::{NpzError, NpzReader};
use wbwam_motion::rig::RigProfile;
use wbwam_motion::source::{BvhSource, MotionSource};
use wbwam_motion::Quat;
use wbwam_robot::agreement::{agreement, GroupAgreement};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::gmr::IkConfig;
use wbwam_robot::retarget::{human_from_bvh, human_from_canonical, LimitSet, RetargetOptions, Retargeted, Retargeter};
use wbwam_robot::humanoid::{
    canonical_joint_name, read_joint_npz, read_unitree_csv, write_joint_npz, write_unitree_csv,
};
use wbwam_lerobot::{list_lerobot_episodes, read_lerobot_info, LerobotReadError};
use wbwam_robot::lerobot_motion::read_lerobot_episode;
use wbwam_robot::{HumanoidError, JointStateMotion, RobotModel};

/// `shared/data/humanoid`, or `None` (with the reason printed) when this checkout has no shared data.
fn humanoid_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/humanoid");
    if dir.join("manifest.json").is_file() {
        Some(dir)
    } else {
        eprintln!("skipping: no shared humanoid data at {} (only the generated-fixture tests run)", dir.display());
        None
    }
}

/// G1 29-DoF joint names in model order and their URDF limits [lo, hi] in rad, from the URDF in
/// `assets/` via `RobotModel::load`, checked against `shared/robots/joints.json` (generated from the
/// same URDF) so a loader problem cannot loosen the limit checks.
fn g1_joints(humanoid: &Path) -> (Vec<String>, Vec<[f64; 2]>) {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/unitree_g1/g1_29dof_rev_1_0.urdf");
    let model = RobotModel::load(&urdf).unwrap_or_else(|e| panic!("loading the G1 URDF: {e}"));
    let names: Vec<String> = model.joint_names().iter().map(|n| n.to_string()).collect();
    let limits: Vec<[f64; 2]> =
        model.joints.iter().map(|j| j.range.expect("every G1 URDF joint has a limit")).collect();
    let table = humanoid.join("../../robots/joints.json");
    let json: Value = serde_json::from_str(&fs::read_to_string(&table).unwrap()).unwrap();
    let joints = json["robots"]["unitree_g1_29dof"]["joints"].as_array().unwrap();
    let table_names: Vec<&str> = joints.iter().map(|j| j["name"].as_str().unwrap()).collect();
    let table_limits: Vec<[f64; 2]> =
        joints.iter().map(|j| [j["urdf_limit"][0].as_f64().unwrap(), j["urdf_limit"][1].as_f64().unwrap()]).collect();
    assert_eq!(names, table_names, "URDF joint order vs {}", table.display());
    assert_eq!(limits, table_limits, "URDF limits vs {}", table.display());
    (names, limits)
}

/// `(path, frames, fps)` of the manifest entries under `folder/` that are G1 CSVs.
fn manifest_csvs(humanoid: &Path, folder: &str) -> Vec<(String, usize, f64)> {
    let json: Value = serde_json::from_str(&fs::read_to_string(humanoid.join("manifest.json")).unwrap()).unwrap();
    json["files"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|f| {
            let path = f["path"].as_str()?;
            (path.starts_with(&format!("{folder}/")) && path.ends_with(".csv.gz"))
                .then(|| (path.to_owned(), f["frames"].as_u64().unwrap() as usize, f["fps"].as_f64().unwrap()))
        })
        .collect()
}

/// The numbers of the first and last rows of a gzipped CSV, parsed independently of the reader.
fn first_and_last_rows(path: &Path) -> (Vec<f64>, Vec<f64>) {
    let mut text = String::new();
    flate2::read::GzDecoder::new(fs::File::open(path).unwrap()).read_to_string(&mut text).unwrap();
    let parse = |line: &str| line.split(',').map(|v| v.trim().parse::<f64>().unwrap()).collect::<Vec<_>>();
    let lines: Vec<&str> = text.lines().filter(|l| !l.is_empty()).collect();
    (parse(lines[0]), parse(lines[lines.len() - 1]))
}

/// Reads every CSV of `folder` and checks it against the manifest, an independent parse, the
/// pelvis-up convention and the G1 limits, printing each read time.
fn check_unitree_folder(folder: &str, expected_files: usize, fps: f64) {
    let Some(humanoid) = humanoid_dir() else { return };
    let (names, limits) = g1_joints(&humanoid);
    assert_eq!(names.len(), 29);
    let files = manifest_csvs(&humanoid, folder);
    assert_eq!(files.len(), expected_files, "{folder}: manifest entries {files:?}");
    for (rel, frames, manifest_fps) in files {
        assert_eq!(manifest_fps, fps, "{rel}");
        let path = humanoid.join(&rel);
        let start = Instant::now();
        let m = read_unitree_csv(&path, &names, fps).unwrap();
        eprintln!("{rel}: {} frames read in {:.1} ms", m.frames(), start.elapsed().as_secs_f64() * 1e3);
        assert_eq!(m.frames(), frames, "{rel}: frames vs manifest");
        assert_eq!((m.fps, m.dof(), m.joint_names.as_slice()), (fps, 29, names.as_slice()), "{rel}");
        let (pos, quat) = (m.root_pos.as_ref().unwrap(), m.root_quat.as_ref().unwrap());
        assert_eq!((pos.len(), quat.len(), m.dof_pos.len()), (frames, frames, frames * 29), "{rel}");

        // Columns land where the layout says: compare with a naive parse of the first and last row.
        let (first, last) = first_and_last_rows(&path);
        for (t, raw) in [(0, &first), (frames - 1, &last)] {
            assert_eq!(raw.len(), 36, "{rel}");
            assert_eq!(pos[t], [raw[0], raw[1], raw[2]], "{rel} frame {t}: root position");
            let q = quat[t];
            // Stored x, y, z, w; unit to 1e-6 upstream, so normalizing moves no component further.
            for (got, want) in [q.x, q.y, q.z, q.w].iter().zip(&raw[3..7]) {
                assert!((got - want).abs() < 1e-6, "{rel} frame {t}: quaternion {q:?} vs raw {:?}", &raw[3..7]);
            }
            assert_eq!(m.row(t), &raw[7..], "{rel} frame {t}: joints");
        }
        for (t, q) in quat.iter().enumerate() {
            let n = (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
            assert!((n - 1.0).abs() < 1e-12, "{rel} frame {t}: |q| = {n}");
        }
        // Scalar last is right when the pelvis z axis points up (README: median 0.97-1.00).
        let mut up: Vec<f64> = quat.iter().map(|q| q.rotate([0.0, 0.0, 1.0])[2]).collect();
        up.sort_by(f64::total_cmp);
        let median = up[up.len() / 2];
        assert!(median > 0.95, "{rel}: median pelvis z-axis z component {median}");
        // Within the URDF limits, strictly (README: checked with no tolerance).
        for t in 0..frames {
            for (j, (&v, [lo, hi])) in m.row(t).iter().zip(&limits).enumerate() {
                assert!(*lo <= v && v <= *hi, "{rel} frame {t}: {} = {v} outside [{lo}, {hi}]", names[j]);
            }
        }
    }
}

#[test]
fn g1_lafan1_unitree_csvs_match_manifest_layout_and_limits() {
    check_unitree_folder("g1_lafan1_unitree", 5, 30.0);
}

#[test]
fn g1_moves_csvs_match_manifest_layout_and_limits() {
    check_unitree_folder("g1_moves", 6, 60.0);
}

/// Read time of the largest shared CSV (jumps1_subject1, 7334 x 36), best of 5, printed.
#[test]
fn largest_unitree_csv_read_time() {
    let Some(humanoid) = humanoid_dir() else { return };
    let (names, _) = g1_joints(&humanoid);
    let path = humanoid.join("g1_lafan1_unitree/jumps1_subject1.csv.gz");
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        let m = read_unitree_csv(&path, &names, 30.0).unwrap();
        best = best.min(start.elapsed().as_secs_f64());
        assert_eq!(m.frames(), 7334);
    }
    eprintln!("jumps1_subject1.csv.gz (7334 rows x 36): best of 5 reads {:.1} ms", best * 1e3);
}

/// The LeRobot G1 sample: its episode 0 read through info.json's names, values as pyarrow reads them.
#[test]
fn lerobot_sample_reads_names_and_values() {
    let Some(humanoid) = humanoid_dir() else { return };
    let root = humanoid.join("lerobot_g1_sample");
    let info = read_lerobot_info(&root).unwrap();
    assert_eq!((info.fps, info.total_episodes, info.state_names.len()), (30.0, Some(100), 26));
    assert_eq!(info.state_names[0], "kLeftShoulderPitch");
    // info.json promises 100 episodes; only episode 0 is on disk, and that is what is listed.
    assert_eq!(list_lerobot_episodes(&root).unwrap(), [0]);

    let m = read_lerobot_episode(&root, 0).unwrap();
    assert_eq!((m.frames(), m.dof(), m.fps), (479, 26, 30.0));
    assert_eq!(m.joint_names[0], "left_shoulder_pitch_joint");
    assert_eq!(m.joint_names[13], "right_wrist_yaw_joint");
    assert_eq!(m.joint_names[14], "left_hand_pinky_joint");
    assert_eq!(m.joint_names[25], "right_hand_thumb_rotation_joint");
    assert!(m.root_pos.is_none() && m.root_quat.is_none());
    assert!(m.source.ends_with("data/chunk-000/episode_000000.parquet"), "{}", m.source.display());
    // Golden values, obtained with pyarrow 26.0.1 (venv /work/.venv-pyarrow):
    // pq.read_table(path).column('observation.state').to_pylist()[row][col], as float32 bit patterns
    // (struct.pack('<f', v)): [0][0] = -0.7031384706497192, [0][13] = 0.09491506963968277,
    // [100][3] = 1.1911840438842773, [478][25] = 0.11699999868869781.
    let golden = [(0, 0, 0xbf34_00e2_u32), (0, 13, 0x3dc2_62d5), (100, 3, 0x3f98_78b8), (478, 25, 0x3def_9db2)];
    for (t, j, bits) in golden {
        let v = m.row(t)[j];
        assert_eq!(v, f64::from(f32::from_bits(bits)), "frame {t} value {j}");
        assert_eq!((v as f32).to_bits(), bits, "frame {t} value {j}");
    }
    // The 14 arm values are G1 joints 15-28 by name, within their URDF limits (README: checked).
    let (names, limits) = g1_joints(&humanoid);
    assert_eq!(&m.joint_names[..14], &names[15..]);
    for t in 0..m.frames() {
        for (j, (&v, [lo, hi])) in m.row(t)[..14].iter().zip(&limits[15..]).enumerate() {
            assert!(*lo <= v && v <= *hi, "frame {t}: {} = {v} outside [{lo}, {hi}]", names[15 + j]);
        }
    }
    // An episode info.json knows but the copy lacks is an error naming the file and what is there.
    let err = read_lerobot_episode(&root, 1).unwrap_err();
    assert!(matches!(&err, HumanoidError::Lerobot(LerobotReadError::EpisodeNotFound { episode: 1, on_disk, .. }) if on_disk == &[0]), "{err}");
    assert!(err.to_string().contains("episode_000001.parquet"), "{err}");
}

/// The arm-only sample cannot feed a 29-DoF consumer: rejected, naming the 12 leg and 3 waist joints.
#[test]
fn lerobot_sample_select_g1_rejects_missing_legs_and_waist() {
    let Some(humanoid) = humanoid_dir() else { return };
    let (names, _) = g1_joints(&humanoid);
    let m = read_lerobot_episode(humanoid.join("lerobot_g1_sample"), 0).unwrap();
    let err = m.select(&names).unwrap_err();
    let msg = err.to_string();
    let HumanoidError::MissingJoints { missing, path } = &err else { panic!("{err:?}") };
    assert_eq!(missing.as_slice(), &names[..15], "{msg}");
    assert!(path.ends_with("episode_000000.parquet"), "{msg}");
    for leg_or_waist in ["left_hip_pitch_joint", "right_ankle_roll_joint", "waist_yaw_joint", "waist_pitch_joint"] {
        assert!(msg.contains(leg_or_waist), "{msg}");
    }
    assert!(msg.contains("missing 15 required joint(s)"), "{msg}");
    // The arms alone are there, in G1 order.
    let arms = m.select(&names[15..]).unwrap();
    assert_eq!((arms.dof(), arms.frames()), (14, 479));
    assert_eq!(arms.row(200), &m.row(200)[..14]);
    assert!(matches!(arms.require_root(), Err(HumanoidError::MissingRoot { .. })));
}

/// A partial copy of a dataset lists and reads exactly the episode files at their template paths.
#[test]
fn lerobot_partial_copy_lists_and_reads_what_is_on_disk() {
    let Some(humanoid) = humanoid_dir() else { return };
    let sample = humanoid.join("lerobot_g1_sample");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let mut info: Value = serde_json::from_str(&fs::read_to_string(sample.join("meta/info.json")).unwrap()).unwrap();
    // Two episodes per chunk puts episode 3 in chunk-001; the names in the flat form.
    info["chunks_size"] = 2.into();
    let flat = info["features"]["observation.state"]["names"][0].clone();
    info["features"]["observation.state"]["names"] = flat;
    fs::create_dir_all(root.join("meta")).unwrap();
    fs::write(root.join("meta/info.json"), info.to_string()).unwrap();
    let parquet = sample.join("data/chunk-000/episode_000000.parquet");
    for (chunk, name) in [("chunk-001", "episode_000003.parquet"), ("chunk-000", "episode_000003.parquet")] {
        fs::create_dir_all(root.join("data").join(chunk)).unwrap();
        fs::copy(&parquet, root.join("data").join(chunk).join(name)).unwrap();
    }
    fs::write(root.join("data/chunk-001/notes.txt"), "not an episode").unwrap();
    // chunk-000/episode_000003 is not where the template puts episode 3: not listed.
    assert_eq!(list_lerobot_episodes(root).unwrap(), [3]);
    let copy = read_lerobot_episode(root, 3).unwrap();
    let original = read_lerobot_episode(&sample, 0).unwrap();
    assert_eq!((&copy.dof_pos, &copy.joint_names), (&original.dof_pos, &original.joint_names));
    let err = read_lerobot_episode(root, 0).unwrap_err();
    assert!(matches!(&err, HumanoidError::Lerobot(LerobotReadError::EpisodeNotFound { on_disk, .. }) if on_disk == &[3]), "{err}");
}

/// A motion of `t` frames, `d` joints named `j<i>_joint`, random values; with or without a root.
fn random_motion(t: usize, d: usize, with_root: bool, seed: u64) -> JointStateMotion {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut quat = || {
        let q = Quat { w: rng.gen_range(-1.0..1.0), x: rng.gen_range(-1.0..1.0), y: rng.gen_range(-1.0..1.0), z: 0.3 };
        q.normalize()
    };
    let root_quat: Vec<Quat> = (0..t).map(|_| quat()).collect();
    let root_pos = (0..t).map(|i| [i as f64 * 0.01 - 0.3, 1.0 / (i as f64 + 3.0), 0.79 + i as f64 * 1e-7]).collect();
    let dof_pos = (0..t * d).map(|i| ((i as f64) * 0.37).sin() * 2.9 + 1e-9 * i as f64).collect();
    JointStateMotion {
        fps: 29.97,
        joint_names: (0..d).map(|i| format!("j{i}_joint")).collect(),
        root_pos: with_root.then_some(root_pos),
        root_quat: with_root.then_some(root_quat),
        dof_pos,
        source: PathBuf::new(),
    }
}

/// Equal up to the reader's renormalization of the quaternion (a few ulp); everything else exact.
fn assert_same_motion(back: &JointStateMotion, m: &JointStateMotion, what: &str) {
    assert_eq!((back.fps, &back.joint_names, &back.dof_pos), (m.fps, &m.joint_names, &m.dof_pos), "{what}");
    assert_eq!(back.root_pos, m.root_pos, "{what}");
    match (&back.root_quat, &m.root_quat) {
        (None, None) => {}
        (Some(a), Some(b)) => {
            assert_eq!(a.len(), b.len(), "{what}");
            for (p, q) in a.iter().zip(b) {
                let diff = [p.w - q.w, p.x - q.x, p.y - q.y, p.z - q.z].map(f64::abs);
                assert!(diff.iter().all(|&e| e <= 1e-15), "{what}: {p:?} vs {q:?}");
            }
        }
        _ => panic!("{what}: root presence differs"),
    }
}

#[test]
fn unitree_csv_round_trip_plain_and_gzip() {
    let dir = tempfile::tempdir().unwrap();
    let m = random_motion(50, 29, true, 1);
    for name in ["m.csv", "m.csv.gz"] {
        let path = dir.path().join(name);
        write_unitree_csv(&path, &m).unwrap();
        let back = read_unitree_csv(&path, &m.joint_names, m.fps).unwrap();
        assert_same_motion(&back, &m, name);
        assert_eq!(back.source, path);
        let bytes = fs::read(&path).unwrap();
        if name.ends_with(".gz") {
            assert_eq!(&bytes[..2], [0x1f, 0x8b], "{name} is gzip");
        } else {
            // Plain text, 36 columns, quaternion scalar last.
            let text = String::from_utf8(bytes).unwrap();
            let first: Vec<f64> = text.lines().next().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
            let q = m.root_quat.as_ref().unwrap()[0];
            assert_eq!((first.len(), &first[3..7]), (36, &[q.x, q.y, q.z, q.w][..]));
            assert_eq!(text.lines().count(), 50);
        }
    }
    // Overwriting replaces the file and leaves no temp file behind.
    let other = random_motion(3, 29, true, 2);
    write_unitree_csv(dir.path().join("m.csv"), &other).unwrap();
    assert_same_motion(
        &read_unitree_csv(dir.path().join("m.csv"), &other.joint_names, 29.97).unwrap(),
        &other,
        "overwrite",
    );
    let mut entries: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    entries.sort();
    assert_eq!(entries, ["m.csv", "m.csv.gz"]);
    // CRLF line endings read the same.
    let crlf = dir.path().join("crlf.csv");
    fs::write(&crlf, fs::read_to_string(dir.path().join("m.csv")).unwrap().replace('\n', "\r\n")).unwrap();
    assert_same_motion(&read_unitree_csv(&crlf, &other.joint_names, 29.97).unwrap(), &other, "crlf");
    // No root pose, no CSV: rejected before anything is created.
    let arms = random_motion(4, 14, false, 3);
    let err = write_unitree_csv(dir.path().join("arms.csv"), &arms).unwrap_err();
    assert!(matches!(err, HumanoidError::MissingRoot { .. }), "{err}");
    assert!(!dir.path().join("arms.csv").exists());
}

#[test]
fn joint_npz_round_trip_with_and_without_root() {
    let dir = tempfile::tempdir().unwrap();
    for (name, m) in [("full.npz", random_motion(40, 29, true, 4)), ("arms.npz", random_motion(40, 26, false, 5))] {
        let path = dir.path().join(name);
        write_joint_npz(&path, &m).unwrap();
        let back = read_joint_npz(&path).unwrap();
        assert_same_motion(&back, &m, name);
        // The named arrays of the layout; the quaternion stored x, y, z, w.
        let mut r = NpzReader::open(&path).unwrap();
        let mut arrays = r.names();
        arrays.sort();
        if let Some(quat) = &m.root_quat {
            assert_eq!(arrays, ["dof_pos", "fps", "joint_names", "root_pos", "root_rot"]);
            let rot = r.read_f64("root_rot").unwrap();
            assert_eq!(rot.shape, [40, 4]);
            assert_eq!(&rot.data[..4], [quat[0].x, quat[0].y, quat[0].z, quat[0].w]);
        } else {
            assert_eq!(arrays, ["dof_pos", "fps", "joint_names"]);
        }
        assert_eq!(r.read_f64("dof_pos").unwrap().shape, [40, m.dof()]);
    }
    let mut entries: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    entries.sort();
    assert_eq!(entries, ["arms.npz", "full.npz"]);
}

#[test]
fn malformed_unitree_csv_errors_name_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let m = random_motion(3, 29, true, 6);
    let good = dir.path().join("good.csv");
    write_unitree_csv(&good, &m).unwrap();
    let text = fs::read_to_string(&good).unwrap();
    // `text` with field `col` (0-based) of line `line` (0-based) replaced by `value`, or removed.
    let edited = |name: &str, line: usize, col: usize, value: Option<&str>| {
        let lines: Vec<String> = text
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i != line {
                    return l.to_owned();
                }
                let mut fields: Vec<&str> = l.split(',').collect();
                match value {
                    Some(v) => fields[col] = v,
                    None => {
                        fields.remove(col);
                    }
                }
                fields.join(",")
            })
            .collect();
        let path = dir.path().join(name);
        fs::write(&path, lines.join("\n") + "\n").unwrap();
        path
    };
    let read = |path: &Path| read_unitree_csv(path, &m.joint_names, 30.0);

    let err = read(&edited("short.csv", 1, 35, None)).unwrap_err();
    assert!(matches!(err, HumanoidError::ColumnCount { line: 2, found: 35, expected: 36, .. }), "{err}");
    assert!(err.to_string().contains("short.csv:2:"), "{err}");

    let err = read(&edited("bad.csv", 2, 9, Some("1.0x"))).unwrap_err();
    assert!(matches!(&err, HumanoidError::Value { line: 3, column: 10, value, .. } if value == "1.0x"), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("bad.csv:3:") && msg.contains("column 10") && msg.contains("not a number"), "{msg}");

    let err = read(&edited("nan.csv", 0, 7, Some("NaN"))).unwrap_err();
    assert!(matches!(&err, HumanoidError::Value { line: 1, column: 8, value, .. } if value == "NaN"), "{err}");
    assert!(err.to_string().contains("nan.csv:1:") && err.to_string().contains("not a finite"), "{err}");
    let err = read(&edited("inf.csv", 2, 0, Some("-inf"))).unwrap_err();
    assert!(matches!(err, HumanoidError::Value { line: 3, column: 1, .. }), "{err}");

    // A quaternion off unit by 1 % is rejected; by 0.05 % it is normalized.
    let q = m.root_quat.as_ref().unwrap()[1];
    let scaled = |s: f64| [q.x * s, q.y * s, q.z * s, q.w * s].map(|v| v.to_string());
    let mut off = text.lines().map(str::to_owned).collect::<Vec<_>>();
    let set_quat = |lines: &mut Vec<String>, s: f64| {
        let mut fields: Vec<String> = lines[1].split(',').map(str::to_owned).collect();
        fields[3..7].clone_from_slice(&scaled(s));
        lines[1] = fields.join(",");
    };
    set_quat(&mut off, 1.01);
    let path = dir.path().join("quat.csv");
    fs::write(&path, off.join("\n")).unwrap();
    let err = read(&path).unwrap_err();
    assert!(matches!(err, HumanoidError::Value { line: 2, column: 4, .. }), "{err}");
    assert!(err.to_string().contains("norm"), "{err}");
    set_quat(&mut off, 1.0005);
    fs::write(&path, off.join("\n")).unwrap();
    let back = read(&path).unwrap().root_quat.unwrap()[1];
    let n = (back.w * back.w + back.x * back.x + back.y * back.y + back.z * back.z).sqrt();
    assert!((n - 1.0).abs() < 1e-15 && (back.x - q.x).abs() < 1e-15, "{back:?} vs {q:?}");

    // A blank line inside the data is a row with one empty column.
    let blank = dir.path().join("blank.csv");
    let lines: Vec<&str> = text.lines().collect();
    fs::write(&blank, format!("{}\n\n{}\n", lines[0], lines[1])).unwrap();
    assert!(matches!(read(&blank).unwrap_err(), HumanoidError::ColumnCount { line: 2, found: 1, .. }));

    // `.gz` that is not gzip, and gzip cut short.
    let fake = dir.path().join("fake.csv.gz");
    fs::write(&fake, &text).unwrap();
    let err = read(&fake).unwrap_err();
    assert!(matches!(err, HumanoidError::Gzip { .. }) && err.to_string().contains("fake.csv.gz"), "{err}");
    let gz = dir.path().join("cut.csv.gz");
    write_unitree_csv(&gz, &random_motion(500, 29, true, 7)).unwrap();
    let bytes = fs::read(&gz).unwrap();
    fs::write(&gz, &bytes[..bytes.len() / 2]).unwrap();
    let err = read(&gz).unwrap_err();
    assert!(matches!(err, HumanoidError::Gzip { .. }) && err.to_string().contains("cut.csv.gz"), "{err}");

    let err = read(&dir.path().join("absent.csv")).unwrap_err();
    assert!(matches!(err, HumanoidError::Io { .. }) && err.to_string().contains("absent.csv"), "{err}");
}

/// An npz written member by member: `f64` arrays, then `joint_names` when given.
/// Issue 20: a joint value beyond +-100 rad or a root coordinate beyond 1e6 m is refused where it
/// enters (CSV, npz and in memory alike, as every reader ends in `validate`), naming the file, the
/// frame, the joint or axis and the value; +-100 itself is accepted.
#[test]
fn absurd_joint_values_and_root_positions_are_errors_naming_frame_joint_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = random_motion(6, 3, true, 7);
    m.dof_pos[4 * 3 + 1] = 100.0;
    m.dof_pos[2] = -100.0;
    m.validate().unwrap();
    let csv = dir.path().join("m.csv");
    write_unitree_csv(&csv, &m).unwrap();
    read_unitree_csv(&csv, &m.joint_names, m.fps).unwrap();

    m.dof_pos[4 * 3 + 1] = 250.0;
    let msg = m.validate().unwrap_err().to_string();
    assert!(msg.contains("frame 4") && msg.contains("j1_joint") && msg.contains("250"), "{msg}");
    // The writer does not check, so the file holds the value: the reader must refuse it.
    let text = fs::read_to_string(&csv).unwrap().replacen(",100,", ",250,", 1);
    assert!(text.contains(",250,"), "the fixture holds the value as written");
    fs::write(&csv, text).unwrap();
    let msg = read_unitree_csv(&csv, &m.joint_names, m.fps).unwrap_err().to_string();
    assert!(msg.contains("m.csv") && msg.contains("frame 4") && msg.contains("j1_joint") && msg.contains("250"), "{msg}");

    let npz = dir.path().join("m.npz");
    write_raw_npz(&npz, &[("fps", &[], vec![30.0]), ("dof_pos", &[2, 2], vec![0.0, 0.0, 0.0, -1e5])], Some(&["a_joint", "b_joint"]));
    let msg = read_joint_npz(&npz).unwrap_err().to_string();
    assert!(msg.contains("m.npz") && msg.contains("frame 1") && msg.contains("b_joint") && msg.contains("-100000"), "{msg}");

    let mut m = random_motion(3, 2, true, 8);
    m.root_pos.as_mut().unwrap()[2][1] = 2e6;
    let msg = m.validate().unwrap_err().to_string();
    assert!(msg.contains("frame 2") && msg.contains("root position y") && msg.contains("2000000"), "{msg}");
}

fn write_raw_npz(path: &Path, arrays: &[(&str, &[u64], Vec<f64>)], joint_names: Option<&[&str]>) {
    let mut npz = NpzWriter::create(path).unwrap();
    for (name, shape, data) in arrays {
        let mut w =
            npz.array::<f64>(name, Default::default()).unwrap().default_dtype().shape(shape).begin_nd().unwrap();
        w.extend(data.iter().copied()).unwrap();
        w.finish().unwrap();
    }
    if let Some(names) = joint_names {
        let dtype = DType::Plain("<U16".parse().unwrap());
        let builder = npz.array::<str>("joint_names", Default::default()).unwrap();
        let mut w = builder.dtype(dtype).shape(&[names.len() as u64]).begin_nd().unwrap();
        for n in names {
            w.push(n).unwrap();
        }
        w.finish().unwrap();
    }
    npz.zip_writer().finish().unwrap();
}

#[test]
fn joint_npz_missing_and_misshaped_arrays_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let names: &[&str] = &["a_joint", "b_joint"];
    let quat = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let fps = ("fps", &[][..], vec![30.0]);
    let case = |name: &str, arrays: &[(&str, &[u64], Vec<f64>)]| {
        let path = dir.path().join(name);
        write_raw_npz(&path, arrays, Some(names));
        read_joint_npz(&path).unwrap_err()
    };
    let root_pos = ("root_pos", &[2u64, 3][..], vec![0.0; 6]);
    let root_rot = ("root_rot", &[2u64, 4][..], quat.clone());
    let dof = ("dof_pos", &[2u64, 2][..], vec![0.1; 4]);

    let err = case("no_dof.npz", &[fps.clone(), root_pos.clone(), root_rot.clone()]);
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Missing { array, .. }) if array == "dof_pos"), "{err}");
    assert!(err.to_string().contains("no_dof.npz") && err.to_string().contains("dof_pos"), "{err}");

    let err = case("wide.npz", &[fps.clone(), ("dof_pos", &[2, 3], vec![0.0; 6])]);
    assert!(
        matches!(&err, HumanoidError::Npz(NpzError::Shape { array, actual, .. }) if array == "dof_pos" && actual == &[2, 3])
    );
    assert!(err.to_string().contains("(T, 2)"), "{err}");

    let err = case("half_root.npz", &[fps.clone(), dof.clone(), root_rot.clone()]);
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Missing { array, .. }) if array == "root_pos"), "{err}");

    let err = case("long_root.npz", &[fps.clone(), dof.clone(), ("root_pos", &[3, 3], vec![0.0; 9]), root_rot.clone()]);
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Shape { array, .. }) if array == "root_pos"), "{err}");

    let err = case("no_fps.npz", std::slice::from_ref(&dof));
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Missing { array, .. }) if array == "fps"), "{err}");

    let mut bad_quat = quat;
    bad_quat[7] = 2.0;
    let err = case("bad_quat.npz", &[fps.clone(), dof.clone(), root_pos, ("root_rot", &[2, 4], bad_quat)]);
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Malformed { array, .. }) if array == "root_rot"), "{err}");
    assert!(err.to_string().contains("frame 1"), "{err}");

    let path = dir.path().join("no_names.npz");
    write_raw_npz(&path, &[fps, dof], None);
    let err = read_joint_npz(&path).unwrap_err();
    assert!(matches!(&err, HumanoidError::Npz(NpzError::Missing { array, .. }) if array == "joint_names"), "{err}");
}

#[test]
fn select_reorders_and_lists_every_missing_joint() {
    let m = random_motion(4, 3, true, 8);
    let picked = m.select(&["j2_joint", "j0_joint"]).unwrap();
    assert_eq!(picked.joint_names, ["j2_joint", "j0_joint"]);
    for t in 0..4 {
        assert_eq!(picked.row(t), [m.row(t)[2], m.row(t)[0]]);
    }
    assert_eq!(picked.root_pos, m.root_pos);
    assert!(picked.require_root().is_ok());
    let err = m.select(&["j2_joint", "x_joint", "y_joint"]).unwrap_err();
    assert!(matches!(&err, HumanoidError::MissingJoints { missing, .. } if missing == &["x_joint", "y_joint"]));
    let msg = err.to_string();
    assert!(msg.contains("<in-memory motion>") && msg.contains("x_joint, y_joint"), "{msg}");
    // Inconsistent motions are refused by the writers.
    let mut broken = m.clone();
    broken.dof_pos.pop();
    let dir = tempfile::tempdir().unwrap();
    let err = write_joint_npz(dir.path().join("b.npz"), &broken).unwrap_err();
    assert!(matches!(err, HumanoidError::Invalid { .. }), "{err}");
    assert!(!dir.path().join("b.npz").exists());
}

#[test]
fn alias_rule_maps_sdk_lerobot_and_model_spellings() {
    let cases = [
        ("kLeftShoulderPitch", "left_shoulder_pitch_joint"),
        ("LeftShoulderPitch", "left_shoulder_pitch_joint"),
        ("left_shoulder_pitch", "left_shoulder_pitch_joint"),
        ("left_shoulder_pitch_joint", "left_shoulder_pitch_joint"),
        ("kWaistYaw", "waist_yaw_joint"),
        ("kLeftKnee", "left_knee_joint"),
        ("kRightWristYaw", "right_wrist_yaw_joint"),
        ("kLeftHandPinky", "left_hand_pinky_joint"),
        ("kRightHandThumbRotation", "right_hand_thumb_rotation_joint"),
        // A leading k is the SDK prefix only before an uppercase letter.
        ("knee", "knee_joint"),
        ("kneeJoint", "knee_joint"),
        ("LeftKneeJoint", "left_knee_joint"),
        ("Left_Knee", "left_knee_joint"),
        (" left-knee ", "left_knee_joint"),
        ("IMUYaw", "imu_yaw_joint"),
        ("joint3", "joint3_joint"),
        ("waist_yaw_joint", "waist_yaw_joint"),
    ];
    for (raw, want) in cases {
        assert_eq!(canonical_joint_name(raw), want, "{raw:?}");
    }
}

/// GMR's own LAFAN1 path (`bvh_lafan1_to_g1.json`) against Unitree's retarget of the same clip, as
/// the issue measured it with GMR on this machine type: per group (legs, waist, arms), mean |joint
/// difference| in degrees and correlation.
const GMR_ANCHOR: [(&str, [(f64, f64); 3]); 2] = [
    ("dance1_subject1", [(4.2, 0.97), (7.6, 0.85), (13.6, 0.85)]),
    ("walk4_subject1", [(6.9, 0.94), (2.8, 0.87), (9.0, 0.91)]),
];

/// Per-group agreement of a retarget with Unitree's CSV of the same clip, from source frame `first`.
fn against_unitree(humanoid: &Path, clip: &str, spec: &RobotSpec, done: &Retargeted, first: usize) -> Vec<GroupAgreement> {
    let names: Vec<String> = spec.model.joint_names().iter().map(|s| s.to_string()).collect();
    let theirs = read_unitree_csv(&humanoid.join(format!("g1_lafan1_unitree/{clip}.csv.gz")), &names, 30.0).unwrap();
    let ours: Vec<Vec<f64>> = done.states.iter().map(|s| s.q.clone()).collect();
    let theirs: Vec<Vec<f64>> = (0..ours.len()).map(|t| theirs.row(first + t).to_vec()).collect();
    agreement(&names, &ours, &theirs)
}

/// How far a path's (|difference| degrees, correlation) may lie from GMR's.
#[derive(Clone, Copy)]
enum Slack {
    /// Either way: a reproduction of GMR.
    BothWays(f64, f64),
    /// Only the worse way: a guard on a path that may beat GMR.
    WorseBy(f64, f64),
}

impl Slack {
    fn holds(self, ours: &GroupAgreement, (abs, corr): (f64, f64)) -> bool {
        match self {
            Slack::BothWays(a, c) => (ours.mean_abs_deg - abs).abs() <= a && (ours.correlation - corr).abs() <= c,
            Slack::WorseBy(a, c) => ours.mean_abs_deg - abs <= a && corr - ours.correlation <= c,
        }
    }
}

/// The native path with GMR's own settings (its IK ranges, warm start only) is GMR: it lands on the
/// anchor within the anchor's rounding plus a little (measured within 0.07 degrees and 0.008). The
/// canonical path (the default `smplx_to_g1.hip-yaw.json` on the canonical skeleton, the default
/// options) is guarded around the anchor: it beats GMR in 10 of the 12 figures and trails by at most
/// 0.55 degrees (walk4 waist) and 0.010 (dance1 legs). GMR's own `smplx_to_g1.json` on the same path
/// (`--ik-config`) keeps its looser guard: 9 of 12, trailing by at most 0.93 degrees and 0.021.
#[test]
fn lafan1_pairs_retarget_like_gmr() {
    let Some(humanoid) = humanoid_dir() else { return };
    let spec = RobotSpec::g1().unwrap();
    let gmr_smplx = IkConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/gmr/smplx_to_g1.json")).unwrap();
    assert_eq!(spec.smplx_config.stage1.iter().filter(|e| e.robot_body.ends_with("hip_yaw_link")).count(), 2, "the default is the hip-yaw config");
    assert_eq!(gmr_smplx.stage1.iter().filter(|e| e.robot_body.ends_with("hip_roll_link")).count(), 2, "GMR's file tracks the hips on hip_roll_link");
    let gmr_settings = RetargetOptions { limits: LimitSet::IkModel, warm_start_only: true, ..Default::default() };
    let mut failures = Vec::new();
    let mut default_beats = 0;
    for (clip, anchor) in GMR_ANCHOR {
        let bvh_path = humanoid.join(format!("lafan1_human_bvh/{clip}.bvh.gz"));
        let bvh = wbwam_motion::bvh::Bvh::read(&bvh_path).unwrap();
        let native = Retargeter::new(&spec, spec.lafan1_config.as_ref().unwrap(), gmr_settings).run(&human_from_bvh(&bvh, 0.01)).unwrap();
        let loaded = BvhSource { profile: RigProfile::by_name("lafan1"), fps_override: None }.load(&bvh_path, 30.0).unwrap();
        let human = human_from_canonical(&loaded.motion);
        let canonical = Retargeter::new(&spec, &spec.smplx_config, RetargetOptions::default()).run(&human).unwrap();
        let canonical_gmr = Retargeter::new(&spec, &gmr_smplx, RetargetOptions::default()).run(&human).unwrap();
        let paths = [
            ("native, GMR's settings", &native, 0, Slack::BothWays(0.1, 0.01)),
            ("canonical", &canonical, loaded.dropped_leading, Slack::WorseBy(0.7, 0.02)),
            ("canonical, smplx_to_g1", &canonical_gmr, loaded.dropped_leading, Slack::WorseBy(1.0, 0.03)),
        ];
        for (path, done, first, slack) in paths {
            assert_eq!(done.report.limit_violations, 0, "{clip} {path}");
            assert!(done.report.min_sole_height_m >= -1e-9, "{clip} {path}: sole at {}", done.report.min_sole_height_m);
            for (g, (abs, corr)) in against_unitree(&humanoid, clip, &spec, done, first).iter().zip(anchor) {
                println!("{clip} {path:<24} {:<6} {:6.2} / {:.3}   (GMR {abs} / {corr})", g.group, g.mean_abs_deg, g.correlation);
                if !slack.holds(g, (abs, corr)) {
                    failures.push(format!("{clip} {path} {}: {:.2} / {:.3} against GMR's {abs} / {corr}", g.group, g.mean_abs_deg, g.correlation));
                }
                if path == "canonical" {
                    default_beats += usize::from(g.mean_abs_deg < abs) + usize::from(g.correlation > corr);
                }
            }
        }
    }
    assert!(default_beats >= 10, "the default canonical path beats GMR in {default_beats} of the 12 figures, not 10");
    assert!(failures.is_empty(), "agreement with Unitree's retarget off:\n{}", failures.join("\n"));
}
