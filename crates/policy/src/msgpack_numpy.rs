//! The msgpack_numpy convention of openpi_client (`openpi_client/msgpack_numpy.py`): plain msgpack, except
//! that a numpy array travels as the map
//! `{b"__ndarray__": True, b"data": <raw C-order bytes>, b"dtype": dtype.str, b"shape": [dims]}`
//! and a numpy scalar as `{b"__npgeneric__": True, b"data": obj.item(), b"dtype": dtype.str}`.
//! Python's msgpack packs `bytes` as msgpack bin and `str` as msgpack str, so the marker keys and `data`
//! are bin, `dtype` (e.g. `"<f4"`, `"|u1"`) is str, `shape` an array of integers. This module writes exactly
//! that and, reading, also takes str where bin is expected (what packers without a bin type produce).

use rmpv::Value;

use crate::PolicyError;

/// Marker key of an encoded array.
const NDARRAY: &str = "__ndarray__";
/// Marker key of an encoded scalar.
const NPGENERIC: &str = "__npgeneric__";
/// Field: the raw bytes of an array, or the `.item()` value of a scalar.
const DATA: &str = "data";
/// Field: numpy's dtype string (`dtype.str`).
const DTYPE: &str = "dtype";
/// Field: the array's shape.
const SHAPE: &str = "shape";

