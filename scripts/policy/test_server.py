#!/usr/bin/env python3
"""A small openpi-style policy server for the end-to-end test of crates/policy (tests/openpi_server.rs).

Written from the documented message format, without openpi: websockets (asyncio server, as openpi's
`WebsocketPolicyServer`), msgpack and numpy. The protocol:

- on connect the server sends its metadata, a msgpack map;
- each request is one binary message, the msgpack of the observation dict, numpy arrays encoded as
  {b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape} and numpy scalars as
  {b"__npgeneric__": True, b"data": value.item(), b"dtype": dtype.str}; beside "observation/state" (n,)
  the motion history "observation/state_history", float32 (HISTORY, n), oldest first, its last row the
  state; a request without it is an episode's first step: the state repeated HISTORY times;
- each reply is one binary message, {"actions": array (HORIZON, DIM), "server_timing": {...}};
- on an error the server sends the traceback as a text message and closes with code 1011.

The actions are a deterministic function of the observation, so the client can check them exactly:
    actions[t, j] = state[j % len(state)] + t + 1000 * mean(image)      (mean 0 without an image)
computed in float64 and sent as float32. Some prompts are test hooks: "float64" sends float64,
"big-endian" sends >f4, "int32" sends int32 (which a client must refuse), "slow" waits 2 s before
replying, "raise" fails on the server, "history" echoes the motion history as
    actions[t, j] = state_history[t % HISTORY, j % len(state)]
(after the server-side fill, so a request without the key echoes the state repeated).

With --hold V0,V1,...,V33 [--ramp R] the server ignores the observation's content (after checking it) and
always replies with that action repeated HORIZON times, row t adding R * t to dimension 7: the
simulator's evaluator test runs a rollout through it and compares with the same rows replayed in process.

Usage: test_server.py --port PORT [--host 127.0.0.1] [--startup-delay S] [--ping-interval S] [--hold V,...]
"""

import argparse
import asyncio
import sys
import traceback

import msgpack
import numpy as np
import websockets
import websockets.asyncio.server
import websockets.frames

HORIZON, DIM = 32, 34
HISTORY = 16

HOLD = None
RAMP = 0.0

METADATA = {
    "name": "wbwam-test-server",
    "action_horizon": np.int64(HORIZON),
    "action_dim": DIM,
    "state_scale": np.array([0.5, 2.0], dtype=np.float32),
}


def encode_numpy(obj):
    """msgpack `default` hook: numpy arrays and scalars as tagged maps."""
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot pack {type(obj)}")


def decode_numpy(obj):
    """msgpack `object_hook`: tagged maps back to numpy arrays and scalars."""
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(obj):
    return msgpack.packb(obj, default=encode_numpy)


def unpack(data):
    return msgpack.unpackb(data, object_hook=decode_numpy)


def state_history(obs, state):
    """The motion history (HISTORY, n) of a request; without the key, the state repeated HISTORY times."""
    history = obs.get("observation/state_history")
    if history is None:
        return np.tile(state, (HISTORY, 1))
    if not (isinstance(history, np.ndarray) and history.dtype == np.float32 and history.shape == (HISTORY, state.size)):
        raise ValueError(f"observation/state_history must be float32 ({HISTORY}, {state.size}), got {history!r}")
    if not np.array_equal(history[-1], state):
        raise ValueError("the newest row of observation/state_history must equal observation/state")
    return history


def respond(obs):
    """The reply to one observation; raises on anything a correct client would not send."""
    state = obs["observation/state"]
    if not (isinstance(state, np.ndarray) and state.dtype == np.float32 and state.ndim == 1 and state.size > 0):
        raise ValueError(f"observation/state must be a non-empty float32 vector, got {state!r}")
    history = state_history(obs, state)
    image = obs.get("observation/image")
    if image is not None and not (image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3):
        raise ValueError(f"observation/image must be uint8 (H, W, 3), got {image.dtype} {image.shape}")
    prompt = obs["prompt"]
    if not isinstance(prompt, str):
        raise ValueError(f"prompt must be a str, got {type(prompt)}")
    if prompt == "raise":
        raise RuntimeError("deliberate test failure")
    if HOLD is not None:
        # Row t adds RAMP * t to dimension 7, so rows differ and their order shows.
        actions = np.tile(HOLD, (HORIZON, 1))
        actions[:, 7] += RAMP * np.arange(HORIZON)
        return {"actions": actions.astype("<f4")}
    if prompt == "history":
        t = np.arange(HORIZON)[:, None] % HISTORY
        j = np.arange(DIM)[None, :] % state.size
        return {"actions": history[t, j].astype("<f4")}
    mean = float(image.mean()) if image is not None else 0.0
    t = np.arange(HORIZON)[:, None]
    j = np.arange(DIM)[None, :]
    actions = state.astype(np.float64)[j % state.size] + t + 1000.0 * mean
    dtype = {"float64": "<f8", "big-endian": ">f4", "int32": "<i4"}.get(prompt, "<f4")
    return {"actions": actions.astype(dtype), "server_timing": {"infer_ms": 0.0}}


async def handler(websocket):
    await websocket.send(pack(METADATA))
    while True:
        try:
            obs = unpack(await websocket.recv())
            if obs.get("prompt") == "slow":
                await asyncio.sleep(2.0)
            await websocket.send(pack(respond(obs)))
        except websockets.ConnectionClosed:
            return
        except Exception:
            await websocket.send(traceback.format_exc())
            await websocket.close(
                code=websockets.frames.CloseCode.INTERNAL_ERROR,
                reason="Internal server error. Traceback included in previous frame.",
            )
            return


async def main(args):
    # A server that is not up yet refuses connections: the client must retry.
    await asyncio.sleep(args.startup_delay)
    async with websockets.asyncio.server.serve(
        handler,
        args.host,
        args.port,
        compression=None,
        max_size=None,
        ping_interval=args.ping_interval,
        ping_timeout=args.ping_interval,
    ) as server:
        print(f"test_server: listening on ws://{args.host}:{args.port}", file=sys.stderr, flush=True)
        await server.serve_forever()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--startup-delay", type=float, default=0.0, help="seconds to wait before listening")
    parser.add_argument("--ping-interval", type=float, default=20.0, help="keepalive ping interval and timeout (s)")
    parser.add_argument("--hold", default=None, help="comma-separated action to send for every observation")
    parser.add_argument("--ramp", type=float, default=0.0, help="with --hold: add RAMP * row to dimension 7")
    args = parser.parse_args()
    if args.hold is not None:
        HOLD = np.array([float(v) for v in args.hold.split(",")], dtype=np.float64)
        RAMP = args.ramp
    asyncio.run(main(args))
