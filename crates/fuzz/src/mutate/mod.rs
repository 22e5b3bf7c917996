//! The mutation engine: seeded, structure-aware where the format has structure a reader trusts.
//!
//! - [`text`]: token-level mutations of any text format (numbers replaced by `nan`, `inf`, `1e308`,
//!   `-0`, huge integers, negatives; lines duplicated, deleted, swapped, truncated; brackets removed
//!   or added; words swapped for other words of the seeds), with flavours for BVH (channel counts and
//!   names, `Frames:`, `Frame Time:`), CSV (fields), XML (elements, attributes, closing tags, nesting);
//! - [`tree`]: JSON and TOML parsed, a node replaced, deleted, duplicated or retyped, and printed
//!   back, so that the mutant is still syntactically valid and reaches the reader's own checks;
//! - [`bytes`]: bit flips, interesting bytes and integers (little and big endian), chunk deletion,
//!   duplication, insertion, truncation: for any binary format and after encoding;
//! - [`npy`], [`zipfile`], [`safetensors`], [`msgpack`], [`mp4`], [`parquet`], [`gzip`]: header
//!   fields, lengths and counts of each binary format, and its numbers (NaN, infinities) where a
//!   reader converts them.
//!
//! Every function takes the campaign's [`crate::Rng`], so a seed gives the same mutants everywhere.

pub mod bytes;
pub mod gzip;
pub mod mp4;
pub mod msgpack;
pub mod npy;
pub mod parquet;
pub mod safetensors;
pub mod text;
pub mod tree;
pub mod zipfile;

use rand::Rng as _;

use crate::Rng;

/// Inputs above this many bytes are not mutated further (a line duplicated a thousand times a few
/// times over would otherwise make iterations slow without finding more).
pub const MAX_INPUT: usize = 4 << 20;

/// Numbers that break readers, as text: non-finite, extreme, negative zero, integers past every
/// width, tiny and subnormal values, and a few plain ones so that not every mutant is absurd.
pub const SPECIAL_NUMBERS: &[&str] = &[
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "-Infinity", "1e308", "-1e308", "1e309", "-1e309", "1e39", "3.5e38",
    "-0", "-0.0", "0", "0.0", "1", "-1", "2", "255", "256", "65535", "65536", "-32768", "2147483647", "-2147483648",
    "2147483648", "4294967295", "4294967296", "9223372036854775807", "-9223372036854775808", "9223372036854775808",
    "18446744073709551615", "18446744073709551616", "999999999", "1000000000000", "123456789012345678901234567890",
    "1e-30", "1e-320", "4.9e-324", "1e-45", "0.5", "-0.5", "1.5", "1e4", "1e6", "1e7", "-1e6", "0x10", "1_000", "+1",
    ".5", "5.", "1e", "--1", "", " ",
];

/// A random element of a non-empty slice.
pub fn pick<'a, T>(rng: &mut Rng, items: &'a [T]) -> &'a T {
    &items[rng.gen_range(0..items.len())]
}

/// A count of mutations to stack on one input: mostly one or two, sometimes up to eight.
pub fn stack_depth(rng: &mut Rng) -> usize {
    match rng.gen_range(0..10) {
        0..=4 => 1,
        5..=7 => 2,
        _ => rng.gen_range(3..=8),
    }
}

/// Words and byte strings taken from the seeds of a target, offered to mutations that replace a
/// token with another one the format knows (a BVH keyword, an XML tag, a JSON key).
#[derive(Clone, Debug, Default)]
pub struct Dict {
    words: Vec<Vec<u8>>,
}

impl Dict {
    /// The distinct words (runs of letters, digits, `_`, `.`, `:` or `-` starting with a letter) of
    /// `texts`, at most `cap` of them, in first-seen order.
    pub fn from_texts<'a>(texts: impl IntoIterator<Item = &'a [u8]>, cap: usize) -> Dict {
        let mut seen = std::collections::HashSet::new();
        let mut words = Vec::new();
        for t in texts {
            for w in text::words(t) {
                if words.len() >= cap {
                    break;
                }
                let w = &t[w];
                if w.len() <= 64 && seen.insert(w.to_vec()) {
                    words.push(w.to_vec());
                }
            }
        }
        Dict { words }
    }

    /// Adds fixed words (keys and names the format uses).
    pub fn with(mut self, extra: &[&str]) -> Dict {
        self.words.extend(extra.iter().map(|w| w.as_bytes().to_vec()));
        self
    }

    /// A random word, if there is any.
    pub fn word(&self, rng: &mut Rng) -> Option<&[u8]> {
        (!self.words.is_empty()).then(|| pick(rng, &self.words).as_slice())
    }
}
