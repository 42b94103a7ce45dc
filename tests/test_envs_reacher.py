"""Tests for Reacher-N (mamba_rl.envs.families.reacher.env): reward rules, tasks, seeding, registration, missing extra, picture."""

import builtins
import math

import numpy as np
import pytest

pytest.importorskip("dm_control")

from env_checks import (  # noqa: E402
    assert_seeding_reproduces,
    check_registered_env,
    render_registered_env,
    run_whole_meta_episode,
)
from mamba_rl.envs import make_vector  # noqa: E402
from mamba_rl.envs.families.reacher.env import GOAL_DISC_RADIUS, START_JOINT_ANGLES, ReacherN, sample_goals  # noqa: E402
from mamba_rl.envs.families.reacher.policy import (  # noqa: E402
    ReacherReferencePolicy,
    forward_kinematics,
    inverse_kinematics,
    reference_policy_returns,
)
from mamba_rl.envs.registry import list_envs, make_functional  # noqa: E402
from mamba_rl.viz.trajectories import draw_scripted_meta_episode  # noqa: E402

ZERO = np.zeros(2, np.float32)


def _arm_at(env, point):
    """Place the fingertip (at rest) at ``point`` by inverse kinematics."""
    env.set_joint_state(inverse_kinematics(point, START_JOINT_ANGLES))
    np.testing.assert_allclose(env.fingertip(), point, atol=1e-9)


def _env_with_goals(goals):
    env = ReacherN(num_goals=len(goals))
    env.set_task(np.asarray(goals, np.float32))
    env.reset(seed=0)
    return env


def test_goal_radius_and_linear_reward():
    env = _env_with_goals([[0.1, 0.05]])
    goal = env.task[0].astype(np.float64)  # (stored as float32)
    for offset, expected in ((0.0, 1.0), (0.02, 0.6), (0.049, 0.02), (0.051, 0.0), (0.1, 0.0)):
        _arm_at(env, goal + np.array([offset, 0.0]))
        _, reward, terminated, truncated, _ = env.step(ZERO)  # at rest with zero torque: the arm stays put
        distance = np.linalg.norm(env.fingertip() - goal)
        assert reward == pytest.approx(max(0.0, 1 - distance / 0.05), abs=1e-9)
        assert reward == pytest.approx(expected, abs=1e-3)
        assert not terminated and not truncated


def test_two_goals_pay_in_order_first_once_last_every_step():
    first, second = np.array([0.1, 0.0]), np.array([-0.05, 0.12])
    env = _env_with_goals([first, second])
    _arm_at(env, second)  # the second goal does not pay before the first was reached
    assert env.step(ZERO)[1] == 0.0
    _arm_at(env, first)
    rewards = [env.step(ZERO)[1] for _ in range(3)]
    assert rewards[0] == pytest.approx(1.0, abs=1e-6) and rewards[1:] == [0.0, 0.0]  # once only
    assert env.current_goal == 1
    _arm_at(env, second)
    rewards = [env.step(ZERO)[1] for _ in range(5)]
    np.testing.assert_allclose(rewards, 1.0, atol=1e-6)  # the last goal pays every step
    _arm_at(env, first)
    assert env.step(ZERO)[1] == 0.0  # the first goal is not paid again
    env.reset()  # a new sub-episode: goal 1 is current again
    assert env.current_goal == 0
    _arm_at(env, first)
    assert env.step(ZERO)[1] == pytest.approx(1.0, abs=1e-6)


def test_control_cost_uses_the_clipped_action():
    env = _env_with_goals([[0.0, -0.19]])  # far from the start pose
    _, reward, *_ = env.step(np.array([0.5, -0.3], np.float32))
    assert reward == pytest.approx(-0.01 * (0.25 + 0.09), abs=1e-7)
    _, reward, *_ = env.step(np.array([3.0, -2.0], np.float32))
    assert reward == pytest.approx(-0.02, abs=1e-9)
    assert not env._contact_cost_active  # the suite's reacher model disables contacts: that cost is 0


def test_goals_lie_in_the_disc_uniformly():
    goals = sample_goals(np.random.default_rng(0), 4000)
    radius = np.linalg.norm(goals, axis=-1)
    assert radius.max() <= GOAL_DISC_RADIUS + 1e-6 and radius.max() > 0.19
    assert abs(np.mean(radius**2) - GOAL_DISC_RADIUS**2 / 2) < 0.02 * GOAL_DISC_RADIUS**2  # uniform on the disc
    counts, _ = np.histogram(np.arctan2(goals[:, 1], goals[:, 0]), bins=8, range=(-np.pi, np.pi))
    assert counts.min() > 0.8 * len(goals) / 8
    assert ReacherN(3).sample_task(np.random.default_rng(1)).shape == (3, 2)


