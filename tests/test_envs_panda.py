"""Tests for Panda Reacher (mamba_rl.envs.families.panda_reacher.env): reward rule, goals, success cue, hidden goal, seeding,
MetaEpisode over images, independent instances, the missing extra, and the scripted reference policy."""

import builtins
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("panda_gym")
pytest.importorskip("pybullet")

from env_checks import assert_seeding_reproduces, check_registered_env  # noqa: E402
from mamba_rl.envs import make_vector  # noqa: E402
from mamba_rl.envs.families.panda_reacher import env as panda_reacher  # noqa: E402
from mamba_rl.envs.meta import MetaEpisode  # noqa: E402
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY  # noqa: E402
from mamba_rl.envs.families.panda_reacher.policy import reference_policy_returns  # noqa: E402
from mamba_rl.envs.families.panda_reacher.env import (  # noqa: E402
    GOAL_CENTRE,
    GOAL_CIRCLE_RADIUS,
    NO_SUCCESS_COLOUR,
    SUCCESS_COLOUR,
    PandaReacher,
    goal_at_angle,
    sample_goal,
)
from mamba_rl.envs.registry import list_envs  # noqa: E402
from mamba_rl.envs.families.panda_reacher.picture import draw  # noqa: E402

ZERO = np.zeros(3, np.float32)
SCENE_ROWS = 60  # of 64: the bottom 4 rows are the status bar


def _env(goal, **kwargs):
    env = PandaReacher(**kwargs)
    env.reset(seed=0, options={"task": goal})
    return env


def _bar_is(image, colour):
    return bool((image[SCENE_ROWS:] == np.asarray(colour, np.uint8)).all())


def test_reward_is_one_exactly_within_the_goal_radius():
    goal = goal_at_angle(-0.6).astype(np.float64)
    env = _env(goal, observation_type="state")
    radial = (np.asarray(GOAL_CENTRE) - goal) / np.linalg.norm(np.asarray(GOAL_CENTRE) - goal)  # towards the centre
    tangent = np.cross([0.0, 0.0, 1.0], radial)
    for direction in (radial, tangent, np.array([0.0, 0.0, 1.0])):
        for offset, expected in ((0.04, 1.0), (0.06, 0.0), (0.0, 1.0), (0.045, 1.0), (0.055, 0.0)):
            placed = env.place_end_effector(goal + offset * direction)
            assert np.linalg.norm(placed - goal) == pytest.approx(offset, abs=2e-3)
            _, reward, terminated, truncated, info = env.step(ZERO)  # at rest with zero action: stays put
            distance = np.linalg.norm(env.end_effector_position() - goal)
            assert abs(distance - offset) < 3e-3
            assert reward == expected == float(distance <= 0.05)
            assert info["is_success"] == (reward == 1.0) and not terminated and not truncated


def test_goals_lie_on_the_half_circle_facing_away_from_the_base():
    rng = np.random.default_rng(0)
    goals = np.stack([sample_goal(rng) for _ in range(3000)])
    offsets = goals - np.asarray(GOAL_CENTRE, np.float32)
    np.testing.assert_allclose(goals[:, 2], 0.075, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(offsets[:, :2], axis=-1), GOAL_CIRCLE_RADIUS, atol=1e-6)
    angles = np.arctan2(offsets[:, 1], offsets[:, 0])
    assert angles.min() >= -np.pi / 2 and angles.max() <= np.pi / 2 and (offsets[:, 0] >= -1e-6).all()
    counts, _ = np.histogram(angles, bins=6, range=(-np.pi / 2, np.pi / 2))
    assert counts.min() > 0.8 * len(goals) / 6  # uniform in angle
    env = PandaReacher(observation_type="state")
    env.reset(seed=0)
    start = env.end_effector_position()
    np.testing.assert_allclose(start[:2], GOAL_CENTRE[:2], atol=1e-3)  # the centre: the start, projected down
    assert start[2] > GOAL_CENTRE[2] + 0.1
    assert env.task.shape == (3,) and abs(np.linalg.norm(env.task[:2] - GOAL_CENTRE[:2]) - 0.15) < 1e-6
    with pytest.raises(ValueError, match="f32\\[3\\]"):
        env.set_task(np.zeros(2))


