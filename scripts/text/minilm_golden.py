#!/usr/bin/env python3
"""Independent reference for crates/text: all-MiniLM-L6-v2 forward in numpy (float64), no torch.

Tokenizes with a small BERT basic tokenizer + greedy WordPiece over the vocabulary of
tokenizer.json (not the `tokenizers` library the Rust crate uses), runs the post-norm BERT encoder
with the erf GELU, mean-pools over all tokens ([CLS] and [SEP] included) and L2-normalizes, as the
model card says. Prints the token ids and the first 8 pooled values; crates/text/tests/minilm.rs
holds the values printed for "a person waves with the right hand".

Needs numpy and safetensors (`pip install numpy safetensors`).

    python3 scripts/text/minilm_golden.py [--model DIR] [TEXT ...]

DIR defaults to $WBWAM_CACHE/all-MiniLM-L6-v2, else ~/.cache/wbwam/all-MiniLM-L6-v2 (where
`wbwam text fetch` puts it).
"""
import argparse
import json
import math
import os
import unicodedata

import numpy as np
from safetensors.numpy import load_file

MAX_TOKENS = 32


def default_model_dir():
    root = os.environ.get("WBWAM_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "wbwam")
    return os.path.join(root, "all-MiniLM-L6-v2")


def is_punct(ch):
    cp = ord(ch)
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(ch).startswith("P")


def basic_tokens(text):
    """BERT BasicTokenizer, uncased: clean, lowercase, strip accents, split on space and punctuation."""
    kept = []
    for ch in text:
        if ord(ch) in (0, 0xFFFD) or (unicodedata.category(ch) in ("Cc", "Cf") and ch not in "\t\n\r"):
            continue
        kept.append(" " if ch.isspace() else ch)
    text = "".join(kept)
    text = unicodedata.normalize("NFD", text.lower())
    text = "".join(ch for ch in text if unicodedata.category(ch) != "Mn")
    out = []
    for word in text.split():
        cur = ""
        for ch in word:
            if is_punct(ch):
                if cur:
                    out.append(cur)
                out.append(ch)
                cur = ""
            else:
                cur += ch
        if cur:
            out.append(cur)
    return out


def wordpiece(word, vocab, unk="[UNK]"):
    if len(word) > 100:
        return [vocab[unk]]
    ids, start = [], 0
    while start < len(word):
        end, found = len(word), None
        while start < end:
            piece = word[start:end] if start == 0 else "##" + word[start:end]
            if piece in vocab:
                found = vocab[piece]
                break
            end -= 1
        if found is None:
            return [vocab[unk]]
        ids.append(found)
        start = end
    return ids


def tokenize(text, vocab):
    ids = [i for w in basic_tokens(text) for i in wordpiece(w, vocab)]
    return [vocab["[CLS]"]] + ids[: MAX_TOKENS - 2] + [vocab["[SEP]"]]


def layer_norm(x, g, b, eps):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * g + b


_erf = np.vectorize(math.erf)


def gelu(x):
    return 0.5 * x * (1.0 + _erf(x / math.sqrt(2.0)))


def encode(ids, w, cfg):
    p = "bert." if "bert.embeddings.word_embeddings.weight" in w else ""
    W = lambda n: w[p + n].astype(np.float64)
    h, heads, eps = cfg["hidden_size"], cfg["num_attention_heads"], cfg["layer_norm_eps"]
    hd, n = h // heads, len(ids)
    x = W("embeddings.word_embeddings.weight")[ids] + W("embeddings.position_embeddings.weight")[:n] \
        + W("embeddings.token_type_embeddings.weight")[0]
    x = layer_norm(x, W("embeddings.LayerNorm.weight"), W("embeddings.LayerNorm.bias"), eps)
    lin = lambda v, name: v @ W(name + ".weight").T + W(name + ".bias")
    for l in range(cfg["num_hidden_layers"]):
        q = f"encoder.layer.{l}."
        split = lambda v: v.reshape(n, heads, hd).transpose(1, 0, 2)
        qh = split(lin(x, q + "attention.self.query"))
        kh = split(lin(x, q + "attention.self.key"))
        vh = split(lin(x, q + "attention.self.value"))
        s = qh @ kh.transpose(0, 2, 1) / math.sqrt(hd)
        s = np.exp(s - s.max(-1, keepdims=True))
        s /= s.sum(-1, keepdims=True)
        ctx = (s @ vh).transpose(1, 0, 2).reshape(n, h)
        x = layer_norm(x + lin(ctx, q + "attention.output.dense"),
                       W(q + "attention.output.LayerNorm.weight"), W(q + "attention.output.LayerNorm.bias"), eps)
        f = lin(gelu(lin(x, q + "intermediate.dense")), q + "output.dense")
        x = layer_norm(x + f, W(q + "output.LayerNorm.weight"), W(q + "output.LayerNorm.bias"), eps)
    return x


def pooled(tokens):
    m = tokens.mean(0)
    return m / np.linalg.norm(m)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=default_model_dir())
    ap.add_argument("texts", nargs="*", default=["a person waves with the right hand"])
    a = ap.parse_args()
    cfg = json.load(open(os.path.join(a.model, "config.json")))
    vocab = json.load(open(os.path.join(a.model, "tokenizer.json")))["model"]["vocab"]
    w = load_file(os.path.join(a.model, "model.safetensors"))
    for text in a.texts:
        ids = tokenize(text, vocab)
        v = pooled(encode(ids, w, cfg))
        print(json.dumps(text), "ids", ids)
        print("  pooled[:8]", ", ".join("%.7f" % x for x in v[:8]))
    if len(a.texts) >= 2:
        vs = [pooled(encode(tokenize(t, vocab), w, cfg)) for t in a.texts]
        for i in range(1, len(vs)):
            print("cos(0, %d) = %.6f" % (i, float(vs[0] @ vs[i])))


if __name__ == "__main__":
    main()
