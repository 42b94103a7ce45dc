"""`mamba-rl bench --reference-dir` plumbing: refusals that say what is wrong, and the worker's error reaching the
caller (the timing itself needs the paper's code and its PyTorch interpreter: benchmarks/README.md)."""

from __future__ import annotations

import sys

import pytest

from mamba_rl.bench import update_timer
from mamba_rl.cli import main
from mamba_rl.config import make_config
from mamba_rl.reference_code.reference_checkout import PATCHES
from mamba_rl.reference_code.timing import UPDATE_PATCHES, ReferenceWorker


def test_bench_refuses_a_reference_dir_without_the_papers_code(tmp_path, capsys):
    assert main(["bench", "--reference-dir", str(tmp_path), "--output", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no dreamer.py" in err and "zoharri/mamba" in err


def test_bench_refuses_an_environment_without_a_reference_setup(tmp_path, capsys):
    (tmp_path / "dreamer.py").write_text("")
    argv = ["bench", "--reference-dir", str(tmp_path), "--env", "Reacher-1", "--output", str(tmp_path / "out")]
    assert main(argv) == 2
    assert "--env Reacher-1: no reference setup; choose from PRN, Rooms-3, EscapeRoom" in capsys.readouterr().err


def test_a_directory_that_is_not_the_papers_code_is_refused_before_any_worker_starts(tmp_path):
    with pytest.raises(ValueError, match="does not look like a checkout of zoharri/mamba"):
        ReferenceWorker(sys.executable, tmp_path / "not-the-reference", "PRN", 1, tmp_path / "worker.log")


def test_a_failing_reference_worker_reports_its_error(tmp_path):
    """A checkout whose dreamer.py fails on import: the worker, started on the patched copy with it on its
    PYTHONPATH, fails there, and its error comes back with the end of its log."""
    checkout = tmp_path / "mamba"
    (checkout / "envs").mkdir(parents=True)
    (checkout / "configs.yaml").write_text("defaults: {}\n")
    (checkout / "dreamer.py").write_text("raise ImportError('this dreamer.py is broken')\n")
    for filename, original, _, _ in [*PATCHES, *UPDATE_PATCHES]:  # the texts the copy's patches replace
        path = checkout / filename
        path.write_text((path.read_text() if path.exists() else "") + original + "\n")
    with pytest.raises(RuntimeError, match="this dreamer.py is broken") as raised:
        ReferenceWorker(sys.executable, checkout, "PRN", 1, tmp_path / "worker.log")
    assert "before printing 'READY '" in str(raised.value)
    assert not (checkout / "__pycache__").exists()  # the checkout itself is never run or changed


@pytest.mark.slow
def test_update_timer_runs_updates_that_change_the_state():
    tiny = {"deter": 16, "hidden": 8, "stoch": 2, "classes": 2, "units": 8, "encoder_units": 8, "encoder_layers": 1,
            "batch_size": 2, "imag_starts": 4, "wm_indices": 4, "tensorboard": False,
            "env_kwargs": {"sub_episode_length": 5, "num_sub_episodes": 2}}
    one_update, info = update_timer(make_config("mamba", "PRN", tiny))
    assert info["sequence_length"] == 11 and info["batch_size"] == 2 and info["compile_s"] > 0
    first, second = float(one_update()["wm/loss"]), float(one_update()["wm/loss"])
    assert first != second  # a new key and new parameters each call, not a replay of one result
