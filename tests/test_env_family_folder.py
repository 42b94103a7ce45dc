"""A new task family is one folder: its env, scripted policy, picture and spec record, and nothing else.

The test writes a throw-away family ("Line": walk left or right to a hidden end of a line) into a temporary
directory laid out as a folder of ``mamba_rl/envs/families/``, adds that directory to the families package's
path (as if the folder had been added to the package), and checks in a fresh interpreter that ``mamba-rl envs``
lists it, ``envs --show`` draws it, ``train`` trains on it with the spec's training defaults and ``eval`` evaluates
the run. Nothing else in the library is touched.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mamba_rl.envs.families import family_specs
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture

LINE_ENV = '''
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mamba_rl.envs.core import FunctionalEnv


class LineTask(NamedTuple):
    goal: jax.Array  # f32: -1 or +1


class LineState(NamedTuple):
    position: jax.Array  # f32[2]: (x, 0)


class Line(FunctionalEnv):
    obs_dim = 2
    action_dim = 1
    discrete = False
    description = "walk to the hidden end of a line (throw-away test family)"

    def __init__(self, sub_episode_length: int = 12, num_sub_episodes: int = 2):
        self.sub_episode_length, self.num_sub_episodes = sub_episode_length, num_sub_episodes

    def sample_task(self, key):
        return LineTask(goal=jnp.where(jax.random.bernoulli(key), 1.0, -1.0))

    def reset(self, key, task):
        return LineState(position=jnp.zeros(2, jnp.float32))

    def step(self, key, state, action, task):
        x = state.position[0] + 0.2 * jnp.clip(action[0], -1.0, 1.0)
        reward = jnp.where(jnp.abs(x - task.goal) < 0.15, 1.0, 0.0).astype(jnp.float32)
        return LineState(jnp.stack([x, 0.0])), reward, jnp.array(False)

    def observe(self, state):
        return state.position
'''

LINE_POLICY = '''
import jax.numpy as jnp


def line_policy_init():
    return jnp.array(1.0, jnp.float32)  # the direction walked: right until a sub-episode ends without reward


def line_policy(direction, obs, key=None, *, sub_episode_length):
    return jnp.stack([direction]), direction
'''

LINE_PICTURE = '''
def draw_task(axes, env, task):
    axes.plot([-1.2, 1.2], [0.0, 0.0], color="0.6")
    axes.plot(float(task.goal), 0.0, marker="*", markersize=10, color="gold")


def position(env_state):
    return env_state.position


def figure_size(env):
    return (4.0, 2.0)


def no_extra_kwargs(env):
    return {}
'''

LINE_SPEC = '''
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture
from mamba_rl.envs.families.line import picture
from mamba_rl.envs.families.line.env import Line
from mamba_rl.envs.families.line.policy import line_policy, line_policy_init

SPEC = FamilySpec(
    name="Line", title="Line", description=Line.description,
    ids=(EnvId("throwaway/Line-v0", "Line"),),
    make=Line,
    training_defaults=dict(wm_horizon_steps=0, lambda_=0.9),
    scripted=ScriptedPicture(line_policy, line_policy_init, picture.no_extra_kwargs, picture.position,
                             picture.draw_task, picture.figure_size),
)
'''

DRIVER = '''
import json, sys
import mamba_rl.envs.families as families
families.__path__.append(sys.argv[1])  # the throw-away folder, as if it were in the package
from mamba_rl.cli import main
for argv in json.loads(sys.argv[2]):
    print("RUNNING", json.dumps(argv), flush=True)
    code = main(argv)
    print("EXIT", code, flush=True)
    if code != 0:
        sys.exit(code)
'''

TINY = ["deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
        "imag_starts=8", "wm_indices=8", "batch_size=2", "bins=31", "head_layers=1", "num_envs=2",
        "prefill_episodes=2", "train_ratio=0.05", "eval_tasks=4", "eval_every=240", "checkpoint_every=240",
        "log_every=240", "tensorboard=false"]


def _write_family(root: Path) -> None:
    folder = root / "line"
    folder.mkdir(parents=True)
    for name, text in {"__init__": '"""A throw-away family."""\n', "env": LINE_ENV, "policy": LINE_POLICY,
                       "picture": LINE_PICTURE, "spec": LINE_SPEC}.items():
        (folder / f"{name}.py").write_text(textwrap.dedent(text))


@pytest.mark.slow
def test_a_family_folder_is_all_a_new_family_needs(tmp_path):
    _write_family(tmp_path / "families")
    run_dir, picture = tmp_path / "run", tmp_path / "line.png"
    sets = [arg for setting in TINY for arg in ("--set", setting)]
    commands = [["envs", "--json"], ["envs", "--show", "Line", "--output", str(picture), "--json"],
                ["train", "--env", "Line", "--preset", "mamba", "--steps", "240", "--logdir", str(run_dir),
                 "--no-progress", *sets],
                ["eval", str(run_dir), "--episodes", "3"]]
    result = subprocess.run([sys.executable, "-c", DRIVER, str(tmp_path / "families"), json.dumps(commands)],
                            capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    sections = result.stdout.split("RUNNING ")[1:]
    listing = json.loads(sections[0].split("\n", 1)[1].rsplit("EXIT", 1)[0])
    (row,) = [row for row in listing if row["id"] == "throwaway/Line-v0"]
    assert row["alias"] == "Line" and (row["T"], row["K"]) == (12, 2) and "line" in row["description"]
    assert any(row["id"] == "mamba_rl/PRN-v0" for row in listing)  # the built-in families still there
    shown = json.loads(sections[1].split("\n", 1)[1].rsplit("EXIT", 1)[0])
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert shown["sub_episode_returns"] == [pytest.approx(r) for r in shown["sub_episode_returns"]]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env_id"] == "Line"
    assert config["wm_horizon_steps"] == 0 and config["lambda_"] == 0.9  # the spec's training defaults
    assert json.loads((run_dir / "eval_final.json").read_text())["env_steps"] >= 240
    assert json.loads((run_dir / "eval_best.json").read_text())["episodes"] == 3


def test_every_built_in_family_has_one_complete_record():
    specs = family_specs()
    names = [spec.name for spec in specs]
    assert len(names) == len(set(names))
    ids = [env_id.gym_id for spec in specs for env_id in spec.ids]
    assert len(ids) == len(set(ids)) and "mamba_rl/Rooms3-v0" in ids
    for spec in specs:
        # every family can be drawn with its scripted policy, and a trained policy on it too
        assert spec.scripted is not None or (spec.picture and spec.trained_position and spec.trained_picture), spec.name
        if spec.entry_point is not None:
            assert spec.extra in ("mujoco", "panda") and spec.extra_available is not None, spec.name
    assert [spec.make is None for spec in specs] == sorted(spec.make is None for spec in specs)  # functional first


def test_a_spec_record_says_what_is_missing():
    with pytest.raises(ValueError, match="exactly one of make"):
        FamilySpec(name="X", title="X", description="", ids=(EnvId("x/X-v0", "X"),))
    with pytest.raises(ValueError, match="declares no ids"):
        FamilySpec(name="X", title="X", description="", ids=(), make=dict)
    with pytest.raises(ValueError, match="listing"):
        FamilySpec(name="X", title="X", description="", ids=(EnvId("x/X-v0", "X"),), entry_point="m:X")
    assert ScriptedPicture(*([None] * 6)).path_spread == 0.0
