//! Reading `meta/info.json`: the state names in their three forms, the data path template, and
//! the errors of bad metadata, which name the file.

use std::fs;

use serde_json::Value;
use wbwam_lerobot::{read_lerobot_info, LerobotReadError, TemplateError};

/// `observation.state.names` in flat, nested and dict form give the same names; bad forms are
/// errors naming info.json.
#[test]
fn lerobot_info_accepts_flat_nested_and_dict_names() {
    let dir = tempfile::tempdir().unwrap();
    let write_info = |names: Value, shape: u64| {
        let info = serde_json::json!({
            "codebase_version": "v2.1",
            "fps": 50,
            "chunks_size": 1000,
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "features": {"observation.state": {"dtype": "float32", "shape": [shape], "names": names}},
        });
        fs::create_dir_all(dir.path().join("meta")).unwrap();
        fs::write(dir.path().join("meta/info.json"), info.to_string()).unwrap();
        read_lerobot_info(dir.path())
    };
    let names = ["kWaistYaw", "kLeftKnee"];
    let forms = [
        serde_json::json!(names),
        serde_json::json!([names]),
        serde_json::json!([["kWaistYaw"], ["kLeftKnee"]]),
        serde_json::json!({"motors": names}),
    ];
    for form in forms {
        let info = write_info(form.clone(), 2).unwrap_or_else(|e| panic!("{form}: {e}"));
        assert_eq!(info.state_names, names, "{form}");
        assert_eq!(info.fps, 50.0);
        assert_eq!(info.episode_path(1234).unwrap(), dir.path().join("data/chunk-001/episode_001234.parquet"));
    }
    for (bad, shape, needle) in [
        (serde_json::json!({"a": names, "b": names}), 2, "exactly one key"),
        (serde_json::json!(names), 3, "disagrees"),
        (serde_json::json!([1, 2]), 2, "neither a name"),
        (Value::Null, 2, "not a list of names"),
    ] {
        let err = write_info(bad.clone(), shape).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, LerobotReadError::Metadata { .. }), "{bad}: {msg}");
        assert!(msg.contains("info.json") && msg.contains(needle), "{bad}: {msg}");
    }
}


/// A `data_path` template that cannot be filled, and an `info.json` that is not JSON, are typed
/// errors naming info.json, with the messages of the template's problem.
#[test]
fn bad_templates_and_bad_json_are_typed_errors_naming_info_json() {
    let dir = tempfile::tempdir().unwrap();
    fs::create_dir_all(dir.path().join("meta")).unwrap();
    let write_info = |data_path: &str| {
        let info = serde_json::json!({
            "fps": 30,
            "chunks_size": 1000,
            "data_path": data_path,
            "features": {"observation.state": {"dtype": "float32", "shape": [1], "names": ["a"]}},
        });
        fs::write(dir.path().join("meta/info.json"), info.to_string()).unwrap();
        read_lerobot_info(dir.path()).unwrap()
    };
    for (template, needle) in [
        ("data/episode_{episode_index:06d.parquet", "unclosed `{`"),
        ("data/{episode_chunk}/{task}.parquet", "unknown placeholder `{task}`"),
        ("data/episode_{episode_index:>6}.parquet", "unsupported format `{episode_index:>6}`"),
    ] {
        let err = write_info(template).episode_path(0).unwrap_err();
        let msg = err.to_string();
        let typed = match (&err, needle.split(' ').next()) {
            (LerobotReadError::Template { source, .. }, Some(word)) => matches!(
                (source, word),
                (TemplateError::Unclosed { .. }, "unclosed")
                    | (TemplateError::UnknownPlaceholder { .. }, "unknown")
                    | (TemplateError::UnsupportedFormat { .. }, "unsupported")
            ),
            _ => false,
        };
        assert!(typed, "{template}: {err:?}");
        assert!(msg.contains("info.json") && msg.contains(needle) && msg.contains(template), "{template}: {msg}");
    }
    assert_eq!(
        write_info("d/{episode_chunk:03d}/e_{episode_index}.parquet").episode_path(1234).unwrap(),
        dir.path().join("d/001/e_1234.parquet")
    );
    fs::write(dir.path().join("meta/info.json"), "{ not json").unwrap();
    let err = read_lerobot_info(dir.path()).unwrap_err();
    assert!(matches!(err, LerobotReadError::InfoJson { .. }), "{err:?}");
    assert!(err.to_string().contains("info.json: not valid JSON"), "{err}");
}
