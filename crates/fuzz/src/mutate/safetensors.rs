//! safetensors: the 8-byte header length, the JSON header (dtypes, shapes, `data_offsets`, its
//! padding and hence the data's alignment) and the tensor data (f32 poisoned).

use rand::Rng as _;

use super::{bytes, pick, tree, Dict};
use crate::Rng;

/// A safetensors file split into header text and data; `None` when the length does not fit.
fn split(file: &[u8]) -> Option<(Vec<u8>, Vec<u8>)> {
    let n = u64::from_le_bytes(file.get(..8)?.try_into().ok()?) as usize;
    let end = 8usize.checked_add(n)?;
    (end <= file.len()).then(|| (file[8..end].to_vec(), file[end..].to_vec()))
}

fn join(header: &[u8], data: &[u8], len: u64) -> Vec<u8> {
    let mut out = len.to_le_bytes().to_vec();
    out.extend_from_slice(header);
    out.extend_from_slice(data);
    out
}

/// One mutation of a safetensors file.
pub fn mutate(rng: &mut Rng, file: &mut Vec<u8>, dict: &Dict) {
    let Some((mut header, mut data)) = split(file) else {
        bytes::mutate(rng, file);
        return;
    };
    let mut len = header.len() as u64;
    match rng.gen_range(0..10) {
        0..=3 => {
            // A field of the header: offsets, shapes, dtypes, a tensor removed or duplicated.
            if !tree::json(rng, &mut header, dict) {
                bytes::mutate(rng, &mut header);
            }
            len = header.len() as u64;
        }
        4 => {
            // Offsets made to overlap, reverse or run past the data.
            if let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(&header) {
                if let Some(obj) = v.as_object_mut() {
                    let keys: Vec<String> = obj.keys().filter(|k| *k != "__metadata__").cloned().collect();
                    if !keys.is_empty() {
                        let k = pick(rng, &keys).clone();
                        let a = *pick(rng, &[0u64, 4, 1 << 32, u64::MAX, data.len() as u64, data.len() as u64 + 4]);
                        let b = *pick(rng, &[0u64, 4, 1 << 32, u64::MAX, data.len() as u64, data.len() as u64 + 4]);
                        if let Some(t) = obj.get_mut(&k).and_then(|t| t.as_object_mut()) {
                            t.insert("data_offsets".into(), serde_json::json!([a, b]));
                        }
                    }
                }
                if let Ok(h) = serde_json::to_vec(&v) {
                    header = h;
                    len = header.len() as u64;
                }
            }
        }
        5 => len = bytes::lie_u64(rng, len),
        6 => {
            // Padding: the data's start moves off 4-byte alignment.
            header.extend(std::iter::repeat_n(b' ', rng.gen_range(1..4)));
            len = header.len() as u64;
        }
        7..=8 => bytes::poison_float(rng, &mut data, 4, false),
        _ => bytes::mutate(rng, &mut data),
    }
    *file = join(&header, &data, len);
}
