#!/usr/bin/env python3
"""Checks a LeRobot v2.1 dataset written by wbwam's DatasetWriter with pyarrow and numpy only.

    check_dataset.py DATASET EXPECTED.json [--sample SAMPLE_DATASET]

EXPECTED.json (written by the Rust test) holds what the writer was given: fps, the float32
features as [key, dim] pairs in column order, the video features, and per episode its task index, first global
frame index and every column's values. The script checks, independently of wbwam's reader:

- meta/info.json: version, totals, chunking, the path templates, feature shapes;
- every episode parquet: Arrow types (fixed_size_list<float32>[dim], float32, int64), the
  parquet physical layout and the `huggingface` schema metadata, all as in SAMPLE_DATASET's
  file when given (a LeRobot-written dataset), and the values, exactly;
- the video files at info.json's video_path template;
- tasks.jsonl, episodes.jsonl and episodes_stats.jsonl against stats numpy computes here.

Prints one line per dataset and exits 0 when everything holds; raises on the first failure.
"""

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

INDEX_COLUMNS = ["frame_index", "episode_index", "index", "task_index"]


def fail(message):
    raise SystemExit(f"check_dataset: {message}")


def expect(condition, message):
    if not condition:
        fail(message)


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def close(a, b, what, rtol=1e-9, atol=1e-12):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    expect(a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}")
    expect(np.allclose(a, b, rtol=rtol, atol=atol), f"{what}: {a.ravel()[:6]} != {b.ravel()[:6]}")


def column_layout(parquet_file, name):
    """(physical type, max definition level, max repetition level) of column `name`'s leaf."""
    schema = parquet_file.metadata.schema
    for i in range(len(schema)):
        column = schema.column(i)
        if column.path.split(".list.")[0] == name or column.path == name:
            return column.physical_type, column.max_definition_level, column.max_repetition_level
    fail(f"{parquet_file}: no parquet column {name}")


