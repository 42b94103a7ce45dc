"""A faulty environment, a full disk or an unwritable log directory: one clear line naming what failed, exit 2,
and nothing already saved is lost."""

from __future__ import annotations

import errno
import re

import gymnasium
import numpy as np
import pytest

from mamba_rl.cli import main
from mamba_rl.envs.core import GymnasiumAdapter
from mamba_rl.envs.families.prn.env import PointRobotNavigation

TINY = ["--set", "env_kwargs.sub_episode_length=5", "--set", "env_kwargs.num_sub_episodes=2", "--set", "num_envs=2",
        "--set", "prefill_episodes=2000", "--set", "checkpoint_every=20", "--set", "tensorboard=false",
        "--steps", "100000", "--no-progress"]  # the random prefill outlasts each test: no update compiles


class FaultyEnv(GymnasiumAdapter):
    """PRN, going wrong at its 30th step: raising, or returning an observation of the wrong shape."""

    def __init__(self, fault: str = "raise", **kwargs):
        super().__init__(PointRobotNavigation(**kwargs))
        self.fault, self.steps = fault, 0

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = super().step(action)
        if self.steps == 30 and self.fault == "raise":
            raise RuntimeError("the simulator lost its contact solver")
        if self.steps == 30 and self.fault == "shape":
            obs = np.zeros(5, np.float32)
        return obs, reward, terminated, truncated, info


gymnasium.register(id="FaultyPRN-v0", entry_point=FaultyEnv)


@pytest.mark.parametrize("fault, message", [
    ("raise", r"the environment FaultyEnv: step\(array\(.*\)\) failed: RuntimeError: the simulator lost "
              r"its contact solver \(at .*test_env_faults.py:\d+\)"),
    ("shape", r"returned an observation of shape \(5,\) .*observation space says \(2,\)"),
])
def test_a_faulty_environment_is_named_with_the_call_and_the_run_is_kept(tmp_path, capsys, fault, message):
    run = tmp_path / "run"
    code = main(["train", "--env", "FaultyPRN-v0", "--logdir", str(run), "--set", f"env_kwargs.fault={fault}", *TINY])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert re.search(message, err), err
    assert (run / "config.json").is_file() and len(list((run / "replay").glob("*"))) >= 2  # finished meta-episodes


def test_a_log_directory_that_cannot_be_written_is_refused_first(tmp_path, capsys, monkeypatch):
    import os

    writable = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: False if str(path) == str(tmp_path) else writable(path, mode))
    assert main(["train", "--env", "PRN", "--logdir", str(tmp_path / "run"), *TINY]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path} is not writable by this user" in err and not (tmp_path / "run").exists()


def test_a_full_disk_while_checkpointing_is_one_line_and_the_earlier_checkpoint_stays(tmp_path, capsys, monkeypatch):
    from mamba_rl.checkpoint import Checkpointer

    run = tmp_path / "run"
    real_save, saves = Checkpointer.save, []

    def save_until_the_disk_is_full(self, name, step, state, metadata=None, extras=None):
        saves.append(step)
        if len(saves) > 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.directory / name))
        real_save(self, name, step, state, metadata, extras)

    monkeypatch.setattr(Checkpointer, "save", save_until_the_disk_is_full)
    assert main(["train", "--env", "PRN", "--logdir", str(run), *TINY]) == 2
    err = capsys.readouterr().err
    assert "No space left on device; free space or fix the permissions, then continue with --resume" in err
    monkeypatch.setattr(Checkpointer, "save", real_save)
    with Checkpointer(run / "checkpoints") as checkpointer:
        assert checkpointer.latest_step("latest") == saves[0]  # the first save, whole
