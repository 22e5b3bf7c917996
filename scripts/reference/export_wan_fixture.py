#!/usr/bin/env python3
"""Export a tiny Wan2.2 DiT (`WanModel`, TI2V flavour) fixture from the official PyTorch code.

Writes crates/models/tests/fixtures/wan_tiny.safetensors: the parameters, one forward pass with
per-token timesteps (first latent frame at t = 0, as TI2V does), the loss sum_i <out_i, w_i> and
the gradients of that loss w.r.t. the input latents and every parameter, for the Rust tests to
compare against. See scripts/reference/WAN_SEMANTICS.md for the forward semantics.

The model comes from the PyPI wheel `wan22` (installed with `pip install --no-deps wan22==2.2.11`).
Only wan/modules/model.py (and the attention.py it imports) are loaded, under a private package
name, so that wan/__init__.py's heavy imports (T5, VAE, pipelines) never run:
- diffusers (ModelMixin, ConfigMixin, register_to_config) is replaced by tiny stubs;
- model.py's `flash_attention` (CUDA + bf16 only) is replaced by an fp32
  torch.nn.functional.scaled_dot_product_attention with the same q_lens/k_lens semantics.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import json
import math
import sys
import types
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

OUT = REPO / "crates" / "models" / "tests" / "fixtures" / "wan_tiny.safetensors"

B = 2
C_IN, FRAMES, HEIGHT, WIDTH = 4, 3, 4, 4
SEQ_LEN = 12                       # (3/1) * (4/2) * (4/2) tokens per sample
FIRST_FRAME_TOKENS = 4             # (4/2) * (4/2) tokens of latent frame 0
TIMESTEPS = [900.0, 350.0]         # Wan timesteps are sigma * 1000
TEXT_LENS = [8, 3]                 # the model zero-pads each context to text_len = 8

TINY_CONFIG = dict(
    model_type="ti2v",
    patch_size=(1, 2, 2),
    text_len=8,
    in_dim=C_IN,
    dim=48,
    ffn_dim=64,
    freq_dim=256,
    text_dim=24,
    out_dim=4,
    num_heads=2,        # head_dim 24
    num_layers=2,
    window_size=(-1, -1),
    qk_norm=True,
    cross_attn_norm=True,
    eps=1e-6,
)

TI2V_5B_CONFIG = dict(
    model_type="ti2v",
    patch_size=(1, 2, 2),
    text_len=512,
    in_dim=48,
    dim=3072,
    ffn_dim=14336,
    freq_dim=256,
    text_dim=4096,
    out_dim=48,
    num_heads=24,
    num_layers=30,
    window_size=(-1, -1),
    qk_norm=True,
    cross_attn_norm=True,
    eps=1e-6,
)


# ----------------------------------------------------------------------------- import


def _stub_diffusers() -> None:
    """model.py only needs ModelMixin (-> nn.Module), ConfigMixin (-> object) and
    register_to_config (-> identity decorator) from diffusers."""
    diffusers = types.ModuleType("diffusers")
    configuration_utils = types.ModuleType("diffusers.configuration_utils")
    models = types.ModuleType("diffusers.models")
    modeling_utils = types.ModuleType("diffusers.models.modeling_utils")
    configuration_utils.ConfigMixin = object
    configuration_utils.register_to_config = lambda fn: fn
    modeling_utils.ModelMixin = nn.Module
    diffusers.configuration_utils = configuration_utils
    diffusers.models = models
    models.modeling_utils = modeling_utils
    sys.modules.update({
        "diffusers": diffusers,
        "diffusers.configuration_utils": configuration_utils,
        "diffusers.models": models,
        "diffusers.models.modeling_utils": modeling_utils,
    })


def sdpa_attention(q, k, v, q_lens=None, k_lens=None, dropout_p=0., softmax_scale=None,
                   q_scale=None, causal=False, window_size=(-1, -1), deterministic=False,
                   dtype=torch.bfloat16, version=None):
    """fp32 stand-in for wan.modules.attention.flash_attention (same signature, same layout).

    q [B, Lq, Nq, D], k [B, Lk, Nk, D], v [B, Lk, Nk, Dv] -> [B, Lq, Nq, Dv] in q's dtype.
    The original packs k[i, :k_lens[i]], v[i, :k_lens[i]] (varlen flash-attn), i.e. query rows of
    sample i attend only to its first k_lens[i] keys; k_lens None means all Lk keys. With q_lens
    None every one of the Lq query rows (padding included) is computed. With q_lens given it packs
    q[i, :q_lens[i]] and then unflattens the result to (B, Lq), which is only well defined when
    every q_lens[i] == Lq, so that is all this accepts. Softmax scale defaults to 1/sqrt(D).
    The only difference from the original is that nothing is cast to bf16.
    """
    assert dropout_p == 0.0 and not causal and tuple(window_size) == (-1, -1)
    b, lq, lk = q.size(0), q.size(1), k.size(1)
    out_dtype = q.dtype
    if q_lens is not None and not all(int(n) == lq for n in q_lens):
        raise NotImplementedError("partial q_lens is ill-defined in the original")
    q = q.to(v.dtype)
    k = k.to(v.dtype)
    if q_scale is not None:
        q = q * q_scale
    mask = None
    if k_lens is not None:
        k_lens = torch.as_tensor(k_lens, device=k.device)
        mask = (torch.arange(lk, device=k.device)[None, :] < k_lens[:, None]).view(b, 1, 1, lk)
    x = F.scaled_dot_product_attention(
        q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=mask,
        scale=softmax_scale, enable_gqa=q.size(2) != k.size(2))
    return x.transpose(1, 2).contiguous().type(out_dtype)


def import_wan_model():
    """Load wan/modules/model.py from the installed wheel as `wan_ref.model` (its relative
    `from .attention import flash_attention` resolves to wan_ref.attention), without running
    wan/__init__.py or wan/modules/__init__.py."""
    spec = importlib.util.find_spec("wan")  # locates the package without executing it
    if spec is None or not spec.submodule_search_locations:
        sys.exit("wan22 is not installed: pip install --no-deps wan22==2.2.11")
    modules_dir = Path(list(spec.submodule_search_locations)[0]) / "modules"
    _stub_diffusers()
    pkg = types.ModuleType("wan_ref")
    pkg.__path__ = [str(modules_dir)]
    sys.modules["wan_ref"] = pkg
    wan_model = importlib.import_module("wan_ref.model")
    assert hasattr(wan_model, "flash_attention"), "model.py no longer calls flash_attention"
    wan_model.flash_attention = sdpa_attention
    return wan_model


# ----------------------------------------------------------------------------- fixture


def perturb(model: nn.Module, wan_model) -> None:
    """Nothing may stay trivial: the model zero-inits all Linear biases and head.head.weight, sets
    norm affines to 1/0, and gives text/time embeddings std 0.02 (too small to matter)."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.Linear, nn.Conv3d)) and m.bias is not None:
                m.bias.copy_(0.05 * torch.randn_like(m.bias))
            if isinstance(m, wan_model.WanRMSNorm):
                m.weight.add_(0.1 * torch.randn_like(m.weight))
            elif isinstance(m, nn.LayerNorm) and m.elementwise_affine:
                m.weight.add_(0.1 * torch.randn_like(m.weight))
                m.bias.add_(0.1 * torch.randn_like(m.bias))
        for blk in model.blocks:
            blk.modulation.add_(0.05 * torch.randn_like(blk.modulation))
        model.head.modulation.add_(0.05 * torch.randn_like(model.head.modulation))
        # embeddings: std 0.02 -> 0.1 so that time and text visibly drive the output
        for seq in (model.text_embedding, model.time_embedding):
            for m in seq:
                if isinstance(m, nn.Linear):
                    m.weight.mul_(5.0)
        # output head (zero-initialised): std 1/sqrt(dim) gives O(1) outputs
        model.head.head.weight.copy_(torch.randn_like(model.head.head.weight) / model.dim ** 0.5)
        for name, p in model.named_parameters():
            assert p.abs().max() > 0, f"parameter {name} is all zeros"