/// A numpy array as it travels: numpy's dtype string, the shape and the raw C-order bytes, checked to agree.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NdArray {
    dtype: String,
    /// `dtype`, parsed.
    spec: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl NdArray {
    /// An array from numpy's dtype string (`"<f4"`, `"|u1"`, ...), its shape and its bytes; errors unless the
    /// dtype parses and `data.len()` is the element count times the item size.
    pub fn new(dtype: impl Into<String>, shape: Vec<usize>, data: Vec<u8>) -> Result<Self, PolicyError> {
        let dtype = dtype.into();
        let reject = |reason: String| PolicyError::InvalidArray {
            dtype: dtype.clone(),
            shape: shape.clone(),
            bytes: data.len(),
            reason,
        };
        let spec = Dtype::parse(&dtype).ok_or_else(|| reject("not a numpy dtype string".into()))?;
        let count = shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .ok_or_else(|| reject("the element count overflows".into()))?;
        if count.checked_mul(spec.itemsize) != Some(data.len()) {
            return Err(reject(format!("{count} elements of {} bytes expected", spec.itemsize)));
        }
        Ok(Self { dtype, spec, shape, data })
    }

    /// A little-endian float32 (`"<f4"`) array.
    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Result<Self, PolicyError> {
        Self::new("<f4", shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// A little-endian float64 (`"<f8"`) array.
    pub fn from_f64(shape: Vec<usize>, values: &[f64]) -> Result<Self, PolicyError> {
        Self::new("<f8", shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// A uint8 (`"|u1"`) array, e.g. an (H, W, 3) image.
    pub fn from_u8(shape: Vec<usize>, data: Vec<u8>) -> Result<Self, PolicyError> {
        Self::new("|u1", shape, data)
    }

    /// numpy's dtype string, as sent.
    pub fn dtype(&self) -> &str {
        &self.dtype
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The raw bytes, C order, in the dtype's byte order.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The elements as f32 for float32 and float64 arrays (float64 rounded to nearest), in either byte
    /// order; `None` for every other dtype, integers included.
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        let spec = Some(self.spec).filter(Dtype::is_float)?;
        Some(self.data.chunks_exact(spec.itemsize).map(|b| spec.read(b) as f32).collect())
    }

    /// The elements as f64 for every numeric dtype (bool, signed and unsigned integers of 1 to 8 bytes,
    /// float32, float64), in either byte order; `None` otherwise (float16, complex, strings, ...).
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        let spec = Some(self.spec).filter(Dtype::is_numeric)?;
        Some(self.data.chunks_exact(spec.itemsize).map(|b| spec.read(b)).collect())
    }
}

/// A parsed numpy dtype string: byte order, kind letter and item size, e.g. `"<f4"`, `"|u1"`, `">i8"`,
/// `"<U5"` (5 UCS-4 characters, 20 bytes), `"<M8[ns]"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dtype {
    big_endian: bool,
    kind: u8,
    itemsize: usize,
}

impl Dtype {
    /// Parses `dtype.str`; `None` if it is not of numpy's form.
    fn parse(s: &str) -> Option<Self> {
        let (&order, rest) = s.as_bytes().split_first()?;
        // numpy writes '<', '>' or '|' (no byte order); '=' (native) is taken as little-endian, the
        // byte order of every host openpi runs on.
        let big_endian = match order {
            b'<' | b'|' | b'=' => false,
            b'>' => true,
            _ => return None,
        };
        let (&kind, rest) = rest.split_first()?;
        if !kind.is_ascii_alphabetic() {
            return None;
        }
        let digits = rest.iter().take_while(|c| c.is_ascii_digit()).count();
        let (count, unit) = rest.split_at(digits);
        // Only datetime kinds carry a unit suffix such as "[ns]".
        if !(unit.is_empty() || (unit.starts_with(b"[") && unit.ends_with(b"]"))) {
            return None;
        }
        let n: usize = std::str::from_utf8(count).ok()?.parse().ok()?;
        let itemsize = if kind == b'U' { n.checked_mul(4)? } else { n };
        Some(Self { big_endian, kind, itemsize })
    }

    /// float32 or float64.
    fn is_float(&self) -> bool {
        self.kind == b'f' && matches!(self.itemsize, 4 | 8)
    }

    /// Readable by `read`.
    fn is_numeric(&self) -> bool {
        match self.kind {
            b'b' => self.itemsize == 1,
            b'i' | b'u' => matches!(self.itemsize, 1 | 2 | 4 | 8),
            _ => self.is_float(),
        }
    }

    /// One element (`bytes.len() == itemsize`) of a numeric dtype as f64.
    fn read(&self, bytes: &[u8]) -> f64 {
        let mut le = [0u8; 8];
        le[..bytes.len()].copy_from_slice(bytes);
        if self.big_endian {
            le[..bytes.len()].reverse();
        }
        let bits = u64::from_le_bytes(le);
        match (self.kind, self.itemsize) {
            (b'f', 4) => f64::from(f32::from_bits(bits as u32)),
            (b'f', _) => f64::from_bits(bits),
            (b'i', size) => {
                // Sign-extend from `size` bytes.
                let shift = 64 - 8 * size as u32;
                (((bits << shift) as i64) >> shift) as f64
            }
            (b'u', _) => bits as f64,
            _ => f64::from(u8::from(bits != 0)),
        }
    }
}

/// A numpy scalar as it travels: numpy's dtype string and the Python value of `.item()`, so a float32
/// scalar's value is a msgpack float64, an integer scalar's an integer, a bool's a boolean.
#[derive(Debug, Clone, PartialEq)]
pub struct NpScalar {
    /// numpy's dtype string, e.g. `"<f4"`.
    pub dtype: String,
    /// The `.item()` value.
    pub value: Value,
}

impl NpScalar {
    /// A `np.float32` scalar.
    pub fn f32(x: f32) -> Self {
        Self { dtype: "<f4".into(), value: Value::F64(f64::from(x)) }
    }

    /// A `np.float64` scalar.
    pub fn f64(x: f64) -> Self {
        Self { dtype: "<f8".into(), value: Value::F64(x) }
    }

    /// A `np.uint8` scalar.
    pub fn u8(x: u8) -> Self {
        Self { dtype: "|u1".into(), value: Value::from(x) }
    }
}

/// A marker or field key, as Python's `bytes` packs it: msgpack bin.
fn bin_key(key: &str) -> Value {
    Value::Binary(key.as_bytes().to_vec())
}

/// The msgpack_numpy map of an array, fields in openpi's order.
pub fn encode_ndarray(array: NdArray) -> Value {
    let shape = array.shape.iter().map(|&d| Value::from(d as u64)).collect();
    Value::Map(vec![
        (bin_key(NDARRAY), Value::Boolean(true)),
        (bin_key(DATA), Value::Binary(array.data)),
        (bin_key(DTYPE), Value::from(array.dtype)),
        (bin_key(SHAPE), Value::Array(shape)),
    ])
}

/// The msgpack_numpy map of a scalar, fields in openpi's order.
pub fn encode_scalar(scalar: NpScalar) -> Value {
    Value::Map(vec![
        (bin_key(NPGENERIC), Value::Boolean(true)),
        (bin_key(DATA), scalar.value),
        (bin_key(DTYPE), Value::from(scalar.dtype)),
    ])
}

/// The bytes of a bin or str value.
fn bytes_of(value: &Value) -> Option<&[u8]> {
    match value {
        Value::Binary(b) => Some(b),
        Value::String(s) => Some(s.as_bytes()),
        _ => None,
    }
}

/// The value under `key` in a map's entries, the key being msgpack str or bin.
pub fn map_get<'a>(entries: &'a [(Value, Value)], key: &str) -> Option<&'a Value> {
    entries.iter().find(|(k, _)| bytes_of(k) == Some(key.as_bytes())).map(|(_, v)| v)
}

