"""`train --resume` takes the run's own command line (a differing flag is refused with a diff), a run directory in
use is named with the flag that continues it, and a Gymnasium env's TimeLimit gives its sub-episode length."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from mamba_rl.cli import main
from mamba_rl.config import make_config
from mamba_rl.envs.registry import make_vector

ORIGINAL = ["train", "--env", "PRN", "--preset", "mamba-tiny", "--seed", "3", "--steps", "8000",
            "--set", "deter=32", "--set", "env_kwargs.goal_radius=0.3", "--no-progress"]


def saved_run(run_dir: Path, **overrides) -> Path:
    """A run directory holding the config.json that ORIGINAL writes (no checkpoint: `train` is replaced)."""
    run_dir.mkdir(parents=True)
    config = make_config("mamba-tiny", "PRN", {"seed": 3, "steps": 8000, "deter": 32,
                                               "env_kwargs": {"goal_radius": 0.3}, **overrides})
    (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    return run_dir


@pytest.fixture
def trained(monkeypatch):
    """Replaces `train` (the CLI's call) with one that records its arguments."""
    calls = []

    def fake_train(config, run_dir, resume=False, progress=True):
        calls.append((config, Path(run_dir), resume))
        return {"episodes": 1, "return_mean": 0.0, "return_std": 0.0}

    monkeypatch.setattr(importlib.import_module("mamba_rl.runs.loop"), "train", fake_train)
    return calls


def test_resume_accepts_the_original_command_line(tmp_path, trained, capsys):
    run_dir = saved_run(tmp_path / "run")
    assert main(ORIGINAL + ["--logdir", str(run_dir), "--resume"]) == 0
    assert trained == [({"steps": 8000}, run_dir, True)]  # the saved config; the budget as saved
    assert main(ORIGINAL + ["--logdir", str(run_dir), "--resume", "--steps", "1e4"]) == 0
    assert trained[-1][0] == {"steps": 10_000}  # --steps may change
    assert main(ORIGINAL + ["--logdir", str(run_dir), "--resume", "--set", "max_hours=2"]) == 0
    assert trained[-1][0] == {"steps": 8000, "max_hours": 2.0}  # and so may the wall-clock budget
    assert main(["train", "--logdir", str(run_dir), "--resume", "--env", "mamba_rl/PRN-v0"]) == 0  # the same env
    assert main(["train", "--config", str(run_dir / "config.json"), "--logdir", str(run_dir), "--resume"]) == 0
    assert len(trained) == 5
    # the final evaluation's task count, and why `eval` prints another number
    assert "on 1 held-out tasks, eval_tasks; `mamba-rl eval` scores 1,000 by default" in capsys.readouterr().out


def test_resume_refuses_a_differing_flag_with_one_line_per_field(tmp_path, trained, capsys):
    run_dir = saved_run(tmp_path / "run")
    argv = ORIGINAL + ["--logdir", str(run_dir), "--resume", "--set", "deter=64", "--set", "env_kwargs.goal_radius=0.5",
                       "--set", "env_kwargs.wind=1", "--env", "Rooms-3", "--seed", "4"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"error: --resume: {run_dir} keeps the config it was saved with (only --steps and "
                               "--set max_hours=H may change)")
    assert [line.strip() for line in lines[1:]] == [
        "env_id: saved 'PRN', given 'Rooms-3'", "deter: saved 32, given 64", "env_kwargs.goal_radius: saved 0.3, "
        "given 0.5", "env_kwargs.wind: saved (not set), given 1", "seed: saved 3, given 4"]
    assert main(["train", "--logdir", str(run_dir), "--resume", "--preset", "mamba"]) == 2
    assert "preset: saved 'mamba-tiny', given 'mamba'" in capsys.readouterr().err
    assert main(["train", "--logdir", str(run_dir), "--resume", "--set", "discount=2"]) == 2  # checked as usual
    assert "discount must be in [0, 1], got 2.0" in capsys.readouterr().err
    assert trained == []
    assert json.loads((run_dir / "config.json").read_text())["deter"] == 32


def test_resume_of_seeds_compares_each_run_but_not_its_seed(tmp_path, trained, monkeypatch, capsys):
    import mamba_rl.runs.loop

    seen = []
    monkeypatch.setattr(mamba_rl.runs.loop, "train_seeds", lambda config, seeds, logdir, resume, progress:
                        seen.append((config, seeds, resume)) or [{"episodes": 1, "return_mean": 0.0,
                                                                   "return_std": 0.0}] * len(seeds))
    for seed in (0, 1):
        saved_run(tmp_path / "runs" / f"seed_{seed}", seed=seed)
    argv = [a for a in ORIGINAL if a not in ("--seed", "3")] + ["--seeds", "0,1", "--logdir", str(tmp_path / "runs")]
    assert main(argv + ["--resume"]) == 0 and seen == [({"steps": 8000}, [0, 1], True)]
    assert main(argv + ["--resume", "--set", "batch_size=4"]) == 2
    assert "batch_size: saved 8, given 4" in capsys.readouterr().err


def test_resume_of_nothing_exits_2_and_a_run_in_use_names_the_flag(tmp_path, capsys):
    assert main(["train", "--logdir", str(tmp_path / "none"), "--resume"]) == 2
    assert capsys.readouterr().err.strip() == (f"error: --resume: {tmp_path / 'none'} holds no run to resume (no "
                                               "config.json); leave out --resume to start a new run there")
    from mamba_rl.checkpoint import Checkpointer

    run_dir = saved_run(tmp_path / "run")
    with Checkpointer(run_dir / "checkpoints") as checkpointer:  # a run past its first checkpoint
        checkpointer.save("latest", 6000, {"x": np.zeros(1)}, {"env_steps": 6000})
    assert main(ORIGINAL + ["--logdir", str(run_dir)]) == 2
    assert capsys.readouterr().err.strip() == (f"error: {run_dir} already holds a run: add --resume to continue it "
                                               "(the same command line is accepted) or choose another --logdir")


def test_resume_with_steps_below_the_steps_done_is_refused_and_keeps_config_json(tmp_path, capsys):
    from mamba_rl.checkpoint import Checkpointer

    run_dir = saved_run(tmp_path / "run")
    before = (run_dir / "config.json").read_text()
    with Checkpointer(run_dir / "checkpoints") as checkpointer:  # only the step is read before the refusal
        checkpointer.save("latest", 6000, {"x": np.zeros(1)}, {"env_steps": 6000})
    assert main(["train", "--logdir", str(run_dir), "--resume", "--steps", "5000"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --steps 5,000 is below the 6,000 env steps {run_dir} has already done: give more than 6,000 to "
        "train on, or leave --steps out to keep its budget of 8,000")
    assert (run_dir / "config.json").read_text() == before


def test_a_logdir_that_is_a_file_is_named(tmp_path, capsys):
    (tmp_path / "taken").write_text("")
    assert main(["train", "--logdir", str(tmp_path / "taken")]) == 2
    assert capsys.readouterr().err.strip() == (f"error: --logdir {tmp_path / 'taken'}: {tmp_path / 'taken'} is a "
                                               "file, not a directory; choose another --logdir")
    assert main(["train", "--logdir", str(tmp_path / "taken" / "run"), "--seeds", "0,1"]) == 2
    assert f"is a file, not a directory (it would go inside {tmp_path / 'taken'})" in capsys.readouterr().err


# ----------------------------------------------------------------------------- sub-episode length from TimeLimit

class Corridor(gymnasium.Env):
    """A MetaEnv that says neither its sub-episode length nor its count."""

    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gymnasium.spaces.Discrete(2)

    def sample_task(self, rng):
        return int(rng.integers(2))

    def set_task(self, task):
        self.task = task

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), float(action == self.task), False, False, {}


for _id, _steps in (("test_forgiving/Corridor-v0", 7), ("test_forgiving/Endless-v0", None)):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=Corridor, max_episode_steps=_steps)