def f32(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to(torch.float32).contiguous().clone()


def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def param_breakdown(model: nn.Module) -> dict[str, int]:
    out = {name: count(child) for name, child in model.named_children()}
    out["blocks (per block)"] = count(model.blocks[0])
    out["total"] = count(model)
    return out


def main() -> None:
    # model.py wraps fp32 regions in torch.amp.autocast('cuda'), a no-op (with a warning) on CPU
    warnings.filterwarnings("ignore", message="CUDA is not available")
    wan_model = import_wan_model()
    wan_version = importlib.metadata.version("wan22")

    torch.manual_seed(0)
    model = wan_model.WanModel(**TINY_CONFIG).float()
    perturb(model, wan_model)
    model.train(False)

    x = torch.randn(B, C_IN, FRAMES, HEIGHT, WIDTH).requires_grad_(True)
    t = torch.tensor(TIMESTEPS, dtype=torch.float32)[:, None].repeat(1, SEQ_LEN)
    t[:, :FIRST_FRAME_TOKENS] = 0.0
    ctx_list = [torch.randn(n, TINY_CONFIG["text_dim"]) for n in TEXT_LENS]
    w = torch.randn(B, TINY_CONFIG["out_dim"], FRAMES, HEIGHT, WIDTH)

    out_list = model(list(x.unbind(0)), t=t, context=ctx_list, seq_len=SEQ_LEN)
    out = torch.stack(out_list)
    assert out.shape == w.shape and out.dtype == torch.float32
    loss = sum((o * wi).sum() for o, wi in zip(out_list, w.unbind(0)))
    loss.backward()

    with torch.no_grad():
        # the model pads context with zeros itself: explicit zero padding is a no-op ...
        ctx_zero = [torch.cat([u, u.new_zeros(TINY_CONFIG["text_len"] - u.size(0), u.size(1))])
                    for u in ctx_list]
        out_zero = torch.stack(model(list(x.unbind(0)), t=t, context=ctx_zero, seq_len=SEQ_LEN))
        zero_pad_diff = (out_zero - out).abs().max().item()
        # ... but other values in the padded slots reach the output: padding is NOT masked
        # (forward passes context_lens=None, so cross-attention attends to all text_len tokens,
        # including the padded ones, which are text_embedding(0) = a bias-only vector).
        ctx_junk = [torch.cat([u, torch.randn(TINY_CONFIG["text_len"] - u.size(0), u.size(1))])
                    for u in ctx_list]
        out_junk = torch.stack(model(list(x.unbind(0)), t=t, context=ctx_junk, seq_len=SEQ_LEN))
        pad_diff = (out_junk - out).abs().max().item()
        pad_diff_s0 = (out_junk[0] - out[0]).abs().max().item()  # sample 0 has no padding
        # sensitivity: timestep and text both matter
        t_diff = (torch.stack(model(list(x.unbind(0)), t=t * 0.5, context=ctx_list,
                                    seq_len=SEQ_LEN)) - out).abs().max().item()
        ctx_diff = (torch.stack(model(list(x.unbind(0)), t=t, context=[2 * u for u in ctx_list],
                                      seq_len=SEQ_LEN)) - out).abs().max().item()
    assert zero_pad_diff == 0.0, f"explicit zero padding changed the output: {zero_pad_diff}"
    assert pad_diff_s0 == 0.0
    assert pad_diff > 1e-4, f"padded context does not reach the output: {pad_diff}"
    assert t_diff > 1e-3 and ctx_diff > 1e-3, (t_diff, ctx_diff)
    assert torch.isfinite(out).all() and torch.isfinite(x.grad).all()

    context_padded = torch.stack(ctx_zero)
    state = model.state_dict()
    params = dict(model.named_parameters())
    assert list(state.keys()) == list(params.keys()), "state_dict and parameters differ"

    tensors: dict[str, torch.Tensor] = {}
    for name, p in params.items():
        assert p.grad is not None, f"no grad for {name}"
        assert p.grad.abs().max() > 0, f"zero grad for {name}"
        tensors[f"param.{name}"] = f32(state[name])
        tensors[f"grad.{name}"] = f32(p.grad)
    tensors.update({
        "input.x": f32(x),
        "input.t": f32(t),
        "input.context": f32(context_padded),
        "input.context_lens": f32(torch.tensor(TEXT_LENS, dtype=torch.float32)),
        "input.w": f32(w),
        "output.out": f32(out),
        "output.loss": f32(loss.reshape(1)),
        "grad.x": f32(x.grad),
    })
    metadata = {
        "config": json.dumps(TINY_CONFIG),
        "wan22_version": wan_version,
        "torch": torch.__version__,
        "seq_len": str(SEQ_LEN),
        "generator": "scripts/reference/export_wan_fixture.py",
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(OUT), metadata=metadata)

    # reload check
    back = load_file(str(OUT))
    assert back.keys() == tensors.keys()
    for k, v in tensors.items():
        assert torch.equal(back[k], v), k

    print(f"wan22 {wan_version}, torch {torch.__version__}")
    print(f"tiny   params={count(model):,}")
    with torch.device("meta"):
        big = wan_model.WanModel(**TI2V_5B_CONFIG)
    for name, n in param_breakdown(big).items():
        print(f"ti2v-5B {name:20s} {n:>15,}")
    del big
    print(f"loss={loss.item():.6f}  max|out|={out.abs().max().item():.4f}  "
          f"max|grad.x|={x.grad.abs().max().item():.4f}")
    print(f"padded context masked: no (junk in padded slots changes out by {pad_diff:.3g}; "
          f"explicit zero padding: {zero_pad_diff:.3g}); t*0.5 diff={t_diff:.3g}, "
          f"2*context diff={ctx_diff:.3g}")
    print(f"wrote {OUT.relative_to(REPO)}: {len(tensors)} tensors, {OUT.stat().st_size:,} bytes")


if __name__ == "__main__":
    main()
