//! Tree mutations of JSON and TOML: the text is parsed, one node is replaced, deleted, duplicated
//! or given another type, and the tree is printed back. The mutant stays valid JSON or TOML, so it
//! gets past the parser to the reader's own checks of fields, types, ranges and counts.

use rand::Rng as _;
use serde_json::Value as Json;

use super::{pick, Dict};
use crate::Rng;

/// JSON numbers a reader must not trust: counts past every width, negatives, fractions where
/// integers go, extremes (JSON has no NaN; the text mutations put `NaN` in).
fn json_number(rng: &mut Rng) -> Json {
    match rng.gen_range(0..14) {
        0 => Json::from(0),
        1 => Json::from(-1),
        2 => Json::from(u64::MAX),
        3 => Json::from(i64::MIN),
        4 => Json::from(1u64 << 32),
        5 => Json::from(1.5),
        6 => Json::from(1e308),
        7 => Json::from(-1e308),
        8 => Json::from(5e-324),
        9 => Json::from(999_999_999),
        10 => Json::from(usize::MAX as u64 / 2),
        11 => Json::from(1),
        12 => Json::from(-0.0),
        _ => Json::from(rng.gen_range(-1000..1000)),
    }
}

/// A value of a random type, for retyping a node.
fn json_any(rng: &mut Rng, dict: &Dict) -> Json {
    match rng.gen_range(0..9) {
        0 => Json::Null,
        1 => Json::Bool(rng.gen()),
        2..=3 => json_number(rng),
        4 => Json::String(String::new()),
        5 => Json::String(dict.word(rng).map(|w| String::from_utf8_lossy(w).into_owned()).unwrap_or_default()),
        6 => Json::Array(vec![]),
        7 => Json::Object(Default::default()),
        _ => Json::String("x".repeat(*pick(rng, &[1usize, 300, 70_000]))),
    }
}

/// Every node of `v` as a path of child indices (object members by position).
fn json_paths(v: &Json, path: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    if out.len() > 20_000 {
        return;
    }
    out.push(path.clone());
    let children: Box<dyn Iterator<Item = &Json>> = match v {
        Json::Array(a) => Box::new(a.iter()),
        Json::Object(o) => Box::new(o.values()),
        _ => return,
    };
    for (i, c) in children.enumerate() {
        path.push(i);
        json_paths(c, path, out);
        path.pop();
    }
}

fn json_at<'a>(v: &'a mut Json, path: &[usize]) -> Option<&'a mut Json> {
    let Some((&first, rest)) = path.split_first() else { return Some(v) };
    let child = match v {
        Json::Array(a) => a.get_mut(first)?,
        Json::Object(o) => o.values_mut().nth(first)?,
        _ => return None,
    };
    json_at(child, rest)
}

/// One tree mutation of JSON `text`; false when it does not parse (the caller falls back to text
/// mutations).
pub fn json(rng: &mut Rng, text: &mut Vec<u8>, dict: &Dict) -> bool {
    let Ok(mut root) = serde_json::from_slice::<Json>(text) else { return false };
    let mut paths = Vec::new();
    json_paths(&root, &mut Vec::new(), &mut paths);
    let path = pick(rng, &paths).clone();
    let op = rng.gen_range(0..10);
    if let (0..=1, Some((last, parent))) = (op, path.split_last()) {
        // Delete the node from its parent.
        if let Some(p) = json_at(&mut root, parent) {
            match p {
                Json::Array(a) if *last < a.len() => {
                    a.remove(*last);
                }
                Json::Object(o) => {
                    if let Some(k) = o.keys().nth(*last).cloned() {
                        o.remove(&k);
                    }
                }
                _ => {}
            }
        }
    } else if let Some(node) = json_at(&mut root, &path) {
        match (op, &mut *node) {
            (2..=4, Json::Number(_)) => *node = json_number(rng),
            (2..=4, Json::Array(a)) if !a.is_empty() => {
                // Duplicate an element: mostly once, sometimes many times (lengths vs counts).
                let e = a[rng.gen_range(0..a.len())].clone();
                let times = if rng.gen_bool(0.8) { 1 } else { rng.gen_range(2..2000) };
                a.extend(std::iter::repeat_n(e, times));
            }
            (2..=4, Json::String(s)) => {
                *s = dict.word(rng).map(|w| String::from_utf8_lossy(w).into_owned()).unwrap_or_default();
            }
            (5, Json::Object(o)) => {
                // A member renamed to another key the format uses.
                if let (Some(k), Some(w)) = (o.keys().next().cloned(), dict.word(rng)) {
                    let v = o.remove(&k).unwrap_or(Json::Null);
                    o.insert(String::from_utf8_lossy(w).into_owned(), v);
                }
            }
            (6, _) => {
                let inner = node.take();
                *node = Json::Array(vec![inner]);
            }
            _ => *node = json_any(rng, dict),
        }
    }
    let printed = if rng.gen_bool(0.5) { serde_json::to_vec_pretty(&root) } else { serde_json::to_vec(&root) };
    match printed {
        Ok(p) => {
            *text = p;
            true
        }
        Err(_) => false,
    }
}

