//! A BERT-family sentence encoder from a Hugging Face model folder, inference only, fp32.
//!
//! Folder: `config.json` (the fields of [`BertConfig`]), `model.safetensors` (BERT tensor names,
//! with or without a `bert.` prefix), `tokenizer.json` (loaded by the `tokenizers` crate; its own
//! padding is switched off and its truncation set to [`MAX_TEXT_TOKENS`]).
//!
//! The forward is the standard post-norm BERT encoder: embeddings (word + position + token type)
//! -> LayerNorm, then per layer `x = LN(x + Attn(x))`, `x = LN(x + W2 gelu(W1 x))` with the exact
//! (erf) GELU. The output is the last hidden state per token (no pooler), what sentence-transformers
//! mean-pools.
//!
//! Batching is *packed*: the tokens of all texts of a batch are stacked into one `(T, hidden)`
//! matrix (T = sum of the texts' lengths) so every dense layer is one large matmul, and attention
//! runs per text over its own rows only. No padding exists, so no token ever attends to padding:
//! the result equals a padded batch with an attention mask over the padding, without the wasted
//! rows (a test checks a batch against texts encoded one by one).

use crate::ops::{gelu_inplace, layer_norm_inplace, softmax_inplace};
use crate::{io_err, valid_encoder_name, TextEmbedding, TextEncoder, TextError, MAX_TEXT_TOKENS};
use rayon::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use tokenizers::{Tokenizer, TruncationParams};
use wbwam_engine::matmul::{matmul, Layout};

/// Texts encoded per packed forward: bounds the activations (at most 256 x 32 tokens x
/// intermediate_size floats, 50 MB for MiniLM) while keeping the matmuls large.
const BATCH_TEXTS: usize = 256;

/// The `config.json` fields the forward needs (Hugging Face `BertConfig` names).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct BertConfig {
    /// Width of every token vector (384 for MiniLM-L6).
    pub hidden_size: usize,
    /// Encoder layers (6).
    pub num_hidden_layers: usize,
    /// Attention heads per layer (12); must divide `hidden_size`.
    pub num_attention_heads: usize,
    /// Width of the feed-forward layer (1536).
    pub intermediate_size: usize,
    /// LayerNorm epsilon (1e-12).
    pub layer_norm_eps: f64,
    /// Rows of the position embedding table (512); at least [`MAX_TEXT_TOKENS`].
    pub max_position_embeddings: usize,
    /// Rows of the token type table (2).
    pub type_vocab_size: usize,
    /// Activation; only `"gelu"` (the erf GELU) is supported. Absent means `"gelu"`.
    #[serde(default)]
    pub hidden_act: Option<String>,
    /// Position embedding kind; only `"absolute"` is supported. Absent means `"absolute"`.
    #[serde(default)]
    pub position_embedding_type: Option<String>,
}

impl BertConfig {
    /// Read and check `config.json`.
    pub fn from_file(path: &Path) -> Result<BertConfig, TextError> {
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        let c: BertConfig =
            serde_json::from_slice(&bytes).map_err(|source| TextError::Json { path: path.to_path_buf(), source })?;
        let bad = |reason: String| TextError::Config { path: path.to_path_buf(), reason };
        if c.hidden_size == 0 || c.hidden_size.checked_rem(c.num_attention_heads) != Some(0) {
            return Err(bad(format!(
                "hidden_size {} must be a positive multiple of num_attention_heads {}",
                c.hidden_size, c.num_attention_heads
            )));
        }
        if c.num_hidden_layers == 0 || c.intermediate_size == 0 || c.type_vocab_size == 0 {
            return Err(bad(format!(
                "num_hidden_layers {}, intermediate_size {}, type_vocab_size {} must be positive",
                c.num_hidden_layers, c.intermediate_size, c.type_vocab_size
            )));
        }
        if c.max_position_embeddings < MAX_TEXT_TOKENS {
            return Err(bad(format!(
                "max_position_embeddings {} is below the {MAX_TEXT_TOKENS} tokens kept per text",
                c.max_position_embeddings
            )));
        }
        if !(c.layer_norm_eps.is_finite() && c.layer_norm_eps >= 0.0) {
            return Err(bad(format!("layer_norm_eps {} must be finite and >= 0", c.layer_norm_eps)));
        }
        if let Some(act) = c.hidden_act.as_deref().filter(|a| *a != "gelu") {
            return Err(bad(format!("hidden_act {act:?}: only \"gelu\" (erf) is implemented")));
        }
        if let Some(p) = c.position_embedding_type.as_deref().filter(|p| *p != "absolute") {
            return Err(bad(format!("position_embedding_type {p:?}: only \"absolute\" is implemented")));
        }
        Ok(c)
    }
}

