"""Ctrl-C (SIGINT) and SIGTERM while training: `latest` saved whole (a save under way finishes first), the resume
command printed, exit 130, no traceback; the printed command resumes the run."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.cli import invoked_as, main
from mamba_rl.runs.loop import RunLoop
from mamba_rl.runs.signals import StopRequested, StopSignals

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

# A tiny PRN run whose random prefill (2000 meta-episodes of 20 steps) outlasts the test: checkpoints every 40 steps
# come before any update is compiled.
PREFILL_SETTINGS = [
    "deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
    "imag_starts=8", "wm_indices=8", "batch_size=2", "bins=31", "head_layers=1", "env_kwargs.sub_episode_length=10",
    "env_kwargs.num_sub_episodes=2", "num_envs=2", "prefill_episodes=2000", "eval_every=100000",
    "checkpoint_every=40", "log_every=100000", "tensorboard=false",
]


def train_argv(run_dir: Path) -> list[str]:
    return ["train", "--env", "PRN", "--steps", "100000", "--logdir", str(run_dir), "--no-progress"] + [
        arg for setting in PREFILL_SETTINGS for arg in ("--set", setting)]


def half_written(run_dir: Path) -> list[str]:
    return [str(path) for path in (run_dir / "checkpoints").rglob("*") if "tmp" in path.name]


def latest_step(run_dir: Path) -> int | None:
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        return checkpointer.latest_step("latest")


def has_checkpoint(run_dir: Path) -> bool:
    """Whether a finished `latest` save is on disk, read from the names alone (an Orbax manager opened here would
    clean up the writer's save in progress)."""
    return any(path.name.isdigit() for path in (run_dir / "checkpoints" / "latest").glob("*"))


def test_stop_signals_are_noted_then_a_second_quits_except_during_a_save():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with StopSignals() as stop:
        stop.check()  # nothing yet
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs at the next bytecode
        assert stop.signum == signal.SIGTERM
        with pytest.raises(StopRequested):
            stop.check()
        stop.saving = True
        os.kill(os.getpid(), signal.SIGINT)  # ignored: a save always finishes
        time.sleep(0.01)
        stop.saving = False
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    off_main = []
    thread = threading.Thread(target=lambda: off_main.append(StopSignals().__enter__()._previous))
    thread.start()
    thread.join()
    assert off_main == [{}]  # only the main thread takes signals: nothing installed elsewhere


@pytest.mark.slow
def test_sigterm_during_a_checkpoint_save_finishes_it_saves_latest_and_the_printed_command_resumes(
        tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    real_save, saves = Checkpointer.save, []

    def save_under_signals(self, name, step, state, metadata=None, extras=None):
        saves.append(step)
        if len(saves) == 1:  # the first periodic save: two signals arrive while it is under way
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)
        return real_save(self, name, step, state, metadata, extras)

    monkeypatch.setattr(Checkpointer, "save", save_under_signals)
    argv = train_argv(run_dir)
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    step = saves[-1]
    assert saves == [40, step] and 40 <= step <= 42  # the save finished, then `latest` at the next safe point
    assert err.strip().splitlines()[-1] == (f"interrupted at step {step}; resume with: "
                                            f"{shlex.join(['mamba-rl', *argv, '--resume'])}")
    assert latest_step(run_dir) == step and not half_written(run_dir)
    monkeypatch.setattr(Checkpointer, "save", real_save)

    resumed = []
    monkeypatch.setattr(RunLoop, "train", lambda self: resumed.append((self.env_steps, self.config.steps)) or [{
        "episodes": 1, "return_mean": 0.0, "return_std": 0.0}])
    assert main(shlex.split(err.strip().splitlines()[-1].split("resume with: ")[1])[1:]) == 0
    assert resumed == [(step, 100_000)]


@pytest.mark.slow
def test_sigint_to_a_real_process_after_its_first_checkpoint(tmp_path):
    """The whole command in its own process, Ctrl-C as a terminal sends it: exit 130, one line, no traceback."""
    run_dir = tmp_path / "run"
    script = Path(sys.executable).parent / "mamba-rl"
    command = [str(script)] if script.exists() else [sys.executable, "-m", "mamba_rl.cli"]
    process = subprocess.Popen(command + train_argv(run_dir), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env={**os.environ, "JAX_DISABLE_MOST_OPTIMIZATIONS": "1"})
    try:
        deadline = time.monotonic() + 120
        while not has_checkpoint(run_dir):
            assert process.poll() is None and time.monotonic() < deadline, process.communicate()
            time.sleep(0.1)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    program = invoked_as(str(script)) if script.exists() else "mamba-rl"  # the venv's path when it is off PATH
    assert last.startswith("interrupted at step ") and last.endswith(
        f"; resume with: {shlex.join([program, *train_argv(run_dir), '--resume'])}")
    assert latest_step(run_dir) == int(last.split()[3].rstrip(";")) and not half_written(run_dir)


@pytest.mark.slow
def test_sigint_stops_seeds_trained_together_each_saving_latest(tmp_path, monkeypatch, capsys):
    real_save, saves = Checkpointer.save, []

    def save_under_signal(self, name, step, state, metadata=None, extras=None):
        saves.append(step)
        if len(saves) == 1:
            os.kill(os.getpid(), signal.SIGINT)
        return real_save(self, name, step, state, metadata, extras)

    monkeypatch.setattr(Checkpointer, "save", save_under_signal)
    argv = train_argv(tmp_path) + ["--seeds", "0,1"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == (
        f"interrupted at step 40; resume with: {shlex.join(['mamba-rl', *argv, '--resume'])}")
    monkeypatch.setattr(Checkpointer, "save", real_save)
    for seed in (0, 1):
        assert latest_step(tmp_path / f"seed_{seed}") == 40 and not half_written(tmp_path / f"seed_{seed}")
