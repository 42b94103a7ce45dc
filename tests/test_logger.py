"""Tests for mamba_rl.logger: JSON lines, appending on reopen, NaN handling, TensorBoard files."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.logger import RunLogger, read_metrics


def test_each_log_call_writes_one_flushed_json_line(tmp_path: Path) -> None:
    logger = RunLogger(tmp_path, use_tensorboard=False)
    logger.log(10, {"return": 1.5, "updates": 3})
    # Flushed before close: another reader sees the line at once.
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 1
    first = json.loads(lines[0])
    assert first["step"] == 10 and first["return"] == 1.5 and first["updates"] == 3
    assert isinstance(first["time"], float) and 0.0 <= first["time"] < 60.0

    logger.log(20, {"return": np.float32(2.25), "loss": jnp.asarray(0.5), "flag": np.bool_(True)})
    logger.close()
    records = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in records] == [10, 20]
    assert records[1]["return"] == 2.25 and records[1]["loss"] == 0.5 and records[1]["flag"] == 1
    assert records[1]["time"] >= records[0]["time"]


def test_reopening_appends_and_never_truncates(tmp_path: Path) -> None:
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(1, {"a": 1.0})
        logger.log(2, {"a": 2.0})
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(3, {"a": 3.0})
    assert [r["step"] for r in read_metrics(tmp_path)] == [1, 2, 3]


def test_a_cut_short_last_line_does_not_swallow_the_next_record(tmp_path: Path) -> None:
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(1, {"a": 1.0})
    with open(tmp_path / "metrics.jsonl", "a") as file:
        file.write('{"step": 2, "a"')  # what a crash mid-write leaves
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(3, {"a": 3.0})
    with pytest.warns(UserWarning, match=":2: skipping"):
        records = read_metrics(tmp_path)
    assert [r["step"] for r in records] == [1, 3]


def test_non_finite_values_become_null(tmp_path: Path) -> None:
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(5, {"nan": float("nan"), "inf": np.float32(np.inf), "ok": 1.0})
    raw = (tmp_path / "metrics.jsonl").read_text()
    assert "NaN" not in raw and "Infinity" not in raw
    record = json.loads(raw)
    assert record["nan"] is None and record["inf"] is None and record["ok"] == 1.0
    read_back = read_metrics(tmp_path)[0]
    assert math.isnan(read_back["nan"]) and read_back["ok"] == 1.0


def test_bad_metrics_raise(tmp_path: Path) -> None:
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        with pytest.raises(TypeError, match="'name'"):
            logger.log(1, {"name": "text"})
        with pytest.raises(ValueError, match="reserved"):
            logger.log(1, {"step": 3})
    with pytest.raises(RuntimeError, match="closed"):
        logger.log(2, {"a": 1.0})


def test_tensorboard_event_file_holds_the_scalars(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as logger:
        logger.log(100, {"eval/return": 7.5, "loss": float("nan")})
        logger.log(200, {"eval/return": 8.5})
    event_files = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert len(event_files) == 1 and event_files[0].stat().st_size > 0
    scalars = read_tensorboard_scalars(event_files[0])
    assert scalars == [("eval/return", 100, 7.5), ("eval/return", 200, 8.5)], "NaN is not sent to TensorBoard"


def read_tensorboard_scalars(path: Path) -> list[tuple[str, int, float]]:
    """(tag, step, value) of every scalar in a TFRecord event file."""
    from tensorboardX.proto import event_pb2

    data, offset, scalars = path.read_bytes(), 0, []
    while offset < len(data):
        (length,) = struct.unpack("<Q", data[offset : offset + 8])
        record = data[offset + 12 : offset + 12 + length]  # skip length (8) and its CRC (4)
        offset += 12 + length + 4  # and the data CRC (4)
        event = event_pb2.Event.FromString(record)
        for value in event.summary.value:
            scalars.append((value.tag, event.step, value.simple_value))
    return scalars
