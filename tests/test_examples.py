"""The examples/ folder works as its README says: the own-env example's command trains and evaluates."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from mamba_rl import cli

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "own_env"
SMALL = ["deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
         "batch_size=2", "imag_starts=8", "wm_indices=8", "num_envs=2", "prefill_episodes=2", "eval_tasks=4",
         "tensorboard=false"]


def readme_command(name: str) -> list[str]:
    """The README's `mamba-rl NAME ...` line (continuation lines joined), as arguments after `mamba-rl`."""
    text = (EXAMPLE / "README.md").read_text().replace("\\\n", " ")
    line = next(line for line in text.splitlines() if re.search(rf"mamba-rl {name}\b", line))
    return line.split("mamba-rl", 1)[1].split("#")[0].split()


def test_the_corridor_env_is_a_task_family():
    sys.path.insert(0, str(EXAMPLE))  # what the `corridor:` prefix does from the example's folder
    try:
        from corridor import GoalCorridor
    finally:
        sys.path.remove(str(EXAMPLE))
    env = GoalCorridor()
    tasks = {env.sample_task(np.random.default_rng(seed)) for seed in range(20)}
    assert tasks == {-1.0, 1.0}
    for goal in (-1.0, 1.0):  # going to the goal pays, going to the other end costs as much
        env.set_task(goal)
        env.reset()
        towards = sum(env.step([goal])[1] for _ in range(20))
        env.reset()
        away = sum(env.step([-goal])[1] for _ in range(20))
        assert towards > 15 and away == pytest.approx(-towards)


@pytest.mark.slow
def test_the_own_env_example_trains_and_evaluates_as_its_readme_says(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(EXAMPLE)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(EXAMPLE))])
    train = readme_command("train")
    assert train[:3] == ["train", "--env", "corridor:GoalCorridor-v0"]
    logdir = train.index("--logdir") + 1
    train[logdir] = str(tmp_path / "corridor")  # the README's runs/corridor, kept out of the example's folder
    small = [arg for setting in SMALL for arg in ("--set", setting)]
    assert cli.main(train + ["--steps", "400", "--no-progress"] + small) == 0
    config = json.loads((tmp_path / "corridor" / "config.json").read_text())
    assert config["env_id"] == "corridor:GoalCorridor-v0" and config["env_kwargs"]["num_sub_episodes"] == 3
    final = json.loads((tmp_path / "corridor" / "eval_final.json").read_text())
    assert final["env_steps"] >= 400 and len([k for k in final if re.fullmatch(r"sub\d+_mean", k)]) == 3

    evaluate = readme_command("eval")
    evaluate[1] = str(tmp_path / "corridor")
    assert cli.main(evaluate + ["--episodes", "4"]) == 0
    assert "sub-episode 3" in capsys.readouterr().out
