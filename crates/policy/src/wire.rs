//! The messages of openpi's policy-server protocol (`openpi/serving/websocket_policy_server.py`,
//! `openpi_client/websocket_client_policy.py`), all binary msgpack_numpy:
//! - server -> client once on connect: the metadata, a map;
//! - client -> server per query: the observation, a map of key -> value (arrays as ndarrays): the image,
//!   the state, the motion history (a key of ours; a request without it is an episode's first step, see
//!   `decode_observation`) and the prompt;
//! - server -> client per query: the result, a map holding `"actions"`, a (horizon, dim) float array
//!   (openpi adds `"server_timing"`; other keys are ignored here).
//!
//! A server-side error is a text message (the traceback) followed by a close; see `websocket`.

use rmpv::Value;

use crate::msgpack_numpy::{self, describe, NdArray};
use crate::{ActionChunk, Observation, PolicyError, PolicyMetadata, RgbImage, StateHistory, HISTORY};

/// The key names of the openpi LIBERO example, the default naming of observations and results on the wire.
pub mod keys {
    /// The egocentric RGB image, uint8 (H, W, 3).
    pub const IMAGE: &str = "observation/image";
    /// Proprioception, float32 (n,).
    pub const STATE: &str = "observation/state";
    /// The motion history, float32 (HISTORY, n): the last 16 states at 30 Hz, oldest first, newest last
    /// (the newest is `observation/state`). Not an openpi key: ours, beside the state.
    pub const STATE_HISTORY: &str = "observation/state_history";
    /// The instruction, a msgpack str.
    pub const PROMPT: &str = "prompt";
    /// The action chunk in the result, float32 or float64 (horizon, dim).
    pub const ACTIONS: &str = "actions";
}

/// The key names one server expects: openpi servers of different training configs name observation
/// fields differently (the DROID config, for one, has its own image keys).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireKeys {
    /// Key of the image.
    pub image: String,
    /// Key of the proprioceptive state.
    pub state: String,
    /// Key of the motion history; `None` leaves it out of requests (for a server that refuses unknown keys)
    /// and ignores it in `decode_observation`, which then fills it as at an episode's first step.
    pub state_history: Option<String>,
    /// Key of the instruction.
    pub prompt: String,
    /// Key of the action chunk in the result.
    pub actions: String,
}

impl Default for WireKeys {
    fn default() -> Self {
        Self {
            image: keys::IMAGE.into(),
            state: keys::STATE.into(),
            state_history: Some(keys::STATE_HISTORY.into()),
            prompt: keys::PROMPT.into(),
            actions: keys::ACTIONS.into(),
        }
    }
}

/// The request message for one observation: a map with the image (if any) as uint8 (H, W, 3), the state
/// as float32 (n,) and the prompt as str, as the LIBERO example builds it in Python, and the motion history
/// as float32 (HISTORY, n) under `keys.state_history` (unless that is `None`). Errors unless the history has
/// HISTORY rows of n values.
pub fn encode_observation(obs: &Observation, keys: &WireKeys) -> Result<Vec<u8>, PolicyError> {
    let mut entries = Vec::with_capacity(4);
    if let Some(image) = &obs.image {
        image.check()?;
        let pixels = NdArray::from_u8(vec![image.height, image.width, 3], image.data.clone())?;
        entries.push((Value::from(keys.image.as_str()), msgpack_numpy::encode_ndarray(pixels)));
    }
    let state = NdArray::from_f32(vec![obs.state.len()], &obs.state)?;
    entries.push((Value::from(keys.state.as_str()), msgpack_numpy::encode_ndarray(state)));
    if let Some(key) = &keys.state_history {
        obs.check_history()?;
        let history = NdArray::from_f32(vec![HISTORY, obs.state.len()], &obs.state_history.concat())?;
        entries.push((Value::from(key.as_str()), msgpack_numpy::encode_ndarray(history)));
    }
    entries.push((Value::from(keys.prompt.as_str()), Value::from(obs.prompt.as_str())));
    Ok(msgpack_numpy::pack(&Value::Map(entries)))
}

