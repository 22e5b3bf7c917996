//! msgpack_numpy messages: the value tree decoded, one node changed (an ndarray's `shape`, `dtype`
//! or `data`, a key, a type, the nesting depth), and encoded back by an encoder of our own that can
//! also write a lying length into one str, bin, array or map header (the allocation a decoder
//! makes from a length it has not checked against the bytes left).

use rand::Rng as _;
use wbwam_policy::rmpv::Value;

use super::{bytes, pick, Dict};
use crate::Rng;

/// dtype strings for `__ndarray__` maps.
const DTYPES: &[&str] = &["<f4", "<f8", "|u1", "<i8", "<i4", "|O", "<f2", ">f4", ">f8", "<c8", "|b1", "<U3", "V8", "", "float32", "f4", "<f4\0"];

/// Keys of the openpi wire and of msgpack_numpy.
pub const KEYS: &[&str] = &[
    "__ndarray__", "__npgeneric__", "data", "shape", "dtype", "kind", "actions", "observation/state", "observation/image",
    "observation/state_history", "prompt", "server_timing", "policy_timing", "infer_ms",
];

/// Encodes `v`, writing `lie` as the length of the `target`-th length-carrying header (pre-order).
pub fn encode(v: &Value, target: Option<(usize, u64)>) -> Vec<u8> {
    let mut out = Vec::new();
    let mut counter = 0usize;
    write(&mut out, v, target, &mut counter, 0);
    out
}

/// The length to write for the header numbered `*counter`: `lie` when it is the target.
fn len_for(real: usize, target: Option<(usize, u64)>, counter: &mut usize) -> u64 {
    let n = *counter;
    *counter += 1;
    match target {
        Some((t, lie)) if t == n => lie,
        _ => real as u64,
    }
}

/// A header of a sized type: fix form when the (possibly lying) length fits and `fix` is given,
/// else the 8-, 16- or 32-bit forms `markers` (None where the type has no such form).
fn header(out: &mut Vec<u8>, len: u64, fix: Option<(u8, u64)>, markers: [Option<u8>; 3]) {
    if let Some((base, max)) = fix {
        if len <= max {
            out.push(base | len as u8);
            return;
        }
    }
    match markers {
        [Some(m8), _, _] if len <= 0xff => out.extend([m8, len as u8]),
        [_, Some(m16), _] if len <= 0xffff => {
            out.push(m16);
            out.extend((len as u16).to_be_bytes());
        }
        [_, _, Some(m32)] => {
            out.push(m32);
            out.extend((len.min(u32::MAX as u64) as u32).to_be_bytes());
        }
        _ => out.push(0xc1),
    }
}

fn write(out: &mut Vec<u8>, v: &Value, target: Option<(usize, u64)>, counter: &mut usize, depth: usize) {
    match v {
        Value::Nil => out.push(0xc0),
        Value::Boolean(b) => out.push(if *b { 0xc3 } else { 0xc2 }),
        Value::Integer(i) => {
            if let Some(u) = i.as_u64() {
                if u < 128 {
                    out.push(u as u8);
                } else {
                    out.push(0xcf);
                    out.extend(u.to_be_bytes());
                }
            } else if let Some(s) = i.as_i64() {
                if s >= -32 {
                    out.push(s as i8 as u8);
                } else {
                    out.push(0xd3);
                    out.extend(s.to_be_bytes());
                }
            }
        }
        Value::F32(f) => {
            out.push(0xca);
            out.extend(f.to_be_bytes());
        }
        Value::F64(f) => {
            out.push(0xcb);
            out.extend(f.to_be_bytes());
        }
        Value::String(s) => {
            let b = s.as_bytes();
            let len = len_for(b.len(), target, counter);
            header(out, len, Some((0xa0, 31)), [Some(0xd9), Some(0xda), Some(0xdb)]);
            out.extend_from_slice(b);
        }
        Value::Binary(b) => {
            let len = len_for(b.len(), target, counter);
            header(out, len, None, [Some(0xc4), Some(0xc5), Some(0xc6)]);
            out.extend_from_slice(b);
        }
        Value::Array(items) => {
            let len = len_for(items.len(), target, counter);
            header(out, len, Some((0x90, 15)), [None, Some(0xdc), Some(0xdd)]);
            for item in items {
                write(out, item, target, counter, depth + 1);
            }
        }
        Value::Map(entries) => {
            let len = len_for(entries.len(), target, counter);
            header(out, len, Some((0x80, 15)), [None, Some(0xde), Some(0xdf)]);
            for (k, val) in entries {
                write(out, k, target, counter, depth + 1);
                write(out, val, target, counter, depth + 1);
            }
        }
        Value::Ext(kind, data) => {
            let len = len_for(data.len(), target, counter);
            header(out, len, None, [Some(0xc7), Some(0xc8), Some(0xc9)]);
            out.push(*kind as u8);
            out.extend_from_slice(data);
        }
    }
}

