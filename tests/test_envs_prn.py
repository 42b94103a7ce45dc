"""PRN: dynamics, reward, task distribution, the Gymnasium face, seeding and the scripted reference policy."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mamba_rl.envs  # noqa: F401  (registers the ids)
from env_checks import (
    assert_face_matches_functional,
    assert_seeding_reproduces,
    check_registered_env,
    held_out_tasks,
    mean_meta_episode_return,
)
from mamba_rl.envs.core import GymnasiumAdapter
from mamba_rl.envs.families.prn.env import PointRobotNavigation, PointRobotState, PointRobotTask
from mamba_rl.envs.families.prn.policy import prn_reference_policy, prn_reference_policy_init

KEY = jax.random.key(0)
UP_GOAL = PointRobotTask(goal=jnp.array([0.0, 1.0]))


def test_starts_at_origin_and_moves_a_tenth_of_the_clipped_action():
    env = PointRobotNavigation()
    state = env.reset(KEY, UP_GOAL)
    np.testing.assert_array_equal(env.observe(state), [0.0, 0.0])
    state, _, terminated = env.step(KEY, state, jnp.array([0.5, -0.3]), UP_GOAL)
    np.testing.assert_allclose(env.observe(state), [0.05, -0.03], atol=1e-7)
    assert not terminated
    state, _, _ = env.step(KEY, state, jnp.array([5.0, -7.0]), UP_GOAL)  # clipped to (1, -1)
    np.testing.assert_allclose(env.observe(state), [0.15, -0.13], atol=1e-7)


def test_position_is_unbounded():
    env = PointRobotNavigation()
    state = env.reset(KEY, UP_GOAL)
    for _ in range(30):
        state, _, _ = env.step(KEY, state, jnp.array([1.0, -1.0]), UP_GOAL)
    np.testing.assert_allclose(env.observe(state), [3.0, -3.0], atol=1e-5)


@pytest.mark.parametrize(
    "position, expected",
    [((0.0, 0.9), 0.9), ((0.1, 1.0), 0.9), ((0.0, 1.0), 1.0), ((0.0, 0.75), 0.0), ((0.3, 0.3), 0.0)],
)
def test_reward_is_one_minus_distance_inside_the_goal_radius(position, expected):
    env = PointRobotNavigation()
    # stepping with a zero action from `position` rewards that position
    _, reward, _ = env.step(KEY, PointRobotState(jnp.array(position)), jnp.zeros(2), UP_GOAL)
    np.testing.assert_allclose(reward, expected, atol=1e-6)


def test_goal_radius_is_configurable():
    env = PointRobotNavigation(goal_radius=0.5)
    _, reward, _ = env.step(KEY, PointRobotState(jnp.array([0.0, 0.6])), jnp.zeros(2), UP_GOAL)
    np.testing.assert_allclose(reward, 0.6, atol=1e-6)


def test_goals_lie_on_the_upper_half_unit_circle():
    env = PointRobotNavigation()
    goals = jax.vmap(env.sample_task)(jax.random.split(KEY, 2000)).goal  # f32[2000, 2]
    np.testing.assert_allclose(jnp.linalg.norm(goals, axis=-1), 1.0, atol=1e-6)
    angles = np.arctan2(goals[:, 1], goals[:, 0])
    assert angles.min() >= 0.0 and angles.max() <= np.pi
    assert angles.min() < 0.05 and angles.max() > np.pi - 0.05  # the whole half circle is covered
    assert abs(angles.mean() - np.pi / 2) < 0.1


def test_gymnasium_face_agrees_with_the_functional_env_step_for_step():
    assert_face_matches_functional(
        PointRobotNavigation(sub_episode_length=40),
        40,
        lambda rng: rng.uniform(-2, 2, size=2).astype(np.float32),  # also outside [-1, 1]
    )


def test_gymnasium_face_rejects_bad_actions():
    face = GymnasiumAdapter(PointRobotNavigation())
    face.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        face.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        face.step(np.array([np.nan, 0.0], np.float32))


def test_seeding_reproduces_tasks_and_trajectories():
    def run(seed):
        face = gymnasium.make("mamba_rl/PRN-v0")
        obs, _ = face.reset(seed=seed)
        task = face.unwrapped.task.goal
        face.action_space.seed(seed)
        trajectory = [face.step(face.action_space.sample())[0] for _ in range(5)]
        return task, np.stack([obs] + trajectory)

    assert_seeding_reproduces(run, 3, 4)
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    face = GymnasiumAdapter(PointRobotNavigation())
    np.testing.assert_array_equal(face.sample_task(rng_a).goal, face.sample_task(rng_b).goal)


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # PRN's plane is unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/PRN-v0")


def test_registered_id_forwards_kwargs():
    env = gymnasium.make("mamba_rl/PRN-v0", goal_radius=0.3, sub_episode_length=7)
    assert env.unwrapped.functional_env.goal_radius == 0.3
    assert env.get_wrapper_attr("sub_episode_length") == 7


def test_render_draws_goal_and_robot():
    face = GymnasiumAdapter(PointRobotNavigation(), render_mode="rgb_array")
    face.set_task(PointRobotTask(goal=np.array([0.0, 1.0], np.float32)))
    face.reset(seed=0)
    image = face.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert (220, 40, 40) in colours and (120, 200, 120) in colours  # robot and goal are visible


def test_reference_policy_is_near_bayes_optimal_and_beats_a_task_blind_policy():
    env = PointRobotNavigation()
    held_out = held_out_tasks(env, 200, seed=12345)
    init = prn_reference_policy_init()
    reference = mean_meta_episode_return(env, prn_reference_policy, init, held_out)
    straight_up = mean_meta_episode_return(env, lambda state, obs: (jnp.array([0.0, 1.0]), state), init, held_out)
    assert reference >= 200.0
    assert straight_up < 0.5 * reference