/// The observation of a request message, as a server decodes it: `keys.state` a float32 or float64 (n,)
/// ndarray and `keys.prompt` a str (both required), `keys.image` a uint8 (H, W, 3) ndarray (optional), and
/// `keys.state_history` a float32 or float64 (HISTORY, n) ndarray. A request without the history (an
/// older client's, or an episode's first step) gets the state repeated HISTORY times, the rule of
/// `StateHistory` at a reset. Other keys are ignored.
pub fn decode_observation(bytes: &[u8], keys: &WireKeys) -> Result<Observation, PolicyError> {
    let request = msgpack_numpy::unpack(bytes)?;
    let Value::Map(entries) = &request else {
        return Err(PolicyError::NotAMap { what: "observation", found: describe(&request) });
    };
    let array = |key: &str| -> Result<Option<NdArray>, PolicyError> {
        let Some(value) = msgpack_numpy::map_get(entries, key) else { return Ok(None) };
        let array = msgpack_numpy::decode_ndarray(value, key)?
            .ok_or_else(|| PolicyError::NotAnArray { key: key.into(), found: describe(value) })?;
        Ok(Some(array))
    };
    let field = |key: &str, reason: String| PolicyError::ObservationField { key: key.into(), reason };
    let image = match array(&keys.image)? {
        None => None,
        Some(a) => match (a.dtype(), a.shape()) {
            ("|u1", &[height, width, 3]) => Some(RgbImage::new(width, height, a.data().to_vec())?),
            (dtype, shape) => return Err(field(&keys.image, format!("dtype {dtype:?}, shape {shape:?}; expected uint8 (H, W, 3)"))),
        },
    };
    let state = array(&keys.state)?
        .ok_or_else(|| PolicyError::MissingKey { key: keys.state.clone(), present: key_names(entries) })?;
    let state = match (state.shape(), state.to_f32()) {
        (&[_], Some(values)) => finite(&keys.state, &state, values)?,
        (shape, _) => {
            let reason = format!("dtype {:?}, shape {shape:?}; expected float32 or float64 (n,)", state.dtype());
            return Err(field(&keys.state, reason));
        }
    };
    let state_history = match keys.state_history.as_deref() {
        Some(key) => array(key)?.map(|a| history_rows(key, &a, state.len())).transpose()?,
        None => None,
    }
    .unwrap_or_else(|| StateHistory::new(&state).to_rows());
    let prompt = msgpack_numpy::map_get(entries, &keys.prompt)
        .ok_or_else(|| PolicyError::MissingKey { key: keys.prompt.clone(), present: key_names(entries) })?;
    let prompt = prompt.as_str().ok_or_else(|| field(&keys.prompt, format!("{}; expected a str", describe(prompt))))?;
    Ok(Observation { image, state, state_history, prompt: prompt.into() })
}

/// The rows of a wire history: a float (HISTORY, dim) array, dim the state's length.
fn history_rows(key: &str, array: &NdArray, dim: usize) -> Result<Vec<Vec<f32>>, PolicyError> {
    let expected = [HISTORY, dim];
    let values = array.to_f32().ok_or_else(|| PolicyError::ObservationField {
        key: key.into(),
        reason: format!("dtype {:?}; expected float32 or float64", array.dtype()),
    })?;
    if array.shape() != expected {
        return Err(PolicyError::HistoryShape { found: format!("shape {:?}", array.shape()), expected });
    }
    let values = finite(key, array, values)?;
    // Rows by index: `chunks_exact` would refuse the (HISTORY, 0) history of an empty state.
    Ok((0..HISTORY).map(|i| values[i * dim..(i + 1) * dim].to_vec()).collect())
}