/// One encoder layer's weights, torch `Linear` layout `(out, in)` (read transposed by the matmul).
#[derive(Debug)]
struct Layer {
    /// Query, key and value weights stacked: `(3 * hidden, hidden)`, so one matmul gives q|k|v.
    wqkv: Vec<f32>,
    /// `(3 * hidden,)`.
    bqkv: Vec<f32>,
    /// Attention output projection `(hidden, hidden)` and bias `(hidden,)`.
    wo: Vec<f32>,
    bo: Vec<f32>,
    /// LayerNorm after attention, `(hidden,)` each.
    ln1_g: Vec<f32>,
    ln1_b: Vec<f32>,
    /// Feed-forward in `(intermediate, hidden)`, bias `(intermediate,)`.
    wi: Vec<f32>,
    bi: Vec<f32>,
    /// Feed-forward out `(hidden, intermediate)`, bias `(hidden,)`.
    wf: Vec<f32>,
    bf: Vec<f32>,
    /// LayerNorm after the feed-forward, `(hidden,)` each.
    ln2_g: Vec<f32>,
    ln2_b: Vec<f32>,
}

/// A loaded BERT encoder: weights in memory (fp32), the tokenizer, the config.
#[derive(Debug)]
pub struct BertEncoder {
    name: String,
    dir: PathBuf,
    config: BertConfig,
    tokenizer: Tokenizer,
    /// `(vocab, hidden)`.
    word: Vec<f32>,
    /// `(max_position_embeddings, hidden)`.
    position: Vec<f32>,
    /// `(type_vocab_size, hidden)`.
    token_type: Vec<f32>,
    emb_ln_g: Vec<f32>,
    emb_ln_b: Vec<f32>,
    layers: Vec<Layer>,
}

/// Reads tensors of a safetensors file by BERT name, trying the name with and without `bert.`.
struct Weights<'a> {
    path: &'a Path,
    st: SafeTensors<'a>,
    prefix: &'static str,
}

impl Weights<'_> {
    /// The f32 tensor `name`, checked to have `shape`.
    fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, TextError> {
        let full = format!("{}{name}", self.prefix);
        let err =
            |reason: String| TextError::Weight { path: self.path.to_path_buf(), tensor: name.to_string(), reason };
        let view = self.st.tensor(&full).map_err(|_| err("missing".to_string()))?;
        if view.dtype() != Dtype::F32 {
            return Err(err(format!("dtype {:?}, only F32 is supported", view.dtype())));
        }
        if view.shape() != shape {
            return Err(err(format!("shape {:?}, expected {shape:?}", view.shape())));
        }
        Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }
}

impl BertEncoder {
    /// The encoder of the folder `model_dir`, or (`None`) all-MiniLM-L6-v2, fetched into the
    /// default cache when it is not there yet.
    pub fn load_or_fetch(model_dir: Option<&Path>) -> Result<BertEncoder, TextError> {
        match model_dir {
            Some(d) => BertEncoder::load(d),
            None => BertEncoder::load(&crate::fetch::fetch_minilm(&crate::fetch::default_cache_root())?),
        }
    }