def check_against_sample(ours, sample_path, float_features):
    """Column by column, our file is typed and laid out like the sample's same-kind columns."""
    sample = pq.ParquetFile(sample_path)
    sample_schema = sample.schema_arrow
    vector = next(f.name for f in sample_schema if pa.types.is_fixed_size_list(f.type))
    kinds = {key: vector for key in float_features}
    kinds.update({name: name for name in ["timestamp", *INDEX_COLUMNS]})
    for name, sample_name in kinds.items():
        ours_type = ours.schema_arrow.field(name).type
        sample_type = sample_schema.field(sample_name).type
        if pa.types.is_fixed_size_list(sample_type):
            expect(pa.types.is_fixed_size_list(ours_type), f"{name}: {ours_type}, the sample has {sample_type}")
            expect(ours_type.value_type == sample_type.value_type, f"{name}: {ours_type} vs {sample_type}")
        else:
            expect(ours_type == sample_type, f"{name}: {ours_type}, the sample has {sample_type}")
        expect(
            column_layout(ours, name) == column_layout(sample, sample_name),
            f"{name}: parquet layout {column_layout(ours, name)} vs the sample's {column_layout(sample, sample_name)}",
        )
    expect(ours.metadata.row_group(0).column(0).compression == "SNAPPY", "first column is not SNAPPY-compressed")
    expect(b"huggingface" in sample_schema.metadata, "the sample itself has no huggingface metadata")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("expected", type=Path)
    parser.add_argument("--sample", type=Path, help="a LeRobot-written dataset whose episode 0 types are the reference")
    args = parser.parse_args()
    root = args.dataset
    expected = json.loads(args.expected.read_text())
    fps = expected["fps"]
    float_features = dict(expected["float_features"])  # [[key, dim], ...] in column order
    video_features = expected["video_features"]
    episodes = expected["episodes"]
    total_frames = sum(e["frames"] for e in episodes)

    info = json.loads((root / "meta/info.json").read_text())
    expect(info["codebase_version"] == "v2.1", f"codebase_version {info['codebase_version']}")
    for key, value in [
        ("total_episodes", len(episodes)),
        ("total_frames", total_frames),
        ("total_tasks", expected["total_tasks"]),
        ("total_videos", len(episodes) * len(video_features)),
        ("total_chunks", math.ceil(len(episodes) / 1000)),
        ("chunks_size", 1000),
        ("fps", fps),
    ]:
        expect(info[key] == value, f"info.json {key} = {info[key]}, expected {value}")
    expect(info["splits"] == {"train": f"0:{len(episodes)}"}, f"splits {info['splits']}")
    features = info["features"]
    for key, dim in float_features.items():
        expect(features[key]["dtype"] == "float32" and features[key]["shape"] == [dim], f"feature {key}: {features[key]}")
    for key in video_features:
        f = features[key]
        expect(f["dtype"] == "video" and f["info"]["video.fps"] == fps, f"feature {key}: {f}")
        expect(f["shape"] == [f["info"]["video.height"], f["info"]["video.width"], 3], f"feature {key}: {f}")
    for name in ["timestamp", *INDEX_COLUMNS]:
        expect(features[name]["shape"] == [1], f"feature {name}: {features[name]}")

    tasks = read_jsonl(root / "meta/tasks.jsonl")
    expect([t["task_index"] for t in tasks] == list(range(expected["total_tasks"])), f"tasks.jsonl {tasks}")
    episodes_meta = read_jsonl(root / "meta/episodes.jsonl")
    stats_meta = read_jsonl(root / "meta/episodes_stats.jsonl")
    expect(len(episodes_meta) == len(episodes) == len(stats_meta), "episodes.jsonl / episodes_stats.jsonl lengths")

    for e, meta, stats in zip(episodes, episodes_meta, stats_meta):
        i, frames = e["episode_index"], e["frames"]
        chunk = i // info["chunks_size"]
        path = root / info["data_path"].format(episode_chunk=chunk, episode_index=i)
        parquet = pq.ParquetFile(path)
        schema = parquet.schema_arrow
        expect(schema.names == [*float_features, "timestamp", *INDEX_COLUMNS], f"{path}: columns {schema.names}")
        for key, dim in float_features.items():
            expect(schema.field(key).type == pa.list_(pa.float32(), dim), f"{path}: {key} is {schema.field(key).type}")
        expect(schema.field("timestamp").type == pa.float32(), f"{path}: timestamp is {schema.field('timestamp').type}")
        for name in INDEX_COLUMNS:
            expect(schema.field(name).type == pa.int64(), f"{path}: {name} is {schema.field(name).type}")
        hf = json.loads(schema.metadata[b"huggingface"])["info"]["features"]
        expect(list(hf) == schema.names, f"{path}: huggingface features {list(hf)}")
        for key, dim in float_features.items():
            expect(hf[key]["_type"] == "Sequence" and hf[key]["length"] == dim, f"{path}: huggingface {key}: {hf[key]}")
        if args.sample is not None and i == 0:
            sample_file = args.sample / "data/chunk-000/episode_000000.parquet"
            check_against_sample(parquet, sample_file, float_features)

        table = parquet.read()
        expect(table.num_rows == frames, f"{path}: {table.num_rows} rows, expected {frames}")
        for key, rows in e["columns"].items():
            got = table.column(key).to_pylist()
            expect(got == rows, f"{path}: {key} values differ from what the writer was given")
        data = {name: table.column(name).to_numpy() for name in ["timestamp", *INDEX_COLUMNS]}
        expect(np.array_equal(data["timestamp"], (np.arange(frames) / fps).astype(np.float32)), f"{path}: timestamps")
        expect(np.array_equal(data["frame_index"], np.arange(frames)), f"{path}: frame_index")
        expect(np.all(data["episode_index"] == i), f"{path}: episode_index")
        expect(np.array_equal(data["index"], e["first_index"] + np.arange(frames)), f"{path}: index")
        expect(np.all(data["task_index"] == e["task_index"]), f"{path}: task_index")

        for key in video_features:
            video = root / info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=i)
            expect(video.is_file(), f"missing video {video}")

        expect(meta["episode_index"] == i and meta["length"] == frames, f"episodes.jsonl line {meta}")
        expect(meta["tasks"] == [tasks[e["task_index"]]["task"]], f"episodes.jsonl tasks {meta['tasks']}")
        expect(stats["episode_index"] == i, f"episodes_stats.jsonl line {i}: {stats['episode_index']}")
        arrays = {key: np.asarray(e["columns"][key], dtype=np.float64) for key in float_features}
        arrays.update({name: data[name].astype(np.float64) for name in data})
        for key, values in arrays.items():
            s = stats["stats"][key]
            expect(list(s) == ["min", "max", "mean", "std", "count"], f"stats {key}: keys {list(s)}")
            if values.ndim == 1:
                values = values[:, None]
            close(s["min"], values.min(axis=0), f"episode {i} stats {key} min")
            close(s["max"], values.max(axis=0), f"episode {i} stats {key} max")
            close(s["mean"], values.mean(axis=0), f"episode {i} stats {key} mean")
            close(s["std"], values.std(axis=0), f"episode {i} stats {key} std")
            expect(s["count"] == [frames], f"episode {i} stats {key} count {s['count']}")
        for key in video_features:
            s = stats["stats"][key]
            for name in ["min", "max", "mean", "std"]:
                shape = np.asarray(s[name]).shape
                expect(shape == (3, 1, 1), f"episode {i} stats {key} {name} shape {shape}")
                expect(np.all((0 <= np.asarray(s[name])) & (np.asarray(s[name]) <= 1)), f"stats {key} {name} outside [0, 1]")

    sample = f", types as in {args.sample}" if args.sample else ""
    print(f"check_dataset: {root}: {len(episodes)} episodes, {total_frames} frames, all checks passed{sample}")


if __name__ == "__main__":
    sys.exit(main())
