"""Tests for Humanoid-Dir (mamba_rl.envs.families.humanoid_dir.env): reward rules, the early end, the hidden direction,
seeding, registration, the missing extra, the scripted policy and a tiny training run."""

import builtins
import json
import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

import gymnasium  # noqa: E402

from env_checks import assert_seeding_reproduces, check_registered_env, render_registered_env  # noqa: E402
from mamba_rl.envs import MetaEpisode, make_vector  # noqa: E402
from mamba_rl.envs.families.humanoid_dir.env import HumanoidDir, is_upright, sample_direction  # noqa: E402
from mamba_rl.envs.families.humanoid_dir.policy import HumanoidReferencePolicy, reference_policy_returns  # noqa: E402
from mamba_rl.envs.registry import list_envs  # noqa: E402

ZERO = np.zeros(17, np.float32)


def _env(angle=0.7, **kwargs):
    env = HumanoidDir(**kwargs)
    env.set_task(np.float32(angle))
    env.reset(seed=0)
    return env


def _hand_com(env):
    """f64[2]: the mass-weighted mean of the bodies' COMs, from MuJoCo's data."""
    mass = env.model.body_mass
    return (mass[:, None] * env.data.xipos).sum(0)[:2] / mass.sum()


def _place(env, height, quaternion=(1.0, 0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    """The initial pose, the torso at ``height`` with orientation ``quaternion``, moving at ``velocity``."""
    qpos = env.model.qpos0.copy()
    qpos[2] = height
    qpos[3:7] = quaternion
    qvel = np.zeros(env.model.nv)
    qvel[:3] = velocity
    env.set_state(qpos, qvel)


def test_reward_is_the_pearl_formula_over_the_physics_timestep():
    env = _env(angle=0.7)
    _place(env, 1.4, velocity=(0.8, -0.5, 0.0))  # sliding: the COM moves along the floor
    assert env.model.opt.timestep == pytest.approx(0.003) and env.frame_skip == 5
    direction = np.array([math.cos(np.float32(0.7)), math.sin(np.float32(0.7))])
    rng = np.random.default_rng(0)
    velocity_terms = []
    for step in range(6):
        action = rng.uniform(-1.5, 1.5, 17).astype(np.float32)  # partly outside [-1, 1]: clipped
        com_before = _hand_com(env)
        _, reward, terminated, truncated, info = env.step(action)
        ctrl = 0.4 * np.clip(action.astype(np.float64), -1, 1)
        np.testing.assert_allclose(env.data.ctrl, ctrl, atol=1e-12)  # [-1, 1] -> ctrlrange [-0.4, 0.4]
        velocity = 0.25 * (_hand_com(env) - com_before) @ direction / 0.003  # NOT / (5 * 0.003)
        contact = min(0.5e-6 * float(np.sum(env.data.cfrc_ext**2)), 10.0)
        assert reward == pytest.approx(velocity - 0.1 * float(ctrl @ ctrl) - contact + 5.0, abs=1e-9)
        assert info["reward_velocity"] == pytest.approx(velocity, abs=1e-9)
        assert not terminated and not truncated
        velocity_terms.append(velocity)
    assert np.abs(velocity_terms).min() > 0.1  # the COM moved: the check above was not about zeros


def test_contact_cost_is_capped_at_10():
    env = _env()
    _place(env, 0.9)  # straight legs, torso at 0.9 m: the feet start 0.4 m inside the floor
    _, reward, _, _, info = env.step(ZERO)
    assert 0.5e-6 * float(np.sum(env.data.cfrc_ext**2)) > 10.0
    assert info["reward_contact"] == -10.0
    assert reward == pytest.approx(info["reward_velocity"] - 10.0 + 5.0, abs=1e-9)  # zero action: no ctrl cost


def test_direction_zero_gives_gymnasium_humanoid_v5_reward():
    """The same seed gives Humanoid-v5's start; with direction 0 the reward is v5's (1.25 x velocity / dt)."""
    env = _env(angle=0.0)
    reference = gymnasium.make("Humanoid-v5").unwrapped
    obs, _ = env.reset(seed=7)
    reference_obs, _ = reference.reset(seed=7)
    np.testing.assert_array_equal(obs, reference_obs.astype(np.float32))
    rng = np.random.default_rng(1)
    for _ in range(8):
        action = rng.uniform(-1, 1, 17)
        obs, reward, *_ = env.step(action)
        reference_obs, reference_reward, *_ = reference.step(0.4 * action)
        np.testing.assert_allclose(obs, reference_obs, rtol=1e-5, atol=1e-4)
        assert reward == pytest.approx(reference_reward, abs=1e-6)
    reference.close()


def test_opposite_directions_flip_the_velocity_term_and_nothing_else():
    forward, backward = _env(angle=1.0), _env(angle=1.0 + math.pi)
    for env in (forward, backward):
        _place(env, 1.4, velocity=(0.3, 0.9, 0.0))
    rng = np.random.default_rng(2)
    for _ in range(8):
        action = rng.uniform(-1, 1, 17).astype(np.float32)
        _, reward_forward, _, _, info_forward = forward.step(action)
        _, reward_backward, _, _, info_backward = backward.step(action)
        velocity = info_forward["reward_velocity"]
        assert info_backward["reward_velocity"] == pytest.approx(-velocity, rel=1e-5, abs=1e-9)
        assert reward_forward - reward_backward == pytest.approx(2 * velocity, rel=1e-5, abs=1e-9)
    assert abs(velocity) > 0.1


def test_the_direction_is_hidden_from_the_observation():
    trajectories = []
    for angle in (0.3, 4.0):
        env = HumanoidDir()
        obs, _ = env.reset(seed=5, options={"task": np.float32(angle)})
        rng = np.random.default_rng(3)
        trajectory = [obs]
        for _ in range(15):
            trajectory.append(env.step(rng.uniform(-1, 1, 17).astype(np.float32))[0])
        trajectories.append(np.stack(trajectory))
        assert env.task == np.float32(angle)
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    assert trajectories[0].shape == (16, 348) and trajectories[0].dtype == np.float32


def test_zero_actions_fall_and_end_the_sub_episode_below_1():
    env = _env()
    for step in range(100):
        _, _, terminated, truncated, _ = env.step(ZERO)
        height = env.data.qpos[2]
        if terminated:
            break
        assert 1.0 <= height <= 2.0 and not truncated
    assert terminated and height < 1.0 and 10 < step < 100


def test_early_end_outside_1_to_2_only():
    env = _env()
    lying = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # turned 90 degrees about x
    for height, quaternion, ends in ((0.8, lying, True), (2.5, (1, 0, 0, 0), True), (1.9, (1, 0, 0, 0), False),
                                     (1.1, lying, False)):
        _place(env, height, quaternion)
        _, reward, terminated, _, info = env.step(ZERO)
        assert terminated is ends, height
        assert env.data.qpos[2] == pytest.approx(height, abs=0.01)  # one step falls only a few millimetres
        costs = info["reward_velocity"] + info["reward_ctrl"] + info["reward_contact"]
        assert reward == pytest.approx(costs + 5.0, abs=1e-12)  # the alive bonus is paid on the last step too
    assert is_upright(1.0) and is_upright(2.0) and not is_upright(0.999) and not is_upright(2.001)


def test_reset_keeps_the_task_and_starts_near_the_initial_pose():
    env = _env(angle=2.0)
    for _ in range(10):
        env.step(np.ones(17, np.float32))
    obs, _ = env.reset()
    assert env.task == np.float32(2.0)
    np.testing.assert_allclose(env.data.qpos, env.model.qpos0, atol=0.01 + 1e-9)
    np.testing.assert_allclose(obs[:22], env.model.qpos0[2:], atol=0.01 + 1e-6)  # obs starts with qpos[2:]
    directions = np.array([sample_direction(rng) for rng in map(np.random.default_rng, range(2000))])
    assert directions.min() >= 0 and directions.max() < 2 * np.pi
    counts, _ = np.histogram(directions, bins=8, range=(0, 2 * np.pi))
    assert counts.min() > 0.8 * 2000 / 8


def test_seeding_reproduces():
    def run(seed):
        vector = make_vector("HumanoidDir", num_envs=2, seed=seed)
        vector.reset()
        rng = np.random.default_rng(0)
        trajectory = [vector.step(rng.uniform(-1, 1, (2, 17)).astype(np.float32)).obs for _ in range(20)]
        return np.stack([np.asarray(task) for task in vector.current_tasks()]), np.stack(trajectory)

    _, trajectory = assert_seeding_reproduces(run, seed=3, other_seed=4)
    assert trajectory.shape == (20, 2, 350)  # 348 + last reward + t / H


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # the state is unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/HumanoidDir-v0")


def test_render_is_an_rgb_array():
    image = render_registered_env("mamba_rl/HumanoidDir-v0")
    assert image.dtype == np.uint8 and image.shape == (64, 64, 3)
    assert image.std() > 10  # not a blank frame


def test_meta_episode_early_end_starts_the_next_sub_episode():
    env = MetaEpisode(HumanoidDir())
    assert (env.sub_episode_length, env.num_sub_episodes) == (200, 2)
    obs, info = env.reset(seed=0)
    steps, ends = 0, []
    done = False
    while not done:
        obs, reward, terminated, done, info = env.step(ZERO)
        steps += 1
        assert not terminated and obs.shape == (350,) and obs[-2] == np.float32(reward)
        assert obs[-1] == pytest.approx(steps / 400)
        if info["sub_episode_start"]:
            ends.append(steps)
            assert info["inner_terminated"] and info["final_sub_episode_obs"][0] < 1.0  # fell: torso below 1 m
            assert obs[0] > 1.35  # the next sub-episode starts at the initial pose (torso at ~1.4 m)
    assert len(ends) == 1 and info["sub_episode"] == 1 and info["inner_terminated"]  # both sub-episodes fell
    assert 10 < ends[0] < 100 and ends[0] < steps < 2 * ends[0] + 20


def test_reference_policy_stands_through_the_meta_episode():
    returns, steps = reference_policy_returns(num_tasks=1, seed=12345)
    assert (steps == 200).all()  # never fell
    assert returns.sum() > 1900  # ~5 a step; 1969 over 1000 tasks (docs/environments.md)
    policy = HumanoidReferencePolicy()
    env = _env()
    action = policy.act(env.reset(seed=1)[0])
    assert action.shape == (17,) and action.dtype == np.float32 and np.abs(action).max() <= 1.0


def test_id_is_listed_with_its_spaces():
    row = next(row for row in list_envs() if row["id"] == "mamba_rl/HumanoidDir-v0")
    assert row["alias"] == "HumanoidDir" and (row["T"], row["K"]) == (200, 2)
    assert row["observation_space"] == "Box(-inf, inf, (348,), float32)"
    assert row["action_space"] == "Box(-1.0, 1.0, (17,), float32)"


def test_missing_extra_names_the_install_command(monkeypatch):
    real_import = builtins.__import__

    def no_mujoco(name, *args, **kwargs):
        if name == "mujoco" or name.startswith(("mujoco.", "gymnasium.envs.mujoco")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    with pytest.raises(ImportError, match=r'pip install "mamba-rl\[mujoco\]"'):
        HumanoidDir()


@pytest.mark.slow  # 50-70 s on the shared 2-core machine, nearly all JIT compilation
def test_tiny_training_run(tmp_path):
    from test_train_families import TINY

    from mamba_rl.config import make_config
    from mamba_rl.load import load_policy
    from mamba_rl.runs.loop import train

    env_kwargs = {"sub_episode_length": 8, "num_sub_episodes": 2}
    config = make_config("mamba", "HumanoidDir", {"steps": 64, "env_kwargs": env_kwargs, **TINY})
    summary = train(config, tmp_path / "run", progress=False)
    assert {"sub1_mean", "sub2_mean"} <= set(summary)
    assert json.loads((tmp_path / "run" / "eval_final.json").read_text())["env_steps"] >= 64
    policy = load_policy(tmp_path / "run", "latest")
    assert not policy.agent.discrete and policy.agent.obs_dim == 350
    actions = policy.act(np.zeros((2, 350), np.float32), np.ones(2, bool))
    assert actions.shape == (2, 17) and np.all(np.abs(actions) <= 1.0)