    /// Load the model folder `model_dir` (see the module doc). The encoder's [`TextEncoder::name`]
    /// is the folder's name with characters outside `A-Z a-z 0-9 . _ -` replaced by `_`
    /// (`all-MiniLM-L6-v2` for [`crate::fetch_minilm`]'s folder); [`Self::with_name`] sets another.
    pub fn load(model_dir: &Path) -> Result<BertEncoder, TextError> {
        let config = BertConfig::from_file(&model_dir.join("config.json"))?;
        let tokenizer = load_tokenizer(&model_dir.join("tokenizer.json"))?;

        let wpath = model_dir.join("model.safetensors");
        let bytes = std::fs::read(&wpath).map_err(io_err(&wpath))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|source| TextError::SafeTensors { path: wpath.clone(), source })?;
        let base = "embeddings.word_embeddings.weight";
        let prefix = if st.tensor(base).is_ok() {
            ""
        } else if st.tensor(&format!("bert.{base}")).is_ok() {
            "bert."
        } else {
            return Err(TextError::Weight {
                path: wpath,
                tensor: base.into(),
                reason: "missing (also as bert.*)".into(),
            });
        };
        let w = Weights { path: &wpath, st, prefix };
        let (h, i) = (config.hidden_size, config.intermediate_size);
        let vocab =
            w.st.tensor(&format!("{prefix}{base}")).map(|t| t.shape().first().copied().unwrap_or(0)).unwrap_or(0);
        let word = w.get(base, &[vocab, h])?;
        let position = w.get("embeddings.position_embeddings.weight", &[config.max_position_embeddings, h])?;
        let token_type = w.get("embeddings.token_type_embeddings.weight", &[config.type_vocab_size, h])?;
        let emb_ln_g = w.get("embeddings.LayerNorm.weight", &[h])?;
        let emb_ln_b = w.get("embeddings.LayerNorm.bias", &[h])?;
        let mut layers = Vec::with_capacity(config.num_hidden_layers);
        for l in 0..config.num_hidden_layers {
            let p = format!("encoder.layer.{l}.");
            let g = |n: &str, shape: &[usize]| w.get(&format!("{p}{n}"), shape);
            let mut wqkv = g("attention.self.query.weight", &[h, h])?;
            wqkv.extend(g("attention.self.key.weight", &[h, h])?);
            wqkv.extend(g("attention.self.value.weight", &[h, h])?);
            let mut bqkv = g("attention.self.query.bias", &[h])?;
            bqkv.extend(g("attention.self.key.bias", &[h])?);
            bqkv.extend(g("attention.self.value.bias", &[h])?);
            layers.push(Layer {
                wqkv,
                bqkv,
                wo: g("attention.output.dense.weight", &[h, h])?,
                bo: g("attention.output.dense.bias", &[h])?,
                ln1_g: g("attention.output.LayerNorm.weight", &[h])?,
                ln1_b: g("attention.output.LayerNorm.bias", &[h])?,
                wi: g("intermediate.dense.weight", &[i, h])?,
                bi: g("intermediate.dense.bias", &[i])?,
                wf: g("output.dense.weight", &[h, i])?,
                bf: g("output.dense.bias", &[h])?,
                ln2_g: g("output.LayerNorm.weight", &[h])?,
                ln2_b: g("output.LayerNorm.bias", &[h])?,
            });
        }
        let raw = model_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut name: String = raw
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '_' })
            .collect();
        if !valid_encoder_name(&name) {
            name = "bert".into();
        }
        Ok(BertEncoder {
            name,
            dir: model_dir.to_path_buf(),
            config,
            tokenizer,
            word,
            position,
            token_type,
            emb_ln_g,
            emb_ln_b,
            layers,
        })
    }

    /// The same encoder under another name (it names the cache directory).
    pub fn with_name(mut self, name: &str) -> Result<BertEncoder, TextError> {
        if !valid_encoder_name(name) {
            return Err(TextError::BadName { name: name.into() });
        }
        self.name = name.into();
        Ok(self)
    }

    /// The model's config.
    pub fn config(&self) -> &BertConfig {
        &self.config
    }

    /// Rows of the word embedding table.
    pub fn vocab_size(&self) -> usize {
        self.word.len() / self.config.hidden_size
    }

    /// Token ids and token type ids of `text`, special tokens included, truncated to
    /// [`MAX_TEXT_TOKENS`]; each id is checked against the embedding tables.
    pub fn tokenize(&self, text: &str) -> Result<(Vec<u32>, Vec<u32>), TextError> {
        let tok_path = || self.dir.join("tokenizer.json");
        let enc = self
            .tokenizer
            .encode_fast(text, true)
            .map_err(|e| TextError::Tokenizer { path: tok_path(), message: e.to_string() })?;
        let (ids, types) = (enc.get_ids().to_vec(), enc.get_type_ids().to_vec());
        let bad = |reason: String| TextError::Tokenizer { path: tok_path(), message: reason };
        if ids.is_empty() || ids.len() > MAX_TEXT_TOKENS {
            return Err(bad(format!("{text:?} gave {} tokens, expected 1..={MAX_TEXT_TOKENS}", ids.len())));
        }
        if let Some(&id) = ids.iter().find(|&&id| id as usize >= self.vocab_size()) {
            return Err(bad(format!("token id {id} is outside the vocabulary of {}", self.vocab_size())));
        }
        if let Some(&t) = types.iter().find(|&&t| t as usize >= self.config.type_vocab_size) {
            return Err(bad(format!("token type {t} is outside type_vocab_size {}", self.config.type_vocab_size)));
        }
        Ok((ids, types))
    }

    /// Packed forward of already tokenized texts: returns the last hidden state `(T, hidden)`,
    /// T = the sum of the lengths, the rows of text `j` following those of text `j - 1`.
    fn forward(&self, toks: &[(Vec<u32>, Vec<u32>)]) -> Vec<f32> {
        let c = &self.config;
        let (h, inter) = (c.hidden_size, c.intermediate_size);
        let heads = c.num_attention_heads;
        let hd = h / heads;
        let eps = c.layer_norm_eps as f32;
        let threads = rayon::current_num_threads();
        let lens: Vec<usize> = toks.iter().map(|t| t.0.len()).collect();
        let total: usize = lens.iter().sum();

        // Embeddings: (T, h) = word[id] + position[p] + token_type[type], then LayerNorm.
        let flat: Vec<(u32, usize, u32)> = toks
            .iter()
            .flat_map(|(ids, types)| ids.iter().zip(types).enumerate().map(|(p, (&id, &t))| (id, p, t)))
            .collect();
        let mut x = vec![0.0f32; total * h];
        x.par_chunks_mut(h).zip(&flat).for_each(|(row, &(id, p, t))| {
            let (wr, pr, tr) = (id as usize * h, p * h, t as usize * h);
            for (k, v) in row.iter_mut().enumerate() {
                *v = self.word[wr + k] + self.position[pr + k] + self.token_type[tr + k];
            }
            layer_norm_inplace(row, &self.emb_ln_g, &self.emb_ln_b, eps);
        });

        let mut qkv = vec![0.0f32; total * 3 * h];
        let mut ctx = vec![0.0f32; total * h];
        let mut tmp = vec![0.0f32; total * h];
        let mut mid = vec![0.0f32; total * inter];
        let scale = 1.0 / (hd as f32).sqrt();
        for layer in &self.layers {
            // qkv (T, 3h) = x @ wqkv^T + bqkv.
            fill_rows(&mut qkv, &layer.bqkv, None);
            matmul(total, h, 3 * h, &x, Layout::Plain, &layer.wqkv, Layout::Transposed, &mut qkv, 1.0, threads);
            // Attention per text over its own rows only (packed batch: nothing to mask).
            let mut spans: Vec<(&[f32], &mut [f32])> = Vec::with_capacity(lens.len());
            let (mut q_rest, mut c_rest) = (&qkv[..], &mut ctx[..]);
            for &len in &lens {
                let (qa, qb) = q_rest.split_at(len * 3 * h);
                let (ca, cb) = c_rest.split_at_mut(len * h);
                spans.push((qa, ca));
                (q_rest, c_rest) = (qb, cb);
            }
            spans.into_par_iter().for_each(|(q, out)| attend(q, out, h, heads, scale));
            // x = LN(x + ctx @ wo^T + bo).
            fill_rows(&mut tmp, &layer.bo, Some(&x));
            matmul(total, h, h, &ctx, Layout::Plain, &layer.wo, Layout::Transposed, &mut tmp, 1.0, threads);
            std::mem::swap(&mut x, &mut tmp);
            x.par_chunks_mut(h).for_each(|r| layer_norm_inplace(r, &layer.ln1_g, &layer.ln1_b, eps));
            // mid (T, inter) = gelu(x @ wi^T + bi).
            fill_rows(&mut mid, &layer.bi, None);
            matmul(total, h, inter, &x, Layout::Plain, &layer.wi, Layout::Transposed, &mut mid, 1.0, threads);
            mid.par_chunks_mut(inter).for_each(gelu_inplace);
            // x = LN(x + mid @ wf^T + bf).
            fill_rows(&mut tmp, &layer.bf, Some(&x));
            matmul(total, inter, h, &mid, Layout::Plain, &layer.wf, Layout::Transposed, &mut tmp, 1.0, threads);
            std::mem::swap(&mut x, &mut tmp);
            x.par_chunks_mut(h).for_each(|r| layer_norm_inplace(r, &layer.ln2_g, &layer.ln2_b, eps));
        }
        x
    }
}