def test_reset_puts_the_arm_at_the_start_pose_and_hides_the_target():
    env = ReacherN(1)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [*forward_kinematics(START_JOINT_ANGLES), 0.0, 0.0], atol=1e-6)
    for _ in range(20):
        env.step(np.ones(2, np.float32))
    obs, _ = env.reset()
    np.testing.assert_allclose(obs[:2], forward_kinematics(START_JOINT_ANGLES), atol=1e-6)
    model = env.physics.named.model
    assert model.geom_rgba["target", 3] == 0.0 and model.geom_pos["target", 2] < 0


def test_seeding_reproduces():
    def run(seed):
        vector = make_vector("Reacher-2", num_envs=2, seed=seed)
        vector.reset()
        rng = np.random.default_rng(0)
        trajectory = [vector.step(rng.uniform(-1, 1, (2, 2)).astype(np.float32)).obs for _ in range(30)]
        return np.stack([np.asarray(task) for task in vector.current_tasks()]), np.stack(trajectory)

    assert_seeding_reproduces(run, seed=3, other_seed=4)


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # velocities are unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/Reacher1-v0")


def test_render_is_an_rgb_array():
    image = render_registered_env("mamba_rl/Reacher2-v0")
    assert image.dtype == np.uint8 and image.shape == (64, 64, 3)


def test_vector_env_runs_whole_meta_episodes():
    vector = make_vector("Reacher-1", num_envs=2, seed=0, sub_episode_length=40)
    obs = vector.reset()
    assert obs.shape == (2, 6) and (vector.sub_episode_length, vector.num_sub_episodes) == (40, 3)

    def check_step(t, previous, batch):
        assert (batch.sub_episode == (t + 1) // 40).all() or t == 119

    run_whole_meta_episode(
        vector, obs, lambda rng: rng.uniform(-1, 1, (2, 2)).astype(np.float32), 119, np.zeros((2, 2), np.float32),
        check_step,
    )
    assert make_vector("Reacher-3", num_envs=1, seed=0).meta_episode_length == 1200  # 400 x 3 for N >= 3


def test_ids_are_listed_after_the_functional_envs():
    ids = [row["id"] for row in list_envs()]
    reacher_ids = [f"mamba_rl/Reacher{n}-v0" for n in range(1, 5)]
    first = ids.index(reacher_ids[0])
    assert ids[first : first + 4] == reacher_ids and ids[0] == "mamba_rl/PRN-v0"
    assert all(make_functional(gym_id) is not None for gym_id in ids[:first])  # functional families first
    assert all(make_functional(gym_id) is None for gym_id in ids[first:])  # then the Gymnasium-only ones
    assert {row["alias"]: row["T"] for row in list_envs()[first : first + 4]} == {
        "Reacher-1": 300, "Reacher-2": 300, "Reacher-3": 400, "Reacher-4": 400
    }


def test_missing_extra_names_the_install_command(monkeypatch):
    real_import = builtins.__import__

    def no_dm_control(name, *args, **kwargs):
        if name.startswith("dm_control") or name == "mujoco":
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dm_control)
    with pytest.raises(ImportError, match=r'pip install "mamba-rl\[mujoco\]"'):
        ReacherN(1)


def test_reference_policy_finds_and_remembers_the_goal():
    returns = reference_policy_returns(1, num_tasks=3, seed=12345)  # ~0.3 s
    assert returns.sum(1).mean() > 550  # ~728 over 20 tasks (docs/environments.md)
    assert (returns[:, 1:] > 250).all()  # later sub-episodes go straight to the remembered goal


def test_inverse_kinematics_round_trips():
    policy = ReacherReferencePolicy(1, 300)
    for point in policy.path[::200]:
        angles = inverse_kinematics(point, START_JOINT_ANGLES)
        np.testing.assert_allclose(forward_kinematics(angles), point, atol=1e-9)
        assert math.isfinite(angles[0])


def test_picture_runs_the_scripted_meta_episode(tmp_path):
    """`envs --show Reacher-2`: the picture's rollout scores what the MetaEpisode rollout scores on that task."""
    result = draw_scripted_meta_episode("mamba_rl/Reacher2-v0", 8, tmp_path / "reacher2.png")
    assert result["path"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and result["seed"] == 8
    expected = reference_policy_returns(2, num_tasks=1, seed=8)[0]  # its first task is the picture's task
    np.testing.assert_allclose(result["sub_episode_returns"], expected, rtol=1e-9)
    assert result["return"] == pytest.approx(expected.sum()) and result["return"] > 500