def test_the_registered_time_limit_is_the_sub_episode_length():
    env = make_vector("test_forgiving/Corridor-v0", 2, 0, num_sub_episodes=3)
    assert (env.sub_episode_length, env.num_sub_episodes, env.meta_episode_length) == (7, 3, 21)
    env.reset()
    for t in range(21):
        step = env.step(np.zeros(2, int))
        assert step.is_last.tolist() == [t == 20] * 2
    env.close()
    assert make_vector("test_forgiving/Corridor-v0", 1, 0, sub_episode_length=4, num_sub_episodes=2) \
        .sub_episode_length == 4  # given explicitly: it wins


def test_a_missing_count_or_length_shows_the_flag_that_gives_it(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"give it with --set env_kwargs\.num_sub_episodes=N"):
        make_vector("test_forgiving/Corridor-v0", 1, 0)
    assert main(["train", "--env", "test_forgiving/Endless-v0", "--logdir", str(tmp_path / "run"),
                 "--set", "env_kwargs.num_sub_episodes=2"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: Corridor does not say its sub_episode_length: give it with --set env_kwargs.sub_episode_length=N "
        "(sub_episode_length=N to make_vector / MetaEpisode) or register the env with max_episode_steps=N, or give "
        "the environment an attribute `sub_episode_length`")
    assert not (tmp_path / "run").exists()
