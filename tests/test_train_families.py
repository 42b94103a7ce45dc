"""A tiny MAMBA run per environment family completes, evaluates, and uses that family's action space."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mamba_rl.config import make_config
from mamba_rl.load import load_policy
from mamba_rl.runs.loop import train

TINY = {"deter": 32, "hidden": 16, "stoch": 4, "classes": 4, "units": 16, "encoder_units": 32,
        "encoder_layers": 1, "batch_size": 2, "imag_starts": 8, "wm_indices": 8, "num_envs": 2,
        "prefill_episodes": 2, "pretrain_updates": 2, "train_ratio": 0.5, "eval_tasks": 3, "eval_every": 10_000,
        "tensorboard": False, "imag_horizon": 3}


@pytest.mark.slow
@pytest.mark.parametrize("env_id, expect_discrete", [("PRN-Wind", False), ("EscapeRoom", False), ("Rooms-3", True)])
def test_tiny_training_run_per_family(tmp_path, env_id, expect_discrete):
    env_kwargs = {"sub_episode_length": 8, "num_sub_episodes": 2}
    config = make_config("mamba", env_id, {"steps": 64, "env_kwargs": env_kwargs, **TINY})
    summary = train(config, tmp_path / "run", progress=False)
    assert summary["episodes"] == 3 and {"sub1_mean", "sub2_mean"} <= set(summary)
    assert json.loads((tmp_path / "run" / "eval_final.json").read_text())["env_steps"] >= 64
    policy = load_policy(tmp_path / "run", "latest")
    assert policy.agent.discrete is expect_discrete
    assert policy.agent.reinforce is expect_discrete  # actor_grad=auto: REINFORCE only for discrete actions
    obs = np.zeros((2, policy.agent.obs_dim), np.float32)
    actions = policy.act(obs, np.ones(2, bool))
    if expect_discrete:
        assert actions.shape == (2,) and set(actions.tolist()) <= set(range(5))
    else:
        assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1.0)


@pytest.mark.slow
def test_tiny_training_run_on_a_pixel_family(tmp_path):
    """A 64 x 64 pixel family (VisualReacher) trains end to end through the conv encoder and evaluates.
    PandaReacher takes the same path with another renderer (~50 s more of the suite): its meta-episodes and an agent
    acting on its images are tested in test_envs_panda.py and test_results_pictures.py."""
    env_id = "VisualReacher"
    env_kwargs = {"sub_episode_length": 6, "num_sub_episodes": 2}
    overrides = {**TINY, "steps": 36, "cnn_depth": 4, "env_kwargs": env_kwargs, "imag_starts": 4, "wm_indices": 4}
    config = make_config("mamba", env_id, overrides)
    summary = train(config, tmp_path / "run", progress=False)
    assert summary["episodes"] == 3
    policy = load_policy(tmp_path / "run", "latest")
    assert policy.agent.image_shape == (64, 64, 3) and policy.agent.obs_dim == 2  # [last reward, t / H]
    obs = {"vector": np.zeros((2, 2), np.float32), "image": np.zeros((2, 64, 64, 3), np.uint8)}
    actions = policy.act(obs, np.ones(2, bool))
    assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1.0)
