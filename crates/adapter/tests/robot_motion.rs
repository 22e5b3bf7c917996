//! The adapter as the corpus's `JointStateAdapter`: checkpoints saved as a training run would, then
//! a humanoid corpus built through `load_adapter`.

use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_adapter::robot_motion::load_adapter;
use wbwam_adapter::train::checkpoint_dir;
use wbwam_adapter::checkpoint::{CheckpointConfig, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
use wbwam_adapter::normalize::Normalizer;
use wbwam_adapter::train::TrainConfig;
use wbwam_corpus::build::build_with_adapters;
use wbwam_corpus::config::CorpusConfig;
use wbwam_corpus::store::Corpus;
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterConfig};
use wbwam_motion::Quat;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::humanoid::{write_unitree_csv, JointStateMotion};

/// An untrained G1 checkpoint saved as a training run would (`RUN/checkpoint`), then a corpus
/// built from one generated Unitree CSV through [`load_adapter`].
#[test]
fn checkpoint_runs_build_a_humanoid_corpus() {
    let tmp = std::env::temp_dir().join(format!("wbwam-humanoid-adapter-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let joints: Vec<String> = RobotSpec::g1().unwrap().model.joint_names().into_iter().map(String::from).collect();
    let d = joints.len();
    let mut store = ParamStore::new();
    let model = Adapter::new(AdapterConfig::paper(d), &mut store);
    model.init(&mut store, 7);
    let dof: Vec<f32> = (0..4 * d).map(|i| (i % 7) as f32 * 0.1).collect();
    let poses: Vec<f32> = (0..4 * 63).map(|i| (i % 5) as f32 * 0.05).collect();
    let checkpoint = AdapterCheckpoint {
        config: CheckpointConfig {
            format: CHECKPOINT_FORMAT.into(),
            format_version: CHECKPOINT_VERSION,
            robot: "g1".into(),
            joint_names: joints.clone(),
            model: model.config,
            train: TrainConfig::default(),
            step: 0,
            pairs: tmp.join("pairs"),
        },
        model,
        store,
        normalizer: Normalizer::from_rows(&dof, d, &poses),
    };
    let run = tmp.join("runs/adapter-g1");
    checkpoint.save(&checkpoint_dir(&run)).unwrap();

    // The run folder and the checkpoint folder both load; anything else is an error.
    for path in [run.clone(), checkpoint_dir(&run)] {
        let adapter = load_adapter(&path).unwrap();
        assert_eq!(adapter.joint_names(), &joints[..]);
        let out = adapter.apply(&dof, 4).unwrap();
        assert_eq!(out, AdapterCheckpoint::apply(&checkpoint, &dof).unwrap(), "the bridge applies the checkpoint");
        assert!(adapter.apply(&dof, 3).is_err(), "a frame count that disagrees is refused");
    }
    assert!(load_adapter(&tmp.join("runs/none")).is_err());

    let frames = 45;
    let motion = JointStateMotion {
        fps: 30.0,
        joint_names: joints.clone(),
        root_pos: Some((0..frames).map(|t| [0.01 * t as f64, 0.0, 0.75]).collect()),
        root_quat: Some(vec![Quat::IDENTITY; frames]),
        dof_pos: (0..frames * d).map(|i| 0.002 * (i / d) as f64).collect(),
        source: Default::default(),
    };
    std::fs::create_dir_all(tmp.join("data")).unwrap();
    write_unitree_csv(tmp.join("data/walk1_subject1.csv"), &motion).unwrap();
    let config = tmp.join("configs/c.toml");
    std::fs::create_dir_all(tmp.join("configs")).unwrap();
    let text = "root = \"../data\"\n[[source]]\nname = \"g1\"\npaths = [\"*.csv\"]\nformat = \"humanoid\"\n\
                robot = \"g1\"\nlayout = \"unitree-csv\"\nfps = 30\nadapter = \"../runs/adapter-g1\"\n";
    std::fs::write(&config, text).unwrap();
    let cfg = CorpusConfig::from_file(&config).unwrap();
    let out = tmp.join("corpus");
    build_with_adapters(&cfg, &config, &out, None, Some(&load_adapter), &|_, _| {}).unwrap();
    let corpus = Corpus::open(&out).unwrap();
    let ids: Vec<(&str, usize)> = corpus.sequences().iter().map(|s| (s.id.as_str(), s.frames)).collect();
    assert_eq!(ids, [("g1/walk1_subject1", frames)], "rejections: {}", corpus.info().rejections);
    std::fs::remove_dir_all(&tmp).unwrap();
}
