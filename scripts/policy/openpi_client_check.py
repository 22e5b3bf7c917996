#!/usr/bin/env python3
"""Queries a `wbwam serve`-style server with the real openpi_client (0.1.2) and checks every answer.

Run by crates/policy/tests/server.rs against its test policy, whose actions are
    actions[t, j] = state_history[t % 16, j % n] + t / 2 + sum(image) + len(prompt)
(state_history: the state repeated 16 times when the request has none). Checks: the metadata frame, round
trips with and without "observation/state_history" (a float64 state included, as numpy makes by default),
"policy_timing" and "server_timing" in the replies, a malformed request answered with an error (openpi_client
raises RuntimeError on a text frame), a new connection after it, and GET /healthz.

Needs openpi_client (`pip install --no-deps openpi-client==0.1.2 typing_extensions`), numpy, msgpack and
websockets. Usage: openpi_client_check.py --port PORT [--host 127.0.0.1] [--horizon 8] [--dim 5]
"""

import argparse
import sys
import urllib.request

import numpy as np
from openpi_client import websocket_client_policy

HISTORY = 16


def expected(history, image, prompt, horizon, dim):
    t = np.arange(horizon)[:, None]
    j = np.arange(dim)[None, :]
    image_sum = 0.0 if image is None else float(image.astype(np.int64).sum())
    return history.astype(np.float64)[t % HISTORY, j % history.shape[1]] + t / 2.0 + image_sum + len(prompt)


def check(condition, what):
    if not condition:
        raise AssertionError(what)


def main(args):
    client = websocket_client_policy.WebsocketClientPolicy(host=args.host, port=args.port)
    meta = client.get_server_metadata()
    check(meta.get("name") == "wbwam-echo", f"metadata: {meta!r}")
    check(meta.get("action_horizon") == args.horizon and meta.get("action_dim") == args.dim, f"metadata: {meta!r}")

    rng = np.random.default_rng(0)
    checks = 0
    for steps, with_image in [(0, True), (5, False), (20, True)]:
        n = 36
        # Dyadic states: every sum of the test policy is exact in float32.
        states = np.array([[(i - 17) / 4 + t / 64 for i in range(n)] for t in range(steps + 1)], dtype=np.float32)
        history = states[-HISTORY:] if len(states) >= HISTORY else np.concatenate([np.repeat(states[:1], HISTORY - len(states), 0), states])
        image = rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8) if with_image else None
        prompt = f"walk {steps} steps"
        obs = {"observation/state": states[-1], "observation/state_history": history, "prompt": prompt}
        if image is not None:
            obs["observation/image"] = image
        result = client.infer(obs)
        actions = result["actions"]
        check(isinstance(actions, np.ndarray) and actions.dtype == np.float32, f"actions: {actions!r}")
        check(actions.shape == (args.horizon, args.dim), f"shape {actions.shape}")
        np.testing.assert_allclose(actions, expected(history, image, prompt, args.horizon, args.dim), rtol=0, atol=1e-4)
        check(isinstance(result["policy_timing"]["infer_ms"], float), f"policy_timing: {result.get('policy_timing')!r}")
        check(isinstance(result["server_timing"]["infer_ms"], float), f"server_timing: {result.get('server_timing')!r}")
        check(("prev_total_ms" in result["server_timing"]) == (checks > 0), f"server_timing: {result['server_timing']!r}")
        checks += 1

    # As openpi's LIBERO example sends it: no history, a float64 state: an episode's first step.
    state = np.array([0.5, -1.25, 3.0], dtype=np.float64)
    result = client.infer({"observation/state": state, "prompt": "wave"})
    tiled = np.tile(state.astype(np.float32), (HISTORY, 1))
    np.testing.assert_allclose(result["actions"], expected(tiled, None, "wave", args.horizon, args.dim), rtol=0, atol=1e-4)
    checks += 1

    # A malformed request: the server's text frame becomes openpi_client's RuntimeError.
    try:
        client.infer({"prompt": "no state"})
    except RuntimeError as e:
        check("Error in inference server" in str(e) and "missing key" in str(e), f"error: {e}")
    else:
        raise AssertionError("a request without observation/state was answered")
    checks += 1

    # The server closed that connection; a new client is served.
    client = websocket_client_policy.WebsocketClientPolicy(host=args.host, port=args.port)
    result = client.infer({"observation/state": np.ones(2, dtype=np.float32), "prompt": ""})
    np.testing.assert_allclose(result["actions"], expected(np.ones((HISTORY, 2)), None, "", args.horizon, args.dim), rtol=0, atol=1e-4)
    checks += 1

    with urllib.request.urlopen(f"http://{args.host}:{args.port}/healthz", timeout=10) as response:
        body = response.read()
        check(response.status == 200 and body == b"OK\n", f"/healthz: {response.status} {body!r}")
    checks += 1
    print(f"openpi_client_check: ok ({checks} checks)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--horizon", type=int, default=8)
    parser.add_argument("--dim", type=int, default=5)
    try:
        main(parser.parse_args())
    except AssertionError as e:
        print(f"openpi_client_check: FAILED: {e}", file=sys.stderr)
        sys.exit(1)
