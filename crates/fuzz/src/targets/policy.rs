//! The policy wire (openpi's msgpack_numpy messages): observations as a server decodes them, action
//! replies and metadata as a client decodes them. The bytes are what a websocket frame carries.

use wbwam_policy::msgpack_numpy::{encode_ndarray, from_json, pack, NdArray};
use wbwam_policy::rmpv::Value;
use wbwam_policy::server::encode_reply;
use wbwam_policy::wire::{decode_actions, decode_metadata, decode_observation, encode_observation};
use wbwam_policy::{ActionChunk, Observation, RgbImage, StateHistory, WireKeys, HISTORY};

use super::{Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;
use crate::mutate::msgpack::KEYS;

/// The policy targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef { name: "policy-obs", entry: "wbwam_policy::wire::decode_observation (the server's request decoder)", make: observation },
        TargetDef { name: "policy-actions", entry: "wbwam_policy::wire::decode_actions (the client's reply decoder)", make: actions },
        TargetDef { name: "policy-metadata", entry: "wbwam_policy::wire::decode_metadata (the client's first-message decoder)", make: metadata },
    ]
}

fn check_observation(o: &Observation) -> Result<(), String> {
    finite::all("state", &o.state)?;
    if o.state_history.len() != HISTORY || o.state_history.iter().any(|r| r.len() != o.state.len()) {
        return Err(format!("inconsistent observation: {} history rows for a state of {}", o.state_history.len(), o.state.len()));
    }
    for (i, row) in o.state_history.iter().enumerate() {
        finite::all(&format!("state_history[{i}]"), row)?;
    }
    if let Some(im) = &o.image {
        im.check().map_err(|e| format!("an accepted image fails its own check(): {e}"))?;
    }
    Ok(())
}

fn check_actions(a: &ActionChunk) -> Result<(), String> {
    finite::all("actions", a.values())?;
    if a.horizon() * a.dim() != a.values().len() {
        return Err("inconsistent action chunk".into());
    }
    Ok(())
}

fn observation(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let keys = WireKeys::default();
    let mut history = StateHistory::new(&[0.1, -0.2, 0.3]);
    for t in 0..5 {
        history.push(&[t as f32 * 0.1, -0.2, 0.3]);
    }
    let image = RgbImage::new(4, 2, (0..24).collect())?;
    let with_image = Observation::from_history(Some(image), &history, "pick up the toy");
    let blind = Observation::new(None, (0..36).map(|i| i as f32 * 0.01).collect(), "walk");
    let mut seeds = vec![
        Seed::one("synthetic observation with image and history", encode_observation(&with_image, &keys)?, Enc::Plain),
        Seed::one("synthetic 36-D observation without image", encode_observation(&blind, &keys)?, Enc::Plain),
    ];
    // An older client's request: no history key.
    let mut old_keys = keys.clone();
    old_keys.state_history = None;
    seeds.push(Seed::one("synthetic observation without history (older client)", encode_observation(&blind, &old_keys)?, Enc::Plain));
    let run = move |input: &[u8]| Verdict::of(decode_observation(input, &keys), check_observation);
    Ok(Box::new(Simple::new(seeds, Kind::Msgpack, KEYS, Box::new(run))))
}

fn actions(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let keys = WireKeys::default();
    let chunk = ActionChunk::new(4, 3, (0..12).map(|i| i as f32 * 0.1).collect())?;
    let reply = encode_reply(&keys, &chunk, 12.5, None, 13.0, Some(20.0));
    let f64_actions = NdArray::from_f64(vec![2, 2], &[0.5, -0.5, 1.0, 2.0])?;
    let plain = pack(&Value::Map(vec![(Value::from("actions"), encode_ndarray(f64_actions))]));
    let seeds = vec![
        Seed::one("synthetic reply (encode_reply)", reply, Enc::Plain),
        Seed::one("synthetic float64 actions", plain, Enc::Plain),
    ];
    let run = move |input: &[u8]| Verdict::of(decode_actions(input, &keys.actions), check_actions);
    Ok(Box::new(Simple::new(seeds, Kind::Msgpack, KEYS, Box::new(run))))
}

fn metadata(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let meta = serde_json::json!({
        "action_horizon": 32, "action_dim": 34, "state_dim": 36, "fps": 30.0, "robot": "g1",
        "keys": {"image": "observation/image", "state": "observation/state"}, "tasks": ["box-transfer", "toy-pickup"], "none": null
    });
    let with_array = Value::Map(vec![
        (Value::from("norm"), encode_ndarray(NdArray::from_f32(vec![3], &[1.0, 2.0, 3.0])?)),
        (Value::from("name"), Value::from("wbwam")),
    ]);
    let seeds = vec![
        Seed::one("synthetic metadata (from_json)", pack(&from_json(&meta)), Enc::Plain),
        Seed::one("synthetic metadata with an ndarray", pack(&with_array), Enc::Plain),
    ];
    let run = |input: &[u8]| Verdict::of(decode_metadata(input), |_| Ok(()));
    Ok(Box::new(Simple::new(seeds, Kind::Msgpack, KEYS, Box::new(run))))
}
