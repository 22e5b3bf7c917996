//! The corpus text-embedding cache: every unique text of a corpus encoded once, beside the corpus,
//! so training never loads the encoder.
//!
//! Layout, under the corpus directory (format version [`CACHE_FORMAT_VERSION`]):
//!
//! ```text
//! text-embeddings/<encoder name>/tokens.safetensors   tokens  (U, 32, dim) f32, rows past a text's
//!                                                             length are zero
//!                                                     lengths (U,) i64, tokens kept per text (1..=32)
//! text-embeddings/<encoder name>/index.json           encoder, dim, max_tokens, rows (sha256 hex of
//!                                                     the UTF-8 text -> row), texts (row -> text)
//! ```
//!
//! Row 0 is always the empty string (its special tokens only): sequences without text train with
//! it. Beside every text the cache holds its mirror image ([`wbwam_motion::mirror::mirror_text`]:
//! `left` and `right` swapped), which windows mirrored for training are conditioned on. A cache folder is written as `<name>.partial` and renamed into place, so readers see
//! the old cache, the new one, or none. [`wbwam_corpus::store::Corpus::open`] reads only the files
//! it knows, so the extra folder leaves the corpus readable and its checksums valid; a corpus
//! rebuild (which replaces the whole directory) drops the cache with the texts it was made from.
//!
//! Python, without this crate:
//!
//! ```text
//! from safetensors.numpy import load_file
//! idx = json.load(open(d + "/text-embeddings/all-MiniLM-L6-v2/index.json"))
//! t = load_file(d + "/text-embeddings/all-MiniLM-L6-v2/tokens.safetensors")
//! r = idx["rows"][hashlib.sha256(text.encode()).hexdigest()]
//! emb = t["tokens"][r, : t["lengths"][r]]            # (len, dim)
//! ```

use crate::{io_err, valid_encoder_name, TextEncoder, TextError, MAX_TEXT_TOKENS};
use memmap2::Mmap;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;
use wbwam_atomic::PartialDir;
use wbwam_corpus::store::{Corpus, INDEX_FILE as CORPUS_INDEX_FILE};
use wbwam_motion::mirror::mirror_text;

/// Folder of the caches, relative to the corpus directory.
pub const CACHE_DIR: &str = "text-embeddings";
/// Tensor file of one cache.
pub const TOKENS_FILE: &str = "tokens.safetensors";
/// Index file of one cache.
pub const INDEX_FILE: &str = "index.json";
/// Version of the cache layout; [`TextCache::open`] refuses any other.
pub const CACHE_FORMAT_VERSION: u32 = 1;
/// Texts encoded per call to the encoder (one progress step).
const EMBED_CHUNK: usize = 256;

/// `<corpus_dir>/text-embeddings/<encoder_name>`.
pub fn cache_dir(corpus_dir: &Path, encoder_name: &str) -> PathBuf {
    corpus_dir.join(CACHE_DIR).join(encoder_name)
}

