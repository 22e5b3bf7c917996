#!/usr/bin/env python3
"""Reads a `wbwam sim demos` dataset without wbwam: pyarrow for the parquet, PyAV for the videos.

Checks, per episode: the column types (fixed_size_list<float32> for the vectors, as LeRobot writes),
that the video has one frame per parquet row, that each decoded frame's time (pts * time_base) is
within 1e-4 s of the row's `timestamp`, and, for episodes given with --raw EPISODE=FILE (raw RGB
frames, 224x224x3 u8 each, as rendered), the PSNR of every decoded frame against the rendered one.
Prints one JSON line per episode: {"episode", "frames", "video_frames", "max_dt", "min_psnr"}.

Usage: check_demos.py DATASET [--raw 0=frames.rgb ...]
"""

import argparse
import json
import pathlib
import sys

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--raw", action="append", default=[])
    args = ap.parse_args()
    root = pathlib.Path(args.dataset)
    info = json.loads((root / "meta" / "info.json").read_text())
    raw = {int(k): v for k, v in (r.split("=", 1) for r in args.raw)}
    key = next(k for k, f in info["features"].items() if f["dtype"] == "video")
    for ep in range(info["total_episodes"]):
        chunk = ep // info["chunks_size"]
        table = pq.read_table(root / info["data_path"].format(episode_chunk=chunk, episode_index=ep))
        for name, dim in (("observation.state", 36), ("action", 34)):
            t = table.schema.field(name).type
            if t != pa.list_(pa.float32(), dim):
                sys.exit(f"episode {ep}: {name} is {t}, expected fixed_size_list<float>[{dim}]")
        stamps = table.column("timestamp").to_numpy()
        video = root / info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=ep)
        frames = []
        times = []
        with av.open(str(video)) as container:
            for frame in container.decode(video=0):
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(float(frame.pts * frame.time_base))
        n = min(len(times), len(stamps))
        max_dt = float(np.max(np.abs(np.array(times[:n]) - stamps[:n]))) if n else float("inf")
        min_psnr = None
        if ep in raw:
            rendered = np.fromfile(raw[ep], dtype=np.uint8).reshape(-1, 224, 224, 3)
            psnrs = []
            for a, b in zip(frames, rendered):
                mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
                psnrs.append(float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse))
            if len(rendered) != len(frames):
                sys.exit(f"episode {ep}: {len(rendered)} rendered frames, {len(frames)} decoded")
            min_psnr = min(psnrs)
        print(json.dumps({"episode": ep, "frames": len(stamps), "video_frames": len(frames), "max_dt": max_dt, "min_psnr": min_psnr}))


if __name__ == "__main__":
    main()