/// Number of length-carrying headers of `v` (the targets of a length lie).
fn headers(v: &Value) -> usize {
    match v {
        Value::String(_) | Value::Binary(_) | Value::Ext(..) => 1,
        Value::Array(items) => 1 + items.iter().map(headers).sum::<usize>(),
        Value::Map(entries) => 1 + entries.iter().map(|(k, v)| headers(k) + headers(v)).sum::<usize>(),
        _ => 0,
    }
}

/// Pre-order paths to every node (map entries: `2i` the key, `2i + 1` the value).
fn paths(v: &Value, path: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    out.push(path.clone());
    match v {
        Value::Array(items) => {
            for (i, c) in items.iter().enumerate() {
                path.push(i);
                paths(c, path, out);
                path.pop();
            }
        }
        Value::Map(entries) => {
            for (i, (k, c)) in entries.iter().enumerate() {
                path.push(2 * i);
                paths(k, path, out);
                path.pop();
                path.push(2 * i + 1);
                paths(c, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[usize]) -> Option<&'a mut Value> {
    let Some((&first, rest)) = path.split_first() else { return Some(v) };
    let child = match v {
        Value::Array(items) => items.get_mut(first)?,
        Value::Map(entries) => {
            let (k, val) = entries.get_mut(first / 2)?;
            if first % 2 == 0 { k } else { val }
        }
        _ => return None,
    };
    at(child, rest)
}

/// An integer for a shape entry or any integer node.
fn int(rng: &mut Rng) -> Value {
    match rng.gen_range(0..9) {
        0 => Value::from(0),
        1 => Value::from(1),
        2 => Value::from(-1),
        3 => Value::from(u64::MAX),
        4 => Value::from(1u64 << 32),
        5 => Value::from(1u64 << 62),
        6 => Value::from(i64::MIN),
        7 => Value::from(16),
        _ => Value::from(rng.gen_range(0..100)),
    }
}

/// One mutation of an encoded message; bytes that do not decode get byte mutations.
pub fn mutate(rng: &mut Rng, msg: &mut Vec<u8>, dict: &Dict) {
    let Ok(mut root) = wbwam_policy::msgpack_numpy::unpack(msg) else {
        bytes::mutate(rng, msg);
        return;
    };
    let op = rng.gen_range(0..14);
    if op == 0 {
        // A length lie in one header.
        let n = headers(&root);
        if n > 0 {
            let t = rng.gen_range(0..n);
            let lie = *pick(rng, &[0u64, 1, 2, 15, 16, 255, 256, 65535, 65536, 1 << 31, u32::MAX as u64]);
            *msg = encode(&root, Some((t, lie)));
            return;
        }
    }
    if op == 1 {
        // Deep nesting around the message (recursive decoders and converters).
        // Written as bytes (`0x91` is an array of one), not built as a tree: encoding a tree
        // 100 000 deep would overflow this harness's own stack.
        let depth = *pick(rng, &[10usize, 200, 2000, 100_000]);
        let mut out = vec![0x91u8; depth];
        out.extend(encode(&root, None));
        *msg = out;
        return;
    }
    let mut all = Vec::new();
    paths(&root, &mut Vec::new(), &mut all);
    let path = pick(rng, &all).clone();
    let Some(node) = at(&mut root, &path) else { return };
    match (op, &mut *node) {
        (2..=4, Value::Integer(_)) => *node = int(rng),
        (2..=3, Value::Array(items)) if items.iter().all(|i| i.is_u64() || i.is_i64()) => {
            // A shape: an entry changed, added or removed.
            match rng.gen_range(0..3) {
                0 if !items.is_empty() => {
                    let i = rng.gen_range(0..items.len());
                    items[i] = int(rng);
                }
                1 => items.push(int(rng)),
                _ => {
                    items.pop();
                }
            }
        }
        (2..=5, Value::Binary(b)) => match rng.gen_range(0..4) {
            0 => bytes::poison_float(rng, b, 4, false),
            1 => bytes::poison_float(rng, b, 8, false),
            2 => {
                let keep = if b.is_empty() { 0 } else { rng.gen_range(0..b.len()) };
                b.truncate(keep);
            }
            _ => bytes::mutate(rng, b),
        },
        (4..=6, Value::String(_)) => {
            let s = if rng.gen_bool(0.5) { *pick(rng, DTYPES) } else { *pick(rng, KEYS) };
            *node = Value::from(s);
        }
        (7, Value::String(s)) => {
            if let Some(w) = dict.word(rng) {
                *s = String::from_utf8_lossy(w).into_owned().into();
            }
        }
        (8, Value::Map(entries)) if !entries.is_empty() => {
            // An entry removed or duplicated (duplicate keys).
            let i = rng.gen_range(0..entries.len());
            if rng.gen_bool(0.5) {
                entries.remove(i);
            } else {
                let e = entries[i].clone();
                entries.push(e);
            }
        }
        (9, Value::F64(f)) => *f = *pick(rng, &[f64::NAN, f64::INFINITY, -1e308, 0.0]),
        (9, Value::F32(f)) => *f = *pick(rng, &[f32::NAN, f32::INFINITY, -3e38, 0.0]),
        (10, _) => {
            // Another type in its place.
            *node = match rng.gen_range(0..7) {
                0 => Value::Nil,
                1 => Value::from(true),
                2 => Value::Binary(b"<f4".to_vec()),
                3 => Value::from("x"),
                4 => Value::Array(vec![]),
                5 => Value::Map(vec![]),
                _ => Value::F64(f64::NAN),
            };
        }
        (11, Value::Binary(b)) => {
            // Data much longer than the shape says.
            let n = *pick(rng, &[4usize, 64, 4096]);
            b.extend(std::iter::repeat_n(0u8, n));
        }
        _ => {
            let mut raw = encode(&root, None);
            bytes::mutate(rng, &mut raw);
            *msg = raw;
            return;
        }
    }
    *msg = encode(&root, None);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn sample() -> Value {
        Value::Map(vec![
            (Value::from("actions"), Value::Map(vec![
                (Value::from("__ndarray__"), Value::from(true)),
                (Value::from("data"), Value::Binary(vec![0; 300])),
                (Value::from("dtype"), Value::from("<f4")),
                (Value::from("shape"), Value::Array(vec![Value::from(3), Value::from(25)])),
            ])),
            (Value::from("long"), Value::from("x".repeat(70_000))),
            (Value::from("n"), Value::from(-7)),
            (Value::from("big"), Value::from(u64::MAX)),
            (Value::from("f"), Value::F64(0.5)),
            (Value::from("list"), Value::Array((0..20).map(Value::from).collect())),
        ])
    }

    #[test]
    fn the_encoder_round_trips_and_lies_in_one_header() {
        let v = sample();
        let bytes = encode(&v, None);
        assert_eq!(wbwam_policy::msgpack_numpy::unpack(&bytes).unwrap(), v);
        // A lie in the first header (the top map's count) changes the message and no longer parses.
        let lying = encode(&v, Some((0, 1 << 31)));
        assert_eq!(lying.len(), bytes.len() + 4);
        assert!(wbwam_policy::msgpack_numpy::unpack(&lying).is_err());
    }

    #[test]
    fn mutations_change_the_message() {
        let mut rng = crate::Rng::seed_from_u64(1);
        let seed = encode(&sample(), None);
        let dict = Dict::default();
        let changed = (0..200)
            .filter(|_| {
                let mut m = seed.clone();
                mutate(&mut rng, &mut m, &dict);
                m != seed
            })
            .count();
        assert!(changed > 150, "{changed} of 200 mutants differ");
    }
}