/// TOML values a config reader must check: NaN and infinities are valid TOML floats.
fn toml_value(rng: &mut Rng, dict: &Dict) -> toml::Value {
    use toml::Value as T;
    match rng.gen_range(0..16) {
        0 => T::Float(f64::NAN),
        1 => T::Float(f64::INFINITY),
        2 => T::Float(f64::NEG_INFINITY),
        3 => T::Float(1e308),
        4 => T::Float(-0.0),
        5 => T::Float(5e-324),
        6 => T::Integer(0),
        7 => T::Integer(-1),
        8 => T::Integer(i64::MAX),
        9 => T::Integer(i64::MIN),
        10 => T::Integer(1 << 32),
        11 => T::String(String::new()),
        12 => T::String(dict.word(rng).map(|w| String::from_utf8_lossy(w).into_owned()).unwrap_or_default()),
        13 => T::Boolean(rng.gen()),
        14 => T::Array(vec![]),
        _ => T::Float(1e-30),
    }
}

fn toml_paths(v: &toml::Value, path: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    out.push(path.clone());
    let children: Box<dyn Iterator<Item = &toml::Value>> = match v {
        toml::Value::Array(a) => Box::new(a.iter()),
        toml::Value::Table(t) => Box::new(t.values()),
        _ => return,
    };
    for (i, c) in children.enumerate() {
        path.push(i);
        toml_paths(c, path, out);
        path.pop();
    }
}

fn toml_at<'a>(v: &'a mut toml::Value, path: &[usize]) -> Option<&'a mut toml::Value> {
    let Some((&first, rest)) = path.split_first() else { return Some(v) };
    let child = match v {
        toml::Value::Array(a) => a.get_mut(first)?,
        toml::Value::Table(t) => t.iter_mut().nth(first).map(|(_, v)| v)?,
        _ => return None,
    };
    toml_at(child, rest)
}

/// One tree mutation of TOML `text`; false when it does not parse or print back.
pub fn toml(rng: &mut Rng, text: &mut Vec<u8>, dict: &Dict) -> bool {
    let Ok(s) = std::str::from_utf8(text) else { return false };
    let Ok(table) = s.parse::<toml::Table>() else { return false };
    let mut root = toml::Value::Table(table);
    let mut paths = Vec::new();
    toml_paths(&root, &mut Vec::new(), &mut paths);
    let path = pick(rng, &paths).clone();
    let op = rng.gen_range(0..10);
    if let (0..=1, Some((last, parent))) = (op, path.split_last()) {
        match toml_at(&mut root, parent) {
            Some(toml::Value::Array(a)) if *last < a.len() => {
                a.remove(*last);
            }
            Some(toml::Value::Table(t)) => {
                if let Some(k) = t.keys().nth(*last).cloned() {
                    t.remove(&k);
                }
            }
            _ => {}
        }
    } else if let Some(node) = toml_at(&mut root, &path) {
        match (op, &mut *node) {
            (2..=3, toml::Value::Array(a)) if !a.is_empty() => {
                let e = a[rng.gen_range(0..a.len())].clone();
                let times = if rng.gen_bool(0.8) { 1 } else { rng.gen_range(2..200) };
                a.extend(std::iter::repeat_n(e, times));
            }
            (4, toml::Value::Table(t)) => {
                // An unknown key added (configs deny unknown fields) or a known one renamed.
                if let Some(w) = dict.word(rng) {
                    let v = toml_value(rng, dict);
                    t.insert(String::from_utf8_lossy(w).into_owned(), v);
                }
            }
            (_, toml::Value::Table(_)) if path.is_empty() => return false,
            _ => *node = toml_value(rng, dict),
        }
    }
    let toml::Value::Table(t) = root else { return false };
    match toml::to_string(&t) {
        Ok(p) => {
            *text = p.into_bytes();
            true
        }
        Err(_) => false,
    }
}