def test_success_cue_appears_iff_reward_is_one():
    goal = goal_at_angle(0.8)
    env = _env(goal)
    obs, _ = env.reset()
    assert _bar_is(obs, NO_SUCCESS_COLOUR)
    seen = set()
    for offset in (0.0, 0.06, 0.03, 0.08, 0.01):
        env.place_end_effector(goal + np.array([0.0, 0.0, offset]))
        for _ in range(2):
            obs, reward, *_ = env.step(ZERO)
            assert _bar_is(obs, SUCCESS_COLOUR) == (reward == 1.0)
            assert _bar_is(obs, NO_SUCCESS_COLOUR) == (reward == 0.0)
            seen.add(reward)
    assert seen == {0.0, 1.0}
    image = env.render()
    assert image.shape == (128, 128, 3) and image.dtype == np.uint8
    colour = np.asarray(SUCCESS_COLOUR if reward == 1.0 else NO_SUCCESS_COLOUR, np.uint8)
    assert reward == 1.0 and (image[120:] == colour).all()  # render shows the same cue, 8 rows of 128


def test_goal_is_not_visible():
    first, second = _env(goal_at_angle(-1.2)), _env(goal_at_angle(1.0))
    assert sorted(first.sim._bodies_idx) == ["panda", "plane", "table"]  # no target body to draw
    assert first.sim.physics_client.getNumBodies() == 3
    rng = np.random.default_rng(0)
    compared_whole = 0
    for _ in range(12):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        obs_a, reward_a, *_ = first.step(action)
        obs_b, reward_b, *_ = second.step(action)
        np.testing.assert_array_equal(obs_a[:SCENE_ROWS], obs_b[:SCENE_ROWS])
        if reward_a == reward_b:
            np.testing.assert_array_equal(obs_a, obs_b)
            compared_whole += 1
    assert compared_whole >= 6
    np.testing.assert_array_equal(first.render(), second.render())


