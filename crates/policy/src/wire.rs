//! The messages of openpi's policy-server protocol (`openpi/serving/websocket_policy_server.py`,
//! `openpi_client/websocket_client_policy.py`), all binary msgpack_numpy:
//! - server -> client once on connect: the metadata, a map;
//! - client -> server per query: the observation, a map of key -> value (arrays as ndarrays);
//! - server -> client per query: the result, a map holding `"actions"`, a (horizon, dim) float array
//!   (openpi adds `"server_timing"`; other keys are ignored here).
//!
//! A server-side error is a text message (the traceback) followed by a close; see `websocket`.

use rmpv::Value;

use crate::msgpack_numpy::{self, describe, NdArray};
use crate::{ActionChunk, Observation, PolicyError, PolicyMetadata};

/// The key names of the openpi LIBERO example, the default naming of observations and results on the wire.
pub mod keys {
    /// The egocentric RGB image, uint8 (H, W, 3).
    pub const IMAGE: &str = "observation/image";
    /// Proprioception, float32 (n,).
    pub const STATE: &str = "observation/state";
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
            prompt: keys::PROMPT.into(),
            actions: keys::ACTIONS.into(),
        }
    }
}

/// The request message for one observation: a map with the image (if any) as uint8 (H, W, 3), the state
/// as float32 (n,) and the prompt as str, as the LIBERO example builds it in Python.
pub fn encode_observation(obs: &Observation, keys: &WireKeys) -> Result<Vec<u8>, PolicyError> {
    let mut entries = Vec::with_capacity(3);
    if let Some(image) = &obs.image {
        image.check()?;
        let pixels = NdArray::from_u8(vec![image.height, image.width, 3], image.data.clone())?;
        entries.push((Value::from(keys.image.as_str()), msgpack_numpy::encode_ndarray(pixels)));
    }
    let state = NdArray::from_f32(vec![obs.state.len()], &obs.state)?;
    entries.push((Value::from(keys.state.as_str()), msgpack_numpy::encode_ndarray(state)));
    entries.push((Value::from(keys.prompt.as_str()), Value::from(obs.prompt.as_str())));
    Ok(msgpack_numpy::pack(&Value::Map(entries)))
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
    ActionChunk::new(horizon, dim, values)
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
    use crate::RgbImage;

    fn reply(entries: Vec<(Value, Value)>) -> Vec<u8> {
        pack(&Value::Map(entries))
    }

    fn actions(array: NdArray) -> Vec<u8> {
        reply(vec![(Value::from("actions"), encode_ndarray(array))])
    }

    #[test]
    fn observation_message_layout() {
        let obs = Observation {
            image: Some(RgbImage::new(2, 1, vec![1, 2, 3, 4, 5, 6]).expect("image")),
            state: vec![0.5, -1.0, 2.0],
            prompt: "pick up the box".into(),
        };
        let value = unpack(&encode_observation(&obs, &WireKeys::default()).expect("encode")).expect("unpack");
        let Value::Map(entries) = &value else { panic!("not a map: {value}") };
        assert_eq!(key_names(entries), ["observation/image", "observation/state", "prompt"]);
        let image = msgpack_numpy::decode_ndarray(&entries[0].1, "image").expect("decode").expect("ndarray");
        assert_eq!(
            (image.dtype(), image.shape(), image.data()),
            ("|u1", &[1usize, 2, 3][..], &[1u8, 2, 3, 4, 5, 6][..])
        );
        let state = msgpack_numpy::decode_ndarray(&entries[1].1, "state").expect("decode").expect("ndarray");
        assert_eq!((state.dtype(), state.shape()), ("<f4", &[3usize][..]));
        assert_eq!(state.to_f32(), Some(obs.state.clone()));
        assert_eq!(entries[2].1.as_str(), Some("pick up the box"));
        // Observation keys are str, as Python's dict keys are.
        assert!(entries.iter().all(|(k, _)| k.is_str()));

        let blind = Observation { image: None, ..obs };
        let value = unpack(&encode_observation(&blind, &WireKeys::default()).expect("encode")).expect("unpack");
        let Value::Map(entries) = &value else { panic!("not a map") };
        assert_eq!(key_names(entries), ["observation/state", "prompt"]);
    }

    #[test]
    fn observation_with_a_short_image_is_refused() {
        let obs = Observation {
            image: Some(RgbImage { width: 4, height: 4, data: vec![0; 47] }),
            state: vec![],
            prompt: String::new(),
        };
        let err = encode_observation(&obs, &WireKeys::default()).expect_err("47 bytes is not 4x4x3");
        assert!(matches!(err, PolicyError::ImageSize { width: 4, height: 4, len: 47 }), "{err}");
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
