"""`mamba-rl bench --reference-dir` plumbing: refusals that say what is wrong, and the worker's error reaching the
caller (the timing itself needs the paper's code and its PyTorch interpreter: benchmarks/README.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from mamba_rl.bench import update_timer
from mamba_rl.cli import main
from mamba_rl.config import make_config

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_refuses_a_reference_dir_without_the_papers_code(tmp_path, capsys):
    assert main(["bench", "--reference-dir", str(tmp_path), "--output", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no dreamer.py" in err and "zoharri/mamba" in err


def test_a_failing_reference_worker_reports_its_error(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    from throughput import ReferenceWorker

    with pytest.raises(RuntimeError, match="does not look like a checkout") as raised:
        ReferenceWorker(sys.executable, tmp_path / "not-the-reference", "PRN", 1, tmp_path / "worker.log")
    assert "before printing 'READY '" in str(raised.value)


@pytest.mark.slow
def test_update_timer_runs_updates_that_change_the_state():
    tiny = {"deter": 16, "hidden": 8, "stoch": 2, "classes": 2, "units": 8, "encoder_units": 8, "encoder_layers": 1,
            "batch_size": 2, "imag_starts": 4, "wm_indices": 4, "tensorboard": False,
            "env_kwargs": {"sub_episode_length": 5, "num_sub_episodes": 2}}
    one_update, info = update_timer(make_config("mamba", "PRN", tiny))
    assert info["sequence_length"] == 11 and info["batch_size"] == 2 and info["compile_s"] > 0
    first, second = float(one_update()["wm/loss"]), float(one_update()["wm/loss"])
    assert first != second  # a new key and new parameters each call, not a replay of one result