/// Set every row of `dst` (rows of `bias.len()`) to `bias`, plus the same row of `residual` if
/// given: the matmul then accumulates onto it (beta = 1), fusing bias and residual adds.
fn fill_rows(dst: &mut [f32], bias: &[f32], residual: Option<&[f32]>) {
    let n = bias.len();
    match residual {
        None => dst.par_chunks_mut(n).for_each(|r| r.copy_from_slice(bias)),
        Some(res) => dst.par_chunks_mut(n).zip(res.par_chunks(n)).for_each(|(r, x)| {
            for ((d, &b), &v) in r.iter_mut().zip(bias).zip(x) {
                *d = b + v;
            }
        }),
    }
}

/// Multi-head self-attention of one text. `qkv` is `(L, 3h)` (q | k | v per row), `out` `(L, h)`
/// receives the heads' outputs side by side. Per head: gather contiguous `(L, hd)` q (pre-scaled
/// by `1/sqrt(hd)`), k, v; scores `(L, L)` = q k^T; row softmax; `(L, hd)` = scores v.
fn attend(qkv: &[f32], out: &mut [f32], h: usize, heads: usize, scale: f32) {
    let hd = h / heads;
    let len = qkv.len() / (3 * h);
    let mut q = vec![0.0f32; len * hd];
    let mut k = vec![0.0f32; len * hd];
    let mut v = vec![0.0f32; len * hd];
    let mut s = vec![0.0f32; len * len];
    let mut o = vec![0.0f32; len * hd];
    for head in 0..heads {
        for t in 0..len {
            let row = &qkv[t * 3 * h..(t + 1) * 3 * h];
            let c = head * hd;
            for d in 0..hd {
                q[t * hd + d] = row[c + d] * scale;
                k[t * hd + d] = row[h + c + d];
                v[t * hd + d] = row[2 * h + c + d];
            }
        }
        matmul(len, hd, len, &q, Layout::Plain, &k, Layout::Transposed, &mut s, 0.0, 1);
        s.chunks_exact_mut(len).for_each(softmax_inplace);
        matmul(len, len, hd, &s, Layout::Plain, &v, Layout::Plain, &mut o, 0.0, 1);
        for t in 0..len {
            out[t * h + head * hd..t * h + (head + 1) * hd].copy_from_slice(&o[t * hd..(t + 1) * hd]);
        }
    }
}