/// The keys of a map, for error messages.
fn key_names(entries: &[(Value, Value)]) -> Vec<String> {
    entries
        .iter()
        .map(|(k, _)| match k {
            Value::String(s) => String::from_utf8_lossy(s.as_bytes()).into_owned(),
            Value::Binary(b) => String::from_utf8_lossy(b).into_owned(),
            other => other.to_string(),
        })
        .collect()
}

/// The action chunk of a result message: `actions_key` must hold a float32 or float64 (horizon, dim)
/// ndarray with horizon, dim >= 1; float64 is rounded to f32, integer dtypes are refused.
pub fn decode_actions(bytes: &[u8], actions_key: &str) -> Result<ActionChunk, PolicyError> {
    let reply = msgpack_numpy::unpack(bytes)?;
    let Value::Map(entries) = &reply else {
        return Err(PolicyError::NotAMap { what: "reply", found: describe(&reply) });
    };
    let value = msgpack_numpy::map_get(entries, actions_key)
        .ok_or_else(|| PolicyError::MissingKey { key: actions_key.into(), present: key_names(entries) })?;
    let array = msgpack_numpy::decode_ndarray(value, actions_key)?
        .ok_or_else(|| PolicyError::NotAnArray { key: actions_key.into(), found: describe(value) })?;
    let &[horizon, dim] = array.shape() else {
        return Err(PolicyError::ActionShape { key: actions_key.into(), shape: array.shape().to_vec() });
    };
    if horizon == 0 || dim == 0 {
        return Err(PolicyError::ActionShape { key: actions_key.into(), shape: array.shape().to_vec() });
    }
    let values = array
        .to_f32()
        .ok_or_else(|| PolicyError::ActionDtype { key: actions_key.into(), dtype: array.dtype().into() })?;
    ActionChunk::new(horizon, dim, finite(actions_key, &array, values)?)
}

/// `values` (the f32 elements of `array`) if every one is finite: NaN, the infinities and a float64
/// that overflows f32 are refused where they enter, naming the key, the element and the value sent.
fn finite(key: &str, array: &NdArray, values: Vec<f32>) -> Result<Vec<f32>, PolicyError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(values),
        Some(index) => {
            let value = array.to_f64().map_or(f64::from(values[index]), |sent| sent[index]);
            Err(PolicyError::NonFinite { key: key.into(), index, value })
        }
    }
}