def test_observation_and_render_shapes():
    env = PandaReacher(render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and obs in env.observation_space
    obs, *_ = env.step(np.array([0.5, -2.0, 0.3], np.float32))  # out of range: clipped
    assert obs in env.observation_space and obs[:SCENE_ROWS].std() > 10  # a real picture, not a blank
    assert env.render().shape == (128, 128, 3)
    state_env = PandaReacher(observation_type="state")
    state, _ = state_env.reset(seed=1)
    assert state.shape == (6,) and state.dtype == np.float32 and state in state_env.observation_space
    np.testing.assert_allclose(state[:3], state_env.end_effector_position(), atol=1e-6)
    with pytest.raises(ValueError, match="observation_type"):
        PandaReacher(observation_type="pixels")
    with pytest.raises(ValueError, match="NaN"):
        state_env.step(np.array([np.nan, 0, 0]))


def test_seeding_reproduces():
    def run(seed):
        env = MetaEpisode(PandaReacher(sub_episode_length=4))
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        images = [obs[IMAGE_KEY]] + [env.step(rng.uniform(-1, 1, 3))[0][IMAGE_KEY] for _ in range(6)]
        return np.asarray(info["task"]), np.stack(images)

    assert_seeding_reproduces(run, seed=3, other_seed=4)
    tasks = [PandaReacher(observation_type="state") for _ in range(2)]
    for env in tasks:
        env.reset(seed=7)  # no task set: sampled from the env's own seeded Generator
    np.testing.assert_array_equal(tasks[0].task, tasks[1].task)


def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/PandaReacher-v0")


def test_meta_episode_over_images():
    goal = goal_at_angle(0.0)
    env = MetaEpisode(PandaReacher(sub_episode_length=4))  # K = 3 from the env, so H = 12
    assert env.observation_space[IMAGE_KEY].shape == (64, 64, 3) and env.meta_episode_length == 12
    obs, info = env.reset(seed=0, options={"task": goal})
    assert obs[IMAGE_KEY] in env.observation_space[IMAGE_KEY] and list(obs[VECTOR_KEY]) == [0.0, 0.0]
    start_image = obs[IMAGE_KEY]
    inner = env.unwrapped
    for t in range(12):
        if t in (2, 9):  # put the end-effector on the goal: it stays there and pays until the sub-episode ends
            inner.place_end_effector(goal)
        obs, reward, terminated, truncated, info = env.step(ZERO)
        assert reward == float(t in (2, 3, 9, 10, 11))
        assert obs[VECTOR_KEY][0] == reward and obs[VECTOR_KEY][1] == pytest.approx((t + 1) / 12)
        assert info["sub_episode"] == min((t + 1) // 4, 2) and info["sub_episode_start"] == (t in (3, 7))
        if info["sub_episode_start"]:  # the first image of the next sub-episode: the arm back at the start
            np.testing.assert_array_equal(obs[IMAGE_KEY], start_image)
        else:
            assert _bar_is(obs[IMAGE_KEY], SUCCESS_COLOUR) == (reward == 1.0)
        assert not terminated and truncated == (t == 11)
    with pytest.raises(RuntimeError, match="meta-episode is over"):
        env.step(ZERO)


def test_make_vector_batches_image_observations():
    vector = make_vector("PandaReacher", num_envs=2, seed=0, sub_episode_length=3)  # the Gymnasium path, H = 9
    obs = vector.reset()
    assert obs[IMAGE_KEY].shape == (2, 64, 64, 3) and obs[IMAGE_KEY].dtype == np.uint8
    assert obs[VECTOR_KEY].shape == (2, 2) and vector.meta_episode_length == 9
    rng = np.random.default_rng(0)
    for t in range(9):
        batch = vector.step(rng.uniform(-1, 1, (2, 3)).astype(np.float32))
        assert batch.is_last.all() == (t == 8)
    assert vector.step(np.zeros((2, 3), np.float32)).is_first.all()


def test_two_instances_step_independently_in_one_process():
    goals = (goal_at_angle(-0.5), goal_at_angle(0.7))
    interleaved = [_env(goal) for goal in goals]
    assert interleaved[0].sim.physics_client._client != interleaved[1].sim.physics_client._client
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (2, 10, 3)).astype(np.float32)
    together = [[], []]
    for t in range(10):
        for i, env in enumerate(interleaved):
            together[i].append(env.step(actions[i, t])[0])
    for i, goal in enumerate(goals):
        alone = _env(goal)
        np.testing.assert_array_equal(np.stack(together[i]), np.stack([alone.step(a)[0] for a in actions[i]]))
        alone.close()
    assert not np.array_equal(together[0][-1], together[1][-1])


def test_listed_without_importing_the_simulator():
    row = next(row for row in list_envs() if row["id"] == "mamba_rl/PandaReacher-v0")
    assert (row["alias"], row["T"], row["K"]) == ("PandaReacher", 50, 3)
    assert row["observation_space"] == "Box(0, 255, (64, 64, 3), uint8)"
    code = "import sys, mamba_rl.envs.registry; assert not {'pybullet', 'panda_gym'} & set(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_missing_extra_names_the_install_command(monkeypatch):
    real_import = builtins.__import__

    def no_pybullet(name, *args, **kwargs):
        if name.startswith(("pybullet", "panda_gym")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    panda_reacher._load_simulator.cache_clear()
    monkeypatch.setattr(builtins, "__import__", no_pybullet)
    try:
        with pytest.raises(ImportError, match=r'pip install "mamba-rl\[panda\]"'):
            PandaReacher()
    finally:
        monkeypatch.undo()
        panda_reacher._load_simulator.cache_clear()


def test_reference_policy_finds_and_remembers_the_goal():
    returns = reference_policy_returns(num_tasks=1, seed=12345)  # 150 steps without images
    assert returns.sum() > 120  # 134.1 over 1000 tasks (docs/environments.md)
    assert (returns[:, 1:] >= 42).all()  # later sub-episodes go straight to the remembered goal


def test_picture_of_a_meta_episode(tmp_path):
    result = draw("mamba_rl/PandaReacher-v0", seed=0, path=tmp_path / "panda.png")  # 150 steps with images
    assert result["path"].stat().st_size > 10_000 and result["seed"] == 0
    assert len(result["sub_episode_returns"]) == 3 and result["return"] == sum(result["sub_episode_returns"])
    assert result["return"] > 120 and result["sub_episode_returns"][0] < result["sub_episode_returns"][1]