/// Load `tokenizer.json`, switch off its own padding (the tokenizer.json of sentence-transformers
/// models pads to 128) and truncate to [`MAX_TEXT_TOKENS`] (special tokens are counted: the
/// tokenizers crate reserves room for the ones its post-processor adds).
fn load_tokenizer(path: &Path) -> Result<Tokenizer, TextError> {
    let err = |message: String| TextError::Tokenizer { path: path.to_path_buf(), message };
    if !path.is_file() {
        return Err(TextError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no tokenizer.json"),
        });
    }
    let mut tok = Tokenizer::from_file(path).map_err(|e| err(e.to_string()))?;
    tok.with_padding(None);
    tok.with_truncation(Some(TruncationParams { max_length: MAX_TEXT_TOKENS, ..Default::default() }))
        .map_err(|e| err(e.to_string()))?;
    Ok(tok)
}

impl TextEncoder for BertEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn dim(&self) -> usize {
        self.config.hidden_size
    }

    /// Tokenize in parallel, then run packed forwards of up to 256 texts each.
    fn encode(&self, texts: &[&str]) -> Result<Vec<TextEmbedding>, TextError> {
        let h = self.config.hidden_size;
        let mut out = Vec::with_capacity(texts.len());
        for chunk in texts.chunks(BATCH_TEXTS) {
            let toks = chunk.par_iter().map(|t| self.tokenize(t)).collect::<Result<Vec<_>, _>>()?;
            let x = self.forward(&toks);
            let mut off = 0;
            for (ids, _) in &toks {
                let len = ids.len();
                out.push(TextEmbedding { tokens: x[off * h..(off + len) * h].to_vec(), len });
                off += len;
            }
        }
        Ok(out)
    }
}
