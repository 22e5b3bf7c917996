//! LeRobot v2.1 readers: an episode's parquet file and the dataset's `meta/info.json`.

use std::collections::BTreeMap;
use std::path::Path;

use wbwam_lerobot::{
    list_lerobot_episodes, read_lerobot_columns, read_lerobot_info, read_lerobot_state, DatasetSpec, DatasetWriter, EpisodeRecord,
    FeatureSpec, LeRobotColumns, LeRobotInfo, LeRobotState,
};
use wbwam_robot::lerobot_motion::read_lerobot_episode;

use super::robot::check_joint_motion;
use super::{scratch, write_input, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;

/// The LeRobot targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef {
            name: "lerobot-parquet",
            entry: "wbwam_lerobot::read_lerobot_state, wbwam_lerobot::read_lerobot_columns, wbwam_robot::lerobot_motion::read_lerobot_episode (episode 0's parquet)",
            make: parquet,
        },
        TargetDef {
            name: "lerobot-info",
            entry: "wbwam_lerobot::read_lerobot_info, list_lerobot_episodes, read_lerobot_state (meta/info.json)",
            make: info,
        },
    ]
}

/// The relative path of episode 0's parquet file in the fixture (LeRobot's default template).
const EPISODE0: &str = "data/chunk-000/episode_000000.parquet";

/// A small dataset written by the project's writer: 7 state and 7 action values over 6 frames,
/// two episodes.
fn write_fixture(root: &Path) -> anyhow::Result<()> {
    let names: Vec<String> = ["kLeftHipPitch", "kLeftHipRoll", "kLeftHipYaw", "kLeftKnee", "kLeftAnklePitch", "kLeftAnkleRoll", "kWaistYaw"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let spec = DatasetSpec {
        fps: 30,
        robot_type: "unitree_g1".into(),
        features: vec![FeatureSpec::float32("observation.state", names.clone()), FeatureSpec::float32("action", names.clone())],
    };
    let mut w = DatasetWriter::create(root, spec, true)?;
    for e in 0..2 {
        let frames = 6;
        let values: Vec<f32> = (0..frames * names.len()).map(|i| 0.1 * ((i + e) as f32 * 0.3).sin()).collect();
        let mut columns = BTreeMap::new();
        columns.insert("observation.state".to_owned(), values.clone());
        columns.insert("action".to_owned(), values.iter().map(|v| v * 0.5).collect());
        w.add_episode(EpisodeRecord { task: format!("task {e}"), frames, columns, ..Default::default() })?;
    }
    w.finish()?;
    Ok(())
}

fn check_info(i: &LeRobotInfo) -> Result<(), String> {
    finite::positive("fps", i.fps)?;
    if i.chunks_size == 0 {
        return Err("chunks_size 0 accepted".into());
    }
    Ok(())
}

fn check_state(s: &LeRobotState) -> Result<(), String> {
    check_info(&s.info)?;
    finite::all("values", &s.values)?;
    let w = s.info.state_names.len();
    if w > 0 && s.values.len() % w != 0 {
        return Err(format!("inconsistent state: {} values for {w} names", s.values.len()));
    }
    Ok(())
}

fn check_columns(c: &LeRobotColumns) -> Result<(), String> {
    for (name, (dim, values)) in &c.float32 {
        finite::all(&format!("float32[{name}]"), values)?;
        if values.len() != c.rows * dim {
            return Err(format!("inconsistent column {name}: {} values, {} rows of {dim}", values.len(), c.rows));
        }
    }
    for (name, values) in &c.int64 {
        if values.len() != c.rows {
            return Err(format!("inconsistent column {name}: {} values for {} rows", values.len(), c.rows));
        }
    }
    Ok(())
}

/// The mutated file is episode 0 of a copy of the fixture (its `info.json` as written).
fn parquet(setup: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("lerobot-parquet")?;
    let fixture = dir.path().join("fixture");
    write_fixture(&fixture)?;
    let mut seeds = vec![Seed::one("synthetic episode (DatasetWriter)", std::fs::read(fixture.join(EPISODE0))?, Enc::Plain)];
    if let Some(data) = &setup.shared.data {
        let p = data.join("humanoid/lerobot_g1_sample").join(EPISODE0);
        if let Ok(bytes) = std::fs::read(&p) {
            seeds.push(Seed::one("shared humanoid/lerobot_g1_sample episode 0", bytes, Enc::Plain).real());
        }
    }
    let ds = dir.path().join("ds");
    std::fs::create_dir_all(ds.join("meta"))?;
    std::fs::create_dir_all(ds.join("data/chunk-000"))?;
    std::fs::copy(fixture.join("meta/info.json"), ds.join("meta/info.json"))?;
    let path = ds.join(EPISODE0);
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        // The columns reader first: it reads any LeRobot file, whatever info.json says.
        Verdict::of(read_lerobot_columns(&path), check_columns)
            .then(|| Verdict::of(read_lerobot_state(&ds, 0), check_state))
            .then(|| Verdict::of(read_lerobot_episode(&ds, 0), check_joint_motion))
    };
    Ok(Box::new(Simple::new(seeds, Kind::Parquet, &[], Box::new(run))))
}

/// The mutated file is `meta/info.json` of a copy of the fixture (its episode files as written).
fn info(setup: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("lerobot-info")?;
    let fixture = dir.path().join("fixture");
    write_fixture(&fixture)?;
    let mut seeds = vec![Seed::one("synthetic info.json (DatasetWriter)", std::fs::read(fixture.join("meta/info.json"))?, Enc::Plain)];
    if let Some(data) = &setup.shared.data {
        if let Ok(bytes) = std::fs::read(data.join("humanoid/lerobot_g1_sample/meta/info.json")) {
            seeds.push(Seed::one("shared humanoid/lerobot_g1_sample info.json", bytes, Enc::Plain).real());
        }
    }
    let ds = fixture;
    let path = ds.join("meta/info.json");
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_lerobot_info(&ds), check_info)
            .then(|| Verdict::of(list_lerobot_episodes(&ds), |_| Ok(())))
            .then(|| Verdict::of(read_lerobot_state(&ds, 0), check_state))
            .then(|| Verdict::of(read_lerobot_state(&ds, 1), check_state))
    };
    let words = [
        "codebase_version", "robot_type", "total_episodes", "total_frames", "chunks_size", "fps", "data_path", "video_path", "features",
        "observation.state", "action", "names", "shape", "dtype", "motors", "{episode_chunk:03d}", "{episode_index:06d}", "{episode_index}",
        "{video_key}", "../../../etc", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    ];
    Ok(Box::new(Simple::new(seeds, Kind::Json, &words, Box::new(run))))
}