/// The dtype field of a marked map.
fn dtype_field<'a>(entries: &'a [(Value, Value)], key: &str) -> Result<&'a str, PolicyError> {
    map_get(entries, DTYPE).and_then(bytes_of).and_then(|b| std::str::from_utf8(b).ok()).ok_or_else(|| {
        PolicyError::MalformedArray { key: key.into(), detail: "no dtype string under \"dtype\"".into() }
    })
}

/// The array encoded in `value`: `Ok(None)` if `value` is not a map marked `__ndarray__`, an error naming
/// `key` (where the value was found, for the message) if it is marked but malformed.
pub fn decode_ndarray(value: &Value, key: &str) -> Result<Option<NdArray>, PolicyError> {
    let Value::Map(entries) = value else { return Ok(None) };
    if map_get(entries, NDARRAY).is_none() {
        return Ok(None);
    }
    let malformed = |detail: String| PolicyError::MalformedArray { key: key.into(), detail };
    let data = map_get(entries, DATA).and_then(bytes_of).ok_or_else(|| malformed("no bytes under \"data\"".into()))?;
    let dtype = dtype_field(entries, key)?;
    let shape = match map_get(entries, SHAPE) {
        Some(Value::Array(dims)) => dims.iter().map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok())).collect(),
        _ => None,
    }
    .ok_or_else(|| malformed("no array of non-negative integers under \"shape\"".into()))?;
    NdArray::new(dtype, shape, data.to_vec()).map(Some).map_err(|e| malformed(e.to_string()))
}

/// The scalar encoded in `value`: `Ok(None)` if `value` is not a map marked `__npgeneric__`, an error naming
/// `key` if it is marked but malformed.
pub fn decode_scalar(value: &Value, key: &str) -> Result<Option<NpScalar>, PolicyError> {
    let Value::Map(entries) = value else { return Ok(None) };
    if map_get(entries, NPGENERIC).is_none() {
        return Ok(None);
    }
    let value = map_get(entries, DATA)
        .ok_or_else(|| PolicyError::MalformedArray { key: key.into(), detail: "no value under \"data\"".into() })?;
    let dtype = dtype_field(entries, key)?;
    Ok(Some(NpScalar { dtype: dtype.into(), value: value.clone() }))
}

/// The msgpack bytes of a value.
pub fn pack(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, value).expect("writing msgpack into a Vec cannot fail");
    out
}

