#!/usr/bin/env python3
"""Export a tiny Motion Expert fixture from the PyTorch reference.

Writes crates/models/tests/fixtures/motion_expert_tiny.safetensors: the parameters, one
forward pass (velocity), the flow-matching loss and every parameter's gradient, and a 4-step
Euler sample, for the Rust tests to compare against.

The reference model is imported from /work/shared/reference (override with the env variable
WBWAM_REFERENCE_DIR). See scripts/reference/README.md.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
REFERENCE_DIR = Path(os.environ.get("WBWAM_REFERENCE_DIR", REPO.parent / "shared" / "reference"))
sys.path.insert(0, str(REFERENCE_DIR))

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

from motion_expert_torch import (  # noqa: E402
    PRESETS,
    MotionExpert,
    count_params,
    sample_euler,
)

OUT = REPO / "crates" / "models" / "tests" / "fixtures" / "motion_expert_tiny.safetensors"

B, L = 3, 6
VALID_LENS = [6, 3, 1]
SIGMA = [0.9, 0.35, 0.05]
STEPS = 4


def tiny_config():
    # inner width 3 * 8 = 24 differs from dim 32 on purpose
    return replace(PRESETS["train"], dim=32, depth=2, num_heads=3, head_dim=8, ffn_dim=48,
                   text_dim=20, attn_impl="naive")


def perturb(model: MotionExpert) -> None:
    """Make norm affines non-trivial and embeddings large enough to matter."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.LayerNorm) and m.elementwise_affine:
                m.weight.copy_(1 + 0.2 * torch.randn_like(m.weight))
                m.bias.copy_(0.1 * torch.randn_like(m.bias))
            elif isinstance(m, nn.RMSNorm):
                m.weight.copy_(1 + 0.2 * torch.randn_like(m.weight))
        model.pos_emb.copy_(torch.randn_like(model.pos_emb) * 0.3)
        model.type_emb.copy_(torch.randn_like(model.type_emb) * 0.3)


def f32(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to(torch.float32).contiguous().clone()


def main() -> None:
    cfg = tiny_config()
    torch.manual_seed(1234)
    model = MotionExpert(cfg)
    perturb(model)

    hist = torch.randn(B, cfg.hist_len, cfg.motion_dim)
    fut = torch.randn(B, cfg.fut_len, cfg.motion_dim)
    text = torch.randn(B, L, cfg.text_dim)
    mask = torch.arange(L)[None, :] < torch.tensor(VALID_LENS)[:, None]
    text[~mask] = 1e3  # masking must make these irrelevant
    sigma = torch.tensor(SIGMA, dtype=torch.float32)
    eps = torch.randn(B, cfg.fut_len, cfg.motion_dim)

    s = sigma[:, None, None]
    x_s = (1 - s) * fut + s * eps
    velocity = model(hist, x_s, sigma, text, mask)
    loss = F.mse_loss(velocity, eps - fut)
    loss.backward()

    noise = torch.randn(B, cfg.fut_len, cfg.motion_dim)
    sample = sample_euler(model, hist, text, mask, steps=STEPS, noise=noise)

    # sanity: padded text really is masked
    with torch.no_grad():
        text0 = text.clone()
        text0[~mask] = 0.0
        v0 = model(hist, x_s, sigma, text0, mask)
        pad_diff = (v0 - velocity).abs().max().item()
    assert pad_diff < 1e-5, f"padded text leaks into the output: {pad_diff}"
    assert torch.isfinite(velocity).all() and torch.isfinite(sample).all()

    state = model.state_dict()
    params = dict(model.named_parameters())
    assert list(state.keys()) == list(params.keys()), "state_dict and parameters differ"

    tensors: dict[str, torch.Tensor] = {}
    for name, p in params.items():
        assert p.grad is not None, f"no grad for {name}"
        tensors[f"param.{name}"] = f32(state[name])
        tensors[f"grad.{name}"] = f32(p.grad)
    tensors.update({
        "input.hist": f32(hist),
        "input.fut": f32(fut),
        "input.text": f32(text),
        "input.mask": f32(mask.to(torch.float32)),
        "input.sigma": f32(sigma),
        "input.eps": f32(eps),
        "output.velocity": f32(velocity),
        "output.loss": f32(loss.reshape(1)),
        "sample.noise": f32(noise),
        "output.sample": f32(sample),
    })
    metadata = {
        "config": json.dumps(asdict(cfg)),
        "torch": torch.__version__,
        "generator": "scripts/reference/export_fixture.py",
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(OUT), metadata=metadata)

    # reload check
    back = load_file(str(OUT))
    assert back.keys() == tensors.keys()
    for k, v in tensors.items():
        assert torch.equal(back[k], v), k

    print(f"tiny   params={count_params(model):,}")
    for name, pcfg in PRESETS.items():
        with torch.device("meta"):
            m = MotionExpert(pcfg)
        print(f"{name:6s} params={count_params(m):,}")
        del m
    print(f"loss={loss.item():.6f}  padded-text max diff={pad_diff:.3g}")
    print(f"wrote {OUT.relative_to(REPO)}: {len(tensors)} tensors, {OUT.stat().st_size:,} bytes")


if __name__ == "__main__":
    main()