/// The metadata message: a map, converted to JSON values by `msgpack_numpy::to_json`.
pub fn decode_metadata(bytes: &[u8]) -> Result<PolicyMetadata, PolicyError> {
    let value = msgpack_numpy::unpack(bytes)?;
    match msgpack_numpy::to_json(&value, "metadata")? {
        serde_json::Value::Object(fields) => Ok(PolicyMetadata { fields }),
        _ => Err(PolicyError::NotAMap { what: "metadata", found: describe(&value) }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgpack_numpy::{encode_ndarray, encode_scalar, pack, unpack, NpScalar};

    fn reply(entries: Vec<(Value, Value)>) -> Vec<u8> {
        pack(&Value::Map(entries))
    }

    fn actions(array: NdArray) -> Vec<u8> {
        reply(vec![(Value::from("actions"), encode_ndarray(array))])
    }

    /// A history whose rows all differ: states `[t, -t / 2, 10 + t]` for t = 0 (the reset) to `steps`.
    fn history(steps: usize) -> StateHistory {
        let state = |t: usize| [t as f32, -(t as f32) / 2.0, 10.0 + t as f32];
        let mut h = StateHistory::new(&state(0));
        (1..=steps).for_each(|t| h.push(&state(t)));
        h
    }

    #[test]
    fn observation_message_layout() {
        let image = RgbImage::new(2, 1, vec![1, 2, 3, 4, 5, 6]).expect("image");
        let obs = Observation::from_history(Some(image), &history(20), "pick up the box");
        assert_eq!(obs.state, [20.0, -10.0, 30.0]);
        let value = unpack(&encode_observation(&obs, &WireKeys::default()).expect("encode")).expect("unpack");
        let Value::Map(entries) = &value else { panic!("not a map: {value}") };
        assert_eq!(key_names(entries), ["observation/image", "observation/state", "observation/state_history", "prompt"]);
        let image = msgpack_numpy::decode_ndarray(&entries[0].1, "image").expect("decode").expect("ndarray");
        assert_eq!(
            (image.dtype(), image.shape(), image.data()),
            ("|u1", &[1usize, 2, 3][..], &[1u8, 2, 3, 4, 5, 6][..])
        );
        let state = msgpack_numpy::decode_ndarray(&entries[1].1, "state").expect("decode").expect("ndarray");
        assert_eq!((state.dtype(), state.shape()), ("<f4", &[3usize][..]));
        assert_eq!(state.to_f32(), Some(obs.state.clone()));
        let past = msgpack_numpy::decode_ndarray(&entries[2].1, "history").expect("decode").expect("ndarray");
        assert_eq!((past.dtype(), past.shape()), ("<f4", &[16usize, 3][..]));
        // Row-major (16, 3), oldest first: states 5 to 20.
        let rows: Vec<f32> = (5..=20).flat_map(|t| [t as f32, -(t as f32) / 2.0, 10.0 + t as f32]).collect();
        assert_eq!(past.to_f32(), Some(rows));
        assert_eq!(entries[3].1.as_str(), Some("pick up the box"));
        // Observation keys are str, as Python's dict keys are.
        assert!(entries.iter().all(|(k, _)| k.is_str()));

        let blind = Observation { image: None, ..obs.clone() };
        let value = unpack(&encode_observation(&blind, &WireKeys::default()).expect("encode")).expect("unpack");
        let Value::Map(entries) = &value else { panic!("not a map") };
        assert_eq!(key_names(entries), ["observation/state", "observation/state_history", "prompt"]);

        // A server that refuses unknown keys gets the openpi LIBERO layout only.
        let plain = WireKeys { state_history: None, ..WireKeys::default() };
        let value = unpack(&encode_observation(&obs, &plain).expect("encode")).expect("unpack");
        let Value::Map(entries) = &value else { panic!("not a map") };
        assert_eq!(key_names(entries), ["observation/image", "observation/state", "prompt"]);
    }

    #[test]
    fn observation_round_trips_with_its_history() {
        for steps in [0, 3, 15, 40] {
            let image = RgbImage::new(2, 2, (0..12).collect()).expect("image");
            let obs = Observation::from_history(Some(image), &history(steps), format!("after {steps} steps"));
            let bytes = encode_observation(&obs, &WireKeys::default()).expect("encode");
            assert_eq!(decode_observation(&bytes, &WireKeys::default()).expect("decode"), obs, "{steps} steps");
            let blind = Observation { image: None, ..obs };
            let bytes = encode_observation(&blind, &WireKeys::default()).expect("encode");
            assert_eq!(decode_observation(&bytes, &WireKeys::default()).expect("decode"), blind, "{steps} steps");
        }
        // Mid-episode the rows differ, so a round trip that lost or reordered them would show.
        let obs = Observation::from_history(None, &history(3), "");
        assert_eq!(obs.state_history[12], [0.0, 0.0, 10.0]);
        assert_eq!(obs.state_history[13], [1.0, -0.5, 11.0]);
    }

    #[test]
    fn a_request_without_the_history_is_an_episode_start() {
        // As an existing client (openpi's LIBERO example) sends it: no history key, a float32 state.
        let state = [0.25f32, -1.5, 3.0];
        let request = pack(&Value::Map(vec![
            (Value::from("observation/state"), encode_ndarray(NdArray::from_f32(vec![3], &state).expect("f32"))),
            (Value::from("prompt"), Value::from("wave")),
        ]));
        let obs = decode_observation(&request, &WireKeys::default()).expect("decode");
        assert_eq!((obs.image.as_ref(), &obs.state[..], obs.prompt.as_str()), (None, &state[..], "wave"));
        assert_eq!(obs.state_history, vec![state.to_vec(); HISTORY]);
        assert_eq!(obs, Observation::new(None, state.to_vec(), "wave"));

        // Our client told to leave the key out: the server sees the first step of an episode, whatever the
        // history was.
        let plain = WireKeys { state_history: None, ..WireKeys::default() };
        let mid = Observation::from_history(None, &history(30), "go");
        let obs = decode_observation(&encode_observation(&mid, &plain).expect("encode"), &WireKeys::default()).expect("decode");
        assert_eq!((&obs.state, &obs.state_history), (&mid.state, &vec![mid.state.clone(); HISTORY]));
        assert_ne!(obs.state_history, mid.state_history);
        // A server that does not read the key fills it the same way even when it is sent.
        let obs = decode_observation(&encode_observation(&mid, &WireKeys::default()).expect("encode"), &plain).expect("decode");
        assert_eq!(obs.state_history, vec![mid.state.clone(); HISTORY]);

        // A float64 state (numpy's default) is accepted and rounded to f32.
        let request = pack(&Value::Map(vec![
            (Value::from("observation/state"), encode_ndarray(NdArray::from_f64(vec![2], &[0.1, 2.0]).expect("f64"))),
            (Value::from("prompt"), Value::from("")),
        ]));
        let obs = decode_observation(&request, &WireKeys::default()).expect("decode");
        assert_eq!((obs.state.clone(), obs.state_history.len()), (vec![0.1f32, 2.0], HISTORY));
    }

    #[test]
    fn malformed_histories_and_observations_are_refused() {
        let mut obs = Observation::from_history(None, &history(4), "x");
        obs.state_history.pop();
        let err = encode_observation(&obs, &WireKeys::default()).expect_err("15 rows");
        assert!(matches!(&err, PolicyError::HistoryShape { expected: [16, 3], .. }), "{err}");
        assert!(err.to_string().contains("15 rows"), "{err}");
        let mut obs = Observation::from_history(None, &history(4), "x");
        obs.state_history[7].push(1.0);
        let err = encode_observation(&obs, &WireKeys::default()).expect_err("a row of 4");
        assert!(matches!(&err, PolicyError::HistoryShape { expected: [16, 3], .. }), "{err}");
        // The state's length rules: a history of another width is refused too.
        let obs = Observation { state: vec![1.0, 2.0], ..Observation::from_history(None, &history(4), "x") };
        assert!(matches!(encode_observation(&obs, &WireKeys::default()), Err(PolicyError::HistoryShape { .. })));

        let request = |history: Value| {
            pack(&Value::Map(vec![
                (Value::from("observation/state"), encode_ndarray(NdArray::from_f32(vec![2], &[1.0, 2.0]).expect("f32"))),
                (Value::from("observation/state_history"), history),
                (Value::from("prompt"), Value::from("p")),
            ]))
        };
        let keys = WireKeys::default();
        let short = encode_ndarray(NdArray::from_f32(vec![8, 2], &[0.0; 16]).expect("f32"));
        let err = decode_observation(&request(short), &keys).expect_err("8 rows");
        assert!(matches!(&err, PolicyError::HistoryShape { found, expected: [16, 2] } if found == "shape [8, 2]"), "{err}");
        let flat = encode_ndarray(NdArray::from_f32(vec![32], &[0.0; 32]).expect("f32"));
        assert!(matches!(decode_observation(&request(flat), &keys), Err(PolicyError::HistoryShape { .. })));
        let ints = encode_ndarray(NdArray::new("<i4", vec![16, 2], vec![0; 128]).expect("i4"));
        let err = decode_observation(&request(ints), &keys).expect_err("int32");
        assert!(matches!(&err, PolicyError::ObservationField { key, .. } if key == "observation/state_history"), "{err}");
        let list = Value::Array(vec![Value::F64(1.0)]);
        assert!(matches!(decode_observation(&request(list), &keys), Err(PolicyError::NotAnArray { .. })));

        // The other fields: a state is required, an image must be uint8 (H, W, 3), a prompt a str.
        let no_state = pack(&Value::Map(vec![(Value::from("prompt"), Value::from("p"))]));
        assert!(matches!(decode_observation(&no_state, &keys), Err(PolicyError::MissingKey { key, .. }) if key == "observation/state"));
        let grey = pack(&Value::Map(vec![
            (Value::from("observation/image"), encode_ndarray(NdArray::from_u8(vec![2, 2], vec![0; 4]).expect("u8"))),
            (Value::from("observation/state"), encode_ndarray(NdArray::from_f32(vec![1], &[0.0]).expect("f32"))),
            (Value::from("prompt"), Value::from("p")),
        ]));
        let err = decode_observation(&grey, &keys).expect_err("(2, 2) image");
        assert!(matches!(&err, PolicyError::ObservationField { key, .. } if key == "observation/image"), "{err}");
        let numeric_prompt = pack(&Value::Map(vec![
            (Value::from("observation/state"), encode_ndarray(NdArray::from_f32(vec![1], &[0.0]).expect("f32"))),
            (Value::from("prompt"), Value::from(3)),
        ]));
        assert!(matches!(decode_observation(&numeric_prompt, &keys), Err(PolicyError::ObservationField { key, .. }) if key == "prompt"));
        assert!(matches!(decode_observation(&pack(&Value::from(1)), &keys), Err(PolicyError::NotAMap { what: "observation", .. })));
    }

    #[test]
    fn observation_with_a_short_image_is_refused() {
        let obs = Observation {
            image: Some(RgbImage { width: 4, height: 4, data: vec![0; 47] }),
            ..Observation::new(None, vec![], "")
        };
        let err = encode_observation(&obs, &WireKeys::default()).expect_err("47 bytes is not 4x4x3");
        assert!(matches!(err, PolicyError::ImageSize { width: 4, height: 4, len: 47 }), "{err}");
    }

    /// Issue 20 (found by wbwam-fuzz): NaN, infinities and a float64 beyond the f32 range in the
    /// state, the history or the actions are errors naming the key, the element and the value sent.
    #[test]
    fn non_finite_states_histories_and_actions_are_refused() {
        let err = decode_actions(&actions(NdArray::from_f64(vec![1, 2], &[0.0, 1e308]).expect("f64")), "actions").unwrap_err();
        assert!(matches!(err, PolicyError::NonFinite { index: 1, value, .. } if value == 1e308), "{err}");
        let err = decode_actions(&actions(NdArray::from_f32(vec![2, 1], &[f32::NAN, 0.0]).expect("f32")), "actions").unwrap_err();
        assert!(err.to_string().starts_with("actions: element 0 is NaN"), "{err}");

        let keys = WireKeys::default();
        let key = keys.state_history.clone().expect("a history key");
        let request = |state: &[f32], history: &[f32]| {
            pack(&Value::Map(vec![
                (Value::from(keys.state.as_str()), encode_ndarray(NdArray::from_f32(vec![state.len()], state).expect("f32"))),
                (Value::from(key.as_str()), encode_ndarray(NdArray::from_f32(vec![HISTORY, 1], history).expect("f32"))),
                (Value::from(keys.prompt.as_str()), Value::from("")),
            ]))
        };
        let mut rows = vec![0.5; HISTORY];
        assert!(decode_observation(&request(&[0.5], &rows), &keys).is_ok());
        let err = decode_observation(&request(&[f32::INFINITY], &rows), &keys).unwrap_err();
        assert!(matches!(&err, PolicyError::NonFinite { key, index: 0, .. } if *key == keys.state), "{err}");
        rows[3] = f32::NAN;
        let err = decode_observation(&request(&[0.5], &rows), &keys).unwrap_err();
        assert!(matches!(&err, PolicyError::NonFinite { key: k, index: 3, .. } if *k == key), "{err}");
    }

    #[test]
    fn float32_and_float64_actions_decode() {
        let values: Vec<f32> = (0..6).map(|i| i as f32 * 0.5 - 1.0).collect();
        let chunk = decode_actions(&actions(NdArray::from_f32(vec![2, 3], &values).expect("f32")), "actions");
        let chunk = chunk.expect("f32 actions");
        assert_eq!((chunk.horizon(), chunk.dim(), chunk.row(1)), (2, 3, &values[3..6]));

        let wide: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
        let chunk = decode_actions(&actions(NdArray::from_f64(vec![3, 2], &wide).expect("f64")), "actions");
        let chunk = chunk.expect("f64 actions");
        assert_eq!((chunk.horizon(), chunk.dim(), chunk.values()), (3, 2, &values[..]));

        // openpi adds "server_timing"; extra keys are ignored.
        let with_timing = reply(vec![
            (Value::from("server_timing"), Value::Map(vec![(Value::from("infer_ms"), Value::F64(3.0))])),
            (Value::from("actions"), encode_ndarray(NdArray::from_f32(vec![1, 1], &[7.0]).expect("f32"))),
        ]);
        assert_eq!(decode_actions(&with_timing, "actions").expect("decode").values(), &[7.0]);
    }

    #[test]
    fn malformed_replies_give_clear_errors() {
        let err = decode_actions(&pack(&Value::Array(vec![Value::from(1)])), "actions").expect_err("not a map");
        assert!(matches!(&err, PolicyError::NotAMap { what: "reply", .. }), "{err}");
        assert!(err.to_string().contains("an array of 1 items"), "{err}");

        let err = decode_actions(&reply(vec![(Value::from("action"), Value::Nil)]), "actions").expect_err("no actions");
        assert!(matches!(&err, PolicyError::MissingKey { key, present } if key == "actions" && present == &["action"]));

        let nested = reply(vec![(Value::from("actions"), Value::Array(vec![Value::Array(vec![Value::F64(1.0)])]))]);
        let err = decode_actions(&nested, "actions").expect_err("a list, not an ndarray");
        assert!(matches!(&err, PolicyError::NotAnArray { key, .. } if key == "actions"), "{err}");

        let ints = NdArray::new("<i4", vec![1, 2], vec![0; 8]).expect("i4");
        let err = decode_actions(&actions(ints), "actions").expect_err("int32");
        assert!(matches!(&err, PolicyError::ActionDtype { dtype, .. } if dtype == "<i4"), "{err}");
        assert!(err.to_string().contains("<i4"), "{err}");

        let flat = NdArray::from_f32(vec![4], &[0.0; 4]).expect("1-d");
        let err = decode_actions(&actions(flat), "actions").expect_err("1-d");
        assert!(matches!(&err, PolicyError::ActionShape { shape, .. } if shape == &[4]), "{err}");

        let empty = NdArray::from_f32(vec![0, 34], &[]).expect("empty");
        assert!(matches!(decode_actions(&actions(empty), "actions"), Err(PolicyError::ActionShape { .. })));

        // A fixarray of 2 items with none following: truncated.
        assert!(matches!(decode_actions(&[0x92], "actions"), Err(PolicyError::Msgpack { .. })));
    }

    #[test]
    fn custom_action_key() {
        let bytes = reply(vec![(
            Value::from("joint_targets"),
            encode_ndarray(NdArray::from_f32(vec![1, 2], &[1.0, 2.0]).expect("f32")),
        )]);
        assert_eq!(decode_actions(&bytes, "joint_targets").expect("decode").row(0), &[1.0, 2.0]);
    }

    #[test]
    fn metadata_must_be_a_map() {
        let bytes = reply(vec![(Value::from("action_horizon"), encode_scalar(NpScalar::u8(32)))]);
        assert_eq!(decode_metadata(&bytes).expect("metadata").get("action_horizon"), Some(&serde_json::json!(32)));
        let err = decode_metadata(&pack(&Value::from("hello"))).expect_err("a string");
        assert!(matches!(err, PolicyError::NotAMap { what: "metadata", .. }), "{err}");
    }
}