/// The one msgpack value that `bytes` holds (trailing bytes are an error, as in Python's `unpackb`).
pub fn unpack(bytes: &[u8]) -> Result<Value, PolicyError> {
    let mut rest = bytes;
    let value = rmpv::decode::read_value(&mut rest).map_err(|e| PolicyError::Msgpack { detail: e.to_string() })?;
    if !rest.is_empty() {
        return Err(PolicyError::Msgpack { detail: format!("{} trailing bytes after the value", rest.len()) });
    }
    Ok(value)
}

/// A JSON number, or null for NaN and infinities (JSON has none).
fn json_float(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x).map_or(serde_json::Value::Null, serde_json::Value::Number)
}

/// The JSON form of a decoded value (for metadata): maps become objects (keys as UTF-8, lossily), bin
/// becomes an array of byte values, an ndarray becomes `{"dtype", "shape", "data": [numbers] or null}`,
/// a numpy scalar its value, NaN and infinities null. `key` names the value in errors.
pub fn to_json(value: &Value, key: &str) -> Result<serde_json::Value, PolicyError> {
    use serde_json::Value as Json;
    Ok(match value {
        Value::Nil => Json::Null,
        Value::Boolean(b) => Json::Bool(*b),
        Value::Integer(i) => i.as_u64().map(Json::from).or_else(|| i.as_i64().map(Json::from)).unwrap_or(Json::Null),
        Value::F32(x) => json_float(f64::from(*x)),
        Value::F64(x) => json_float(*x),
        Value::String(s) => Json::String(String::from_utf8_lossy(s.as_bytes()).into_owned()),
        Value::Binary(b) => Json::Array(b.iter().map(|&x| Json::from(x)).collect()),
        Value::Array(items) => Json::Array(
            items.iter().enumerate().map(|(i, v)| to_json(v, &format!("{key}[{i}]"))).collect::<Result<_, _>>()?,
        ),
        Value::Map(entries) => {
            if let Some(array) = decode_ndarray(value, key)? {
                serde_json::json!({
                    "dtype": array.dtype(),
                    "shape": array.shape(),
                    "data": array.to_f64().map(|v| v.into_iter().map(json_float).collect::<Vec<_>>()),
                })
            } else if let Some(scalar) = decode_scalar(value, key)? {
                to_json(&scalar.value, key)?
            } else {
                let mut object = serde_json::Map::new();
                for (k, v) in entries {
                    let name = bytes_of(k).map_or_else(|| k.to_string(), |b| String::from_utf8_lossy(b).into_owned());
                    let json = to_json(v, &format!("{key}.{name}"))?;
                    object.insert(name, json);
                }
                Json::Object(object)
            }
        }
        Value::Ext(ext_type, _) => {
            return Err(PolicyError::UnsupportedMetadata { key: key.into(), ext_type: *ext_type })
        }
    })
}

/// The msgpack form of a JSON value (for metadata and timings): objects become maps with str keys,
/// integers integers, other numbers float64. An ndarray's JSON form (see `to_json`) stays a plain map.
pub fn from_json(value: &serde_json::Value) -> Value {
    use serde_json::Value as Json;
    match value {
        Json::Null => Value::Nil,
        Json::Bool(b) => Value::Boolean(*b),
        Json::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => Value::from(u),
            (None, Some(i)) => Value::from(i),
            _ => Value::F64(n.as_f64().unwrap_or(f64::NAN)),
        },
        Json::String(s) => Value::from(s.as_str()),
        Json::Array(items) => Value::Array(items.iter().map(from_json).collect()),
        Json::Object(fields) => Value::Map(fields.iter().map(|(k, v)| (Value::from(k.as_str()), from_json(v))).collect()),
    }
}