/// Lowercase hex SHA-256 of the UTF-8 bytes of `text`: the cache key.
pub fn text_key(text: &str) -> String {
    hex(&Sha256::digest(text.as_bytes()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Contents of `index.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct CacheIndex {
    format_version: u32,
    /// The encoder's name (also the folder's name).
    encoder: String,
    /// Floats per token.
    dim: usize,
    /// Token rows per text in `tokens` (zero-padded).
    max_tokens: usize,
    /// Number of texts U.
    count: usize,
    /// Row of the empty string (0).
    empty_row: usize,
    /// How `rows` is keyed.
    key: String,
    /// SHA-256 of the corpus's `index.jsonl` when the cache was made (tells a stale cache).
    corpus_index_sha256: String,
    /// Text key -> row.
    rows: BTreeMap<String, usize>,
    /// Row -> text.
    texts: Vec<String>,
}

/// What [`embed_corpus`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TextCacheSummary {
    /// The cache folder.
    pub dir: PathBuf,
    /// The encoder's name.
    pub encoder: String,
    /// Floats per token.
    pub dim: usize,
    /// Sequences of the corpus.
    pub sequences: usize,
    /// Sequences with no text (they use the empty string's row).
    pub sequences_without_text: usize,
    /// Texts over all sequences, duplicates counted.
    pub text_occurrences: usize,
    /// Unique texts stored, the empty string and the mirror images included.
    pub unique_texts: usize,
    /// Texts that filled all [`MAX_TEXT_TOKENS`] tokens (most of them were truncated).
    pub at_max_tokens: usize,
    /// Wall-clock seconds of the encoding.
    pub encode_seconds: f64,
}

impl TextCacheSummary {
    /// What was written, in one line for reports.
    pub fn summary(&self) -> String {
        format!(
            "{}: {} unique texts (the empty string and mirror images included) of {} sequences ({} without text, {} text entries), \
             {} at the {MAX_TEXT_TOKENS}-token limit; {MAX_TEXT_TOKENS} x {} floats per text; {:.1} s ({:.0} texts/s)",
            self.dir.display(),
            self.unique_texts,
            self.sequences,
            self.sequences_without_text,
            self.text_occurrences,
            self.at_max_tokens,
            self.dim,
            self.encode_seconds,
            self.unique_texts as f64 / self.encode_seconds.max(1e-9)
        )
    }
}

/// Encode every unique text of the corpus at `corpus_dir` (plus the empty string) with `encoder`
/// and write the cache `<corpus_dir>/text-embeddings/<encoder name>/`, replacing an older one
/// atomically. `progress(done, total)` is called after each chunk of texts.
pub fn embed_corpus(
    corpus_dir: &Path,
    encoder: &dyn TextEncoder,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<TextCacheSummary, TextError> {
    let name = encoder.name().to_string();
    if !valid_encoder_name(&name) {
        return Err(TextError::BadName { name });
    }
    let corpus =
        Corpus::open(corpus_dir).map_err(|source| TextError::Corpus { path: corpus_dir.to_path_buf(), source })?;
    let index_path = corpus_dir.join(CORPUS_INDEX_FILE);
    let corpus_index_sha256 = crate::fetch::sha256_file(&index_path)?;

    // Unique texts: the empty string first, then in order of first appearance (index order is
    // sorted by sequence id, so the rows are deterministic).
    let mut texts: Vec<String> = vec![String::new()];
    let mut rows: BTreeMap<String, usize> = BTreeMap::from([(text_key(""), 0)]);
    let (mut without, mut occurrences) = (0, 0);
    for e in corpus.sequences() {
        if e.texts.is_empty() {
            without += 1;
        }
        for t in &e.texts {
            occurrences += 1;
            // Each text and its mirror image, for training windows mirrored left to right.
            for text in [t.clone(), mirror_text(t)] {
                rows.entry(text_key(&text)).or_insert_with(|| {
                    texts.push(text);
                    texts.len() - 1
                });
            }
        }
    }

    let (u, dim, max) = (texts.len(), encoder.dim(), MAX_TEXT_TOKENS);
    let mut tokens = vec![0.0f32; u * max * dim];
    let mut lengths = vec![0i64; u];
    let bad = |reason: String| TextError::Encoder { encoder: name.clone(), reason };
    let start = Instant::now();
    progress(0, u);
    for (c, chunk) in texts.chunks(EMBED_CHUNK).enumerate() {
        let refs: Vec<&str> = chunk.iter().map(String::as_str).collect();
        let embs = encoder.encode(&refs)?;
        if embs.len() != chunk.len() {
            return Err(bad(format!("{} embeddings for {} texts", embs.len(), chunk.len())));
        }
        for (j, e) in embs.iter().enumerate() {
            let r = c * EMBED_CHUNK + j;
            if e.len == 0 || e.len > max || e.tokens.len() != e.len * dim {
                return Err(bad(format!(
                    "text {:?}: {} tokens of {} floats, expected 1..={max} tokens of {dim}",
                    texts[r],
                    e.len,
                    e.tokens.len()
                )));
            }
            if let Some(v) = e.tokens.iter().find(|v| !v.is_finite()) {
                return Err(bad(format!("text {:?}: non-finite value {v}", texts[r])));
            }
            tokens[r * max * dim..r * max * dim + e.len * dim].copy_from_slice(&e.tokens);
            lengths[r] = e.len as i64;
        }
        progress((c * EMBED_CHUNK + chunk.len()).min(u), u);
    }
    let encode_seconds = start.elapsed().as_secs_f64();
    let at_max_tokens = lengths.iter().filter(|&&l| l as usize == max).count();

    let index = CacheIndex {
        format_version: CACHE_FORMAT_VERSION,
        encoder: name.clone(),
        dim,
        max_tokens: max,
        count: u,
        empty_row: 0,
        key: "sha256 of the UTF-8 text, lowercase hex".into(),
        corpus_index_sha256,
        rows,
        texts,
    };
    let dir = cache_dir(corpus_dir, &name);
    write_cache(&dir, &name, &index, &tokens, &lengths)?;
    Ok(TextCacheSummary {
        dir,
        encoder: name,
        dim,
        sequences: corpus.sequences().len(),
        sequences_without_text: without,
        text_occurrences: occurrences,
        unique_texts: u,
        at_max_tokens,
        encode_seconds,
    })
}

/// Write the two files into `<dir>.partial` and rename it onto `dir` ([`wbwam_atomic::PartialDir`]:
/// an existing cache is replaced whole).
fn write_cache(dir: &Path, name: &str, index: &CacheIndex, tokens: &[f32], lengths: &[i64]) -> Result<(), TextError> {
    let partial = PartialDir::create(dir)?;
    let tpath = partial.path().join(TOKENS_FILE);
    let tok_bytes: Vec<u8> = tokens.iter().flat_map(|v| v.to_le_bytes()).collect();
    let len_bytes: Vec<u8> = lengths.iter().flat_map(|v| v.to_le_bytes()).collect();
    let st_err = |source| TextError::SafeTensors { path: tpath.clone(), source };
    let views = [
        ("tokens", TensorView::new(Dtype::F32, vec![index.count, index.max_tokens, index.dim], &tok_bytes).map_err(st_err)?),
        ("lengths", TensorView::new(Dtype::I64, vec![index.count], &len_bytes).map_err(st_err)?),
    ];
    let meta = Some(HashMap::from([
        ("encoder".to_string(), name.to_string()),
        ("layout".to_string(), "tokens (U, max_tokens, dim) f32 zero-padded; lengths (U,) i64".to_string()),
    ]));
    let st_bytes = safetensors::serialize(views, &meta).map_err(st_err)?;
    partial.write(TOKENS_FILE, &st_bytes)?;
    let json = serde_json::to_vec_pretty(index)
        .map_err(|source| TextError::Json { path: partial.path().join(INDEX_FILE), source })?;
    partial.write(INDEX_FILE, &json)?;
    partial.commit()?;
    Ok(())
}

/// An opened cache: index in memory, `tokens.safetensors` memory-mapped (lookups are zero-copy).
///
/// The file must not be modified while mapped; [`embed_corpus`] never modifies it in place (it
/// writes a new folder and renames it), so an open cache keeps reading the version it opened.
#[derive(Debug)]
pub struct TextCache {
    dir: PathBuf,
    index: CacheIndex,
    lengths: Vec<usize>,
    map: Mmap,
    /// Byte offset of the `tokens` data in the map.
    tokens_start: usize,
}

impl TextCache {
    /// Open the cache of `encoder_name` for the corpus at `corpus_dir`, checking that the two files
    /// agree (names, shapes, lengths, every key being its text's hash, the empty string present).
    pub fn open(corpus_dir: &Path, encoder_name: &str) -> Result<TextCache, TextError> {
        if !valid_encoder_name(encoder_name) {
            return Err(TextError::BadName { name: encoder_name.into() });
        }
        let dir = cache_dir(corpus_dir, encoder_name);
        let ipath = dir.join(INDEX_FILE);
        let bytes = fs::read(&ipath).map_err(io_err(&ipath))?;
        let raw: serde_json::Value =
            serde_json::from_slice(&bytes).map_err(|source| TextError::Json { path: ipath.clone(), source })?;
        let invalid = |path: &Path, reason: String| TextError::InvalidCache { path: path.to_path_buf(), reason };
        let version = raw.get("format_version").and_then(|v| v.as_u64());
        if version != Some(CACHE_FORMAT_VERSION as u64) {
            return Err(invalid(
                &ipath,
                format!("format_version {version:?}, this reader supports {CACHE_FORMAT_VERSION}"),
            ));
        }
        let index: CacheIndex =
            serde_json::from_value(raw).map_err(|source| TextError::Json { path: ipath.clone(), source })?;
        if index.encoder != encoder_name {
            return Err(invalid(&ipath, format!("encoder {:?}, expected {encoder_name:?}", index.encoder)));
        }
        let u = index.count;
        if index.texts.len() != u || index.rows.len() != u || index.dim == 0 || index.max_tokens == 0 {
            return Err(invalid(
                &ipath,
                format!(
                    "count {u}, {} texts, {} rows, dim {}, max_tokens {}",
                    index.texts.len(),
                    index.rows.len(),
                    index.dim,
                    index.max_tokens
                ),
            ));
        }
        for (r, t) in index.texts.iter().enumerate() {
            if index.rows.get(&text_key(t)) != Some(&r) {
                return Err(invalid(&ipath, format!("row {r} ({t:?}) is not under its text's sha256")));
            }
        }
        if index.texts.get(index.empty_row).map(String::as_str) != Some("") {
            return Err(invalid(&ipath, format!("empty_row {} is not the empty string", index.empty_row)));
        }

        let tpath = dir.join(TOKENS_FILE);
        let file = fs::File::open(&tpath).map_err(io_err(&tpath))?;
        // SAFETY: read-only map; the cache contract (see `TextCache`) is that the file is never
        // modified in place while mapped.
        let map = unsafe { Mmap::map(&file) }.map_err(io_err(&tpath))?;
        let st_err = |source| TextError::SafeTensors { path: tpath.clone(), source };
        let (header_len, meta) = SafeTensors::read_metadata(&map).map_err(st_err)?;
        let data_start = 8 + header_len;
        let want_tokens = [u, index.max_tokens, index.dim];
        let t = meta.info("tokens").ok_or_else(|| invalid(&tpath, "no tensor \"tokens\"".into()))?;
        if t.dtype != Dtype::F32 || t.shape != want_tokens {
            return Err(invalid(
                &tpath,
                format!("tokens is {:?} {:?}, expected F32 {want_tokens:?}", t.dtype, t.shape),
            ));
        }
        let tokens_start = data_start + t.data_offsets.0;
        if !map.as_ptr().wrapping_add(tokens_start).cast::<f32>().is_aligned() || cfg!(target_endian = "big") {
            return Err(invalid(
                &tpath,
                format!("tokens data at byte {tokens_start} is not 4-byte aligned little-endian"),
            ));
        }
        if map.len() < tokens_start + u * index.max_tokens * index.dim * 4 {
            return Err(invalid(&tpath, "file shorter than its header says".into()));
        }
        let l = meta.info("lengths").ok_or_else(|| invalid(&tpath, "no tensor \"lengths\"".into()))?;
        let (l0, l1) = (data_start + l.data_offsets.0, data_start + l.data_offsets.1);
        if l.dtype != Dtype::I64 || l.shape != [u] || l1 > map.len() || l1 - l0 != u * 8 {
            return Err(invalid(&tpath, format!("lengths is {:?} {:?}, expected I64 [{u}]", l.dtype, l.shape)));
        }
        let lengths: Vec<usize> = map[l0..l1]
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .map(|v| if v >= 1 && v as usize <= index.max_tokens { v as usize } else { 0 })
            .collect();
        if let Some(r) = lengths.iter().position(|&l| l == 0) {
            return Err(invalid(&tpath, format!("lengths[{r}] is outside 1..={}", index.max_tokens)));
        }
        Ok(TextCache { dir, index, lengths, map, tokens_start })
    }

    /// The cache folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The encoder's name.
    pub fn encoder(&self) -> &str {
        &self.index.encoder
    }

    /// Floats per token.
    pub fn dim(&self) -> usize {
        self.index.dim
    }

    /// Token rows per stored text (zero-padded): [`MAX_TEXT_TOKENS`] for caches of this version.
    pub fn max_tokens(&self) -> usize {
        self.index.max_tokens
    }

    /// Number of stored texts, the empty string included.
    pub fn len(&self) -> usize {
        self.index.count
    }

    /// False for any cache [`TextCache::open`] accepts: the empty string is always stored.
    pub fn is_empty(&self) -> bool {
        self.index.count == 0
    }

    /// The stored texts, by row.
    pub fn texts(&self) -> &[String] {
        &self.index.texts
    }

    /// SHA-256 of the corpus's `index.jsonl` the cache was made from.
    pub fn corpus_index_sha256(&self) -> &str {
        &self.index.corpus_index_sha256
    }

    /// Row `r` zero-padded, `(max_tokens, dim)`, and its length: for copying into padded batches.
    ///
    /// # Panics
    /// If `r >= len()`.
    pub fn padded(&self, r: usize) -> (&[f32], usize) {
        let n = self.index.max_tokens * self.index.dim;
        let all = self.all_tokens();
        (&all[r * n..(r + 1) * n], self.lengths[r])
    }

    /// Row of `text`, if stored.
    pub fn row(&self, text: &str) -> Option<usize> {
        self.index.rows.get(&text_key(text)).copied()
    }

    /// Token embeddings `(len, dim)` of `text` and `len`, or `None` if the text is not stored.
    pub fn lookup(&self, text: &str) -> Option<(&[f32], usize)> {
        self.row(text).map(|r| {
            let (p, len) = self.padded(r);
            (&p[..len * self.index.dim], len)
        })
    }

    /// The empty string's token embeddings `(len, dim)` and `len`: the context of a sequence
    /// without text.
    pub fn empty(&self) -> (&[f32], usize) {
        let (p, len) = self.padded(self.index.empty_row);
        (&p[..len * self.index.dim], len)
    }

    /// For a sequence's text: `None` (the sequence has none) gives [`Self::empty`]; a text gives
    /// its embeddings, or [`TextError::NotCached`] if the cache lacks it (it is older than the
    /// corpus), never a silent fallback.
    pub fn lookup_or_empty(&self, text: Option<&str>) -> Result<(&[f32], usize), TextError> {
        match text {
            None => Ok(self.empty()),
            Some(t) => self.lookup(t).ok_or_else(|| TextError::NotCached { text: t.into(), dir: self.dir.clone() }),
        }
    }

    /// All of `tokens`, `(U, max_tokens, dim)`, zero-copy from the map.
    fn all_tokens(&self) -> &[f32] {
        let n = self.index.count * self.index.max_tokens * self.index.dim;
        let bytes = &self.map[self.tokens_start..self.tokens_start + n * 4];
        // SAFETY: `open` checked the range lies in the map, the start is 4-byte aligned and the
        // target little-endian; every bit pattern is a valid f32.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<f32>(), n) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TextEmbedding;
    use wbwam_corpus::store::{write_corpus, CorpusMeta, SequenceRecord};
    use wbwam_motion::{CanonicalMotion, CANONICAL_FPS};

    /// A deterministic stand-in encoder: one token per word plus two "special" tokens, values from
    /// the word bytes, truncated to MAX_TEXT_TOKENS.
    struct FakeEncoder;

    impl TextEncoder for FakeEncoder {
        fn name(&self) -> &str {
            "fake-enc"
        }
        fn dim(&self) -> usize {
            3
        }
        fn encode(&self, texts: &[&str]) -> Result<Vec<TextEmbedding>, TextError> {
            Ok(texts
                .iter()
                .map(|t| {
                    let mut tokens = vec![1.0, 0.0, 0.0];
                    for w in t.split_whitespace().take(MAX_TEXT_TOKENS - 2) {
                        let s: u32 = w.bytes().map(u32::from).sum();
                        tokens.extend([s as f32, w.len() as f32, -1.0]);
                    }
                    tokens.extend([0.0, 0.0, 1.0]);
                    TextEmbedding { len: tokens.len() / 3, tokens }
                })
                .collect())
        }
    }

    fn record(id: &str, texts: &[&str]) -> SequenceRecord {
        let frames = 20;
        SequenceRecord {
            id: id.into(),
            source: "s".into(),
            file: format!("{id}.bvh"),
            capture: id.into(),
            texts: texts.iter().map(|t| t.to_string()).collect(),
            weight: 1.0,
            motion: CanonicalMotion {
                fps: CANONICAL_FPS,
                poses: (0..frames * 63).map(|i| (i as f32 * 0.01).sin()).collect(),
                root_orient: vec![0.0; frames * 3],
                trans: vec![0.0; frames * 3],
            },
        }
    }

    #[test]
    fn cache_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("corpus");
        let long = "word ".repeat(50);
        let recs = vec![
            record("a", &["a person walks", "walking forward"]),
            record("b", &["a person walks", "turn left"]),
            record("c", &[]),
            record("d", &[long.as_str(), "ünïcode text ✓"]),
        ];
        write_corpus(&dir, recs, CorpusMeta::default()).unwrap();
        let mut calls = vec![];
        let s = embed_corpus(&dir, &FakeEncoder, &mut |d, t| calls.push((d, t))).unwrap();
        // "turn left" brings its mirror image "turn right"; texts without a side are their own.
        assert_eq!((s.sequences, s.sequences_without_text, s.text_occurrences, s.unique_texts), (4, 1, 6, 7));
        assert_eq!(s.at_max_tokens, 1);
        assert_eq!(calls.first(), Some(&(0, 7)));
        assert_eq!(calls.last(), Some(&(7, 7)));

        let c = TextCache::open(&dir, "fake-enc").unwrap();
        assert_eq!((c.len(), c.dim(), c.max_tokens(), c.encoder()), (7, 3, MAX_TEXT_TOKENS, "fake-enc"));
        assert_eq!(c.texts()[0], "");
        for t in ["a person walks", "walking forward", "turn left", "turn right", long.as_str(), "ünïcode text ✓", ""] {
            let want = &FakeEncoder.encode(&[t]).unwrap()[0];
            let (got, len) = c.lookup(t).unwrap();
            assert_eq!((got, len), (want.tokens.as_slice(), want.len), "{t:?}");
            let (pad, plen) = c.padded(c.row(t).unwrap());
            assert_eq!(plen, len);
            assert!(pad[len * 3..].iter().all(|&v| v == 0.0), "zero padding");
        }
        assert_eq!(c.lookup(&long).unwrap().1, MAX_TEXT_TOKENS);
        assert!(c.lookup("never seen").is_none());
        assert_eq!(c.lookup_or_empty(None).unwrap(), c.lookup("").unwrap());
        assert_eq!(c.empty().1, 2);
        assert!(matches!(c.lookup_or_empty(Some("never seen")), Err(TextError::NotCached { .. })));
        assert!(matches!(TextCache::open(&dir, "other"), Err(TextError::Io { .. })));

        // The corpus still opens and verifies with the cache folder inside it.
        let corpus = Corpus::open(&dir).unwrap();
        corpus.verify().unwrap();
        assert_eq!(c.corpus_index_sha256(), crate::fetch::sha256_file(&dir.join(CORPUS_INDEX_FILE)).unwrap());

        // A second run replaces the cache; the open one keeps reading its map; nothing is left over.
        embed_corpus(&dir, &FakeEncoder, &mut |_, _| {}).unwrap();
        assert_eq!(c.lookup("walking forward").unwrap().1, 4);
        let names: Vec<String> =
            fs::read_dir(dir.join(CACHE_DIR)).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert_eq!(names, vec!["fake-enc".to_string()]);
        let again = TextCache::open(&dir, "fake-enc").unwrap();
        assert_eq!(again.texts(), c.texts());
    }

    #[test]
    fn corrupt_caches_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("corpus");
        write_corpus(&dir, vec![record("a", &["x y"])], CorpusMeta::default()).unwrap();
        embed_corpus(&dir, &FakeEncoder, &mut |_, _| {}).unwrap();
        let ipath = cache_dir(&dir, "fake-enc").join(INDEX_FILE);
        let text = fs::read_to_string(&ipath).unwrap();
        fs::write(&ipath, text.replace("\"x y\"", "\"x z\"")).unwrap();
        assert!(matches!(TextCache::open(&dir, "fake-enc"), Err(TextError::InvalidCache { .. })));
        fs::write(&ipath, text.replace("\"format_version\": 1", "\"format_version\": 9")).unwrap();
        assert!(matches!(TextCache::open(&dir, "fake-enc"), Err(TextError::InvalidCache { .. })));
        assert!(matches!(TextCache::open(&dir, "../x"), Err(TextError::BadName { .. })));
        assert!(matches!(
            embed_corpus(&tmp.path().join("nothing"), &FakeEncoder, &mut |_, _| {}),
            Err(TextError::Corpus { .. })
        ));
    }
}