/// A short description of a value for error messages ("an array of 2 items", "the string \"x\"").
pub(crate) fn describe(value: &Value) -> String {
    match value {
        Value::Nil => "nil".into(),
        Value::Boolean(b) => format!("the boolean {b}"),
        Value::Integer(i) => format!("the integer {i}"),
        Value::F32(x) => format!("the float {x}"),
        Value::F64(x) => format!("the float {x}"),
        Value::String(s) => {
            let text = String::from_utf8_lossy(s.as_bytes());
            let short: String = text.chars().take(60).collect();
            format!("the string {short:?}")
        }
        Value::Binary(b) => format!("{} bytes of msgpack bin", b.len()),
        Value::Array(items) => format!("an array of {} items", items.len()),
        Value::Map(entries) => format!("a map of {} entries", entries.len()),
        Value::Ext(t, d) => format!("a msgpack extension of type {t} ({} bytes)", d.len()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `msgpack_numpy.packb(np.array([[1.5, -2.0]], dtype=np.float32))`, written by hand from the msgpack
    /// spec (fixmap, bin8, true, fixstr, fixarray, positive fixint) and checked once against Python
    /// (msgpack 1.2, numpy 2.4), which printed the same bytes:
    /// `import msgpack, numpy as np; a = np.array([[1.5, -2.0]], dtype=np.float32)`
    /// `msgpack.packb({b"__ndarray__": True, b"data": a.tobytes(), b"dtype": a.dtype.str, b"shape": a.shape}).hex()`
    const GOLDEN_F32: &[u8] = &[
        0x84, // fixmap, 4 entries
        0xc4, 0x0b, b'_', b'_', b'n', b'd', b'a', b'r', b'r', b'a', b'y', b'_', b'_', // bin8 "__ndarray__"
        0xc3, // true
        0xc4, 0x04, b'd', b'a', b't', b'a', // bin8 "data"
        0xc4, 0x08, 0x00, 0x00, 0xc0, 0x3f, 0x00, 0x00, 0x00, 0xc0, // bin8: 1.5f32, -2.0f32 little-endian
        0xc4, 0x05, b'd', b't', b'y', b'p', b'e', // bin8 "dtype"
        0xa3, b'<', b'f', b'4', // fixstr "<f4"
        0xc4, 0x05, b's', b'h', b'a', b'p', b'e', // bin8 "shape"
        0x92, 0x01, 0x02, // fixarray [1, 2]
    ];

    /// `msgpack_numpy.packb(np.float32(0.5))`: `.item()` is a Python float, packed as float64 (0xcb).
    /// Checked the same way: `s = np.float32(0.5)`
    /// `msgpack.packb({b"__npgeneric__": True, b"data": s.item(), b"dtype": s.dtype.str}).hex()`
    const GOLDEN_SCALAR: &[u8] = &[
        0x83, // fixmap, 3 entries
        0xc4, 0x0d, b'_', b'_', b'n', b'p', b'g', b'e', b'n', b'e', b'r', b'i', b'c', b'_', b'_', // bin8
        0xc3, // true
        0xc4, 0x04, b'd', b'a', b't', b'a', // bin8 "data"
        0xcb, 0x3f, 0xe0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // float64 0.5, big-endian as msgpack writes
        0xc4, 0x05, b'd', b't', b'y', b'p', b'e', // bin8 "dtype"
        0xa3, b'<', b'f', b'4', // fixstr "<f4"
    ];

    fn round_trip(array: NdArray) -> NdArray {
        let bytes = pack(&encode_ndarray(array));
        decode_ndarray(&unpack(&bytes).expect("unpack"), "x").expect("decode").expect("an ndarray")
    }

    #[test]
    fn golden_bytes_of_a_float32_array() {
        let array = NdArray::from_f32(vec![1, 2], &[1.5, -2.0]).expect("array");
        assert_eq!(pack(&encode_ndarray(array.clone())), GOLDEN_F32);
        let decoded = decode_ndarray(&unpack(GOLDEN_F32).expect("unpack"), "x").expect("decode").expect("an ndarray");
        assert_eq!(decoded, array);
        assert_eq!(decoded.to_f32(), Some(vec![1.5, -2.0]));
    }

    #[test]
    fn golden_bytes_of_a_float32_scalar() {
        assert_eq!(pack(&encode_scalar(NpScalar::f32(0.5))), GOLDEN_SCALAR);
        let decoded = decode_scalar(&unpack(GOLDEN_SCALAR).expect("unpack"), "x").expect("decode").expect("a scalar");
        assert_eq!(decoded, NpScalar::f32(0.5));
    }

    #[test]
    fn arrays_round_trip() {
        let f32s = [0.0, -1.25, f32::MAX, f32::MIN_POSITIVE, 3.0e-8, 7.0];
        let a = round_trip(NdArray::from_f32(vec![2, 3], &f32s).expect("f32"));
        assert_eq!((a.dtype(), a.shape()), ("<f4", &[2usize, 3][..]));
        assert_eq!(a.to_f32(), Some(f32s.to_vec()));

        let f64s = [1.0e300, -0.1, 2.5];
        let a = round_trip(NdArray::from_f64(vec![3], &f64s).expect("f64"));
        assert_eq!((a.dtype(), a.shape()), ("<f8", &[3usize][..]));
        assert_eq!(a.to_f64(), Some(f64s.to_vec()));

        let pixels: Vec<u8> = (0..2 * 2 * 3).map(|i| (i * 23) as u8).collect();
        let a = round_trip(NdArray::from_u8(vec![2, 2, 3], pixels.clone()).expect("u8"));
        assert_eq!((a.dtype(), a.shape(), a.data()), ("|u1", &[2usize, 2, 3][..], &pixels[..]));
        assert_eq!(a.to_f32(), None, "uint8 is not a float dtype");

        // A 0-d array has shape () and one element.
        let a = round_trip(NdArray::from_f64(vec![], &[4.0]).expect("0-d"));
        assert_eq!((a.shape(), a.to_f64()), (&[][..], Some(vec![4.0])));
    }

    #[test]
    fn scalars_round_trip() {
        for scalar in [NpScalar::f32(-3.5), NpScalar::f64(1.0e-300), NpScalar::u8(200)] {
            let decoded = decode_scalar(&unpack(&pack(&encode_scalar(scalar.clone()))).expect("unpack"), "x");
            assert_eq!(decoded.expect("decode"), Some(scalar));
        }
    }

    #[test]
    fn byte_orders_and_integer_widths_are_read() {
        let big = NdArray::new(">f4", vec![2], [1.5f32, -2.0].iter().flat_map(|v| v.to_be_bytes()).collect());
        assert_eq!(big.expect("big-endian f4").to_f32(), Some(vec![1.5, -2.0]));
        let big = NdArray::new(">f8", vec![1], 0.25f64.to_be_bytes().to_vec()).expect("big-endian f8");
        assert_eq!(big.to_f32(), Some(vec![0.25]));
        let i16s = NdArray::new("<i2", vec![2], [-2i16, 300].iter().flat_map(|v| v.to_le_bytes()).collect());
        assert_eq!(i16s.expect("i2").to_f64(), Some(vec![-2.0, 300.0]));
        let i64s = NdArray::new(">i8", vec![1], (-5i64).to_be_bytes().to_vec()).expect("i8");
        assert_eq!((i64s.to_f64(), i64s.to_f32()), (Some(vec![-5.0]), None));
        let bools = NdArray::new("|b1", vec![2], vec![1, 0]).expect("b1");
        assert_eq!(bools.to_f64(), Some(vec![1.0, 0.0]));
        let text = NdArray::new("<U2", vec![1], vec![0; 8]).expect("U2 is 8 bytes");
        assert_eq!(text.to_f64(), None);
    }

    #[test]
    fn inconsistent_arrays_are_refused() {
        assert!(matches!(NdArray::new("<f4", vec![3], vec![0; 8]), Err(PolicyError::InvalidArray { .. })));
        assert!(matches!(NdArray::new("float32", vec![1], vec![0; 4]), Err(PolicyError::InvalidArray { .. })));
        assert!(matches!(NdArray::from_f32(vec![2, 2], &[1.0; 3]), Err(PolicyError::InvalidArray { .. })));
        let lying = Value::Map(vec![
            (bin_key(NDARRAY), Value::Boolean(true)),
            (bin_key(DATA), Value::Binary(vec![0; 4])),
            (bin_key(DTYPE), Value::from("<f4")),
            (bin_key(SHAPE), Value::Array(vec![Value::from(2)])),
        ]);
        let err = decode_ndarray(&lying, "actions").expect_err("4 bytes cannot be two float32");
        assert!(matches!(&err, PolicyError::MalformedArray { key, .. } if key == "actions"), "{err}");
        let no_shape =
            Value::Map(vec![(bin_key(NDARRAY), Value::Boolean(true)), (bin_key(DATA), Value::Binary(vec![]))]);
        assert!(matches!(decode_ndarray(&no_shape, "k"), Err(PolicyError::MalformedArray { .. })));
        assert_eq!(decode_ndarray(&Value::from(3), "k").expect("not marked"), None);
    }

    #[test]
    fn str_keys_are_accepted_when_reading() {
        // What a packer without a bin type writes: every key and `data` as str.
        let value = Value::Map(vec![
            (Value::from(NDARRAY), Value::Boolean(true)),
            (Value::from(DATA), Value::from("\u{1}\u{2}")),
            (Value::from(DTYPE), Value::from("|u1")),
            (Value::from(SHAPE), Value::Array(vec![Value::from(2)])),
        ]);
        let array = decode_ndarray(&value, "k").expect("decode").expect("an ndarray");
        assert_eq!(array.data(), &[1, 2]);
    }

    #[test]
    fn unpack_refuses_truncated_and_trailing_bytes() {
        assert!(matches!(unpack(&GOLDEN_F32[..GOLDEN_F32.len() - 1]), Err(PolicyError::Msgpack { .. })));
        let mut extra = GOLDEN_F32.to_vec();
        extra.push(0xc0);
        assert!(matches!(unpack(&extra), Err(PolicyError::Msgpack { .. })));
    }

    #[test]
    fn metadata_json_form() {
        let value = Value::Map(vec![
            (Value::from("name"), Value::from("pi0")),
            (Value::from("horizon"), encode_scalar(NpScalar::u8(32))),
            (Value::from("scale"), encode_ndarray(NdArray::from_f32(vec![2], &[0.5, f32::NAN]).expect("array"))),
            (Value::from("nested"), Value::Map(vec![(Value::Binary(b"k".to_vec()), Value::from(-3))])),
        ]);
        let json = to_json(&value, "metadata").expect("json");
        assert_eq!(
            json,
            serde_json::json!({
                "name": "pi0",
                "horizon": 32,
                "scale": {"dtype": "<f4", "shape": [2], "data": [0.5, null]},
                "nested": {"k": -3},
            })
        );
        // Back to msgpack and round again: plain JSON survives (the ndarray as its JSON form).
        assert_eq!(to_json(&from_json(&json), "metadata").expect("json again"), json);
        let signed = serde_json::json!({"n": -3, "big": u64::MAX, "x": 0.25, "none": null, "list": [true, "s"]});
        assert_eq!(to_json(&from_json(&signed), "m").expect("json"), signed);
        let ext = Value::Map(vec![(Value::from("t"), Value::Ext(-1, vec![0; 4]))]);
        assert!(
            matches!(to_json(&ext, "metadata"), Err(PolicyError::UnsupportedMetadata { key, .. }) if key == "metadata.t")
        );
    }
}
