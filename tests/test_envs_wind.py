"""PRN-Wind: wind before the clip, zero wind is PRN, seeding, the Gymnasium face, vectorisation, reference policy."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mamba_rl.envs  # noqa: F401  (registers the ids)
from mamba_rl.envs.core import GymnasiumFace
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.point_robot import (
    PointRobotNavigation,
    PointRobotState,
    PointRobotTask,
    prn_reference_policy,
    prn_reference_policy_init,
)
from mamba_rl.envs.point_robot_wind import PointRobotWind, prn_wind_reference_policy
from mamba_rl.envs.registry import make_functional, make_vector
from mamba_rl.envs.vector import FunctionalVectorEnv

KEY = jax.random.key(0)
UP_GOAL = PointRobotTask(goal=jnp.array([0.0, 1.0]))
ORIGIN = PointRobotState(jnp.zeros(2, jnp.float32))


def _displacements(env, action, num_keys=2000):
    """f32[num_keys, 2]: one step from the origin with ``action`` under ``num_keys`` different step keys."""

    def one(key):
        state, _, _ = env.step(key, ORIGIN, action, UP_GOAL)
        return state.position

    return np.asarray(jax.vmap(one)(jax.random.split(KEY, num_keys)))


def test_wind_is_added_to_the_action_before_the_clip():
    action = jnp.array([0.9, -0.9])
    env = PointRobotWind(wind_std=0.3)
    key = jax.random.key(5)
    wind = 0.3 * jax.random.normal(key, (2,), jnp.float32)
    state, _, _ = env.step(key, ORIGIN, action, UP_GOAL)
    np.testing.assert_allclose(state.position, 0.1 * np.clip(action + wind, -1, 1), atol=1e-7)
    # however strong the wind, a step still moves at most 0.1 per axis, and mostly exactly 0.1 (saturated)
    steps = _displacements(PointRobotWind(wind_std=100.0), jnp.zeros(2))
    assert np.abs(steps).max() <= 0.1 + 1e-7
    assert np.linalg.norm(steps, axis=-1).max() <= 0.1 * np.sqrt(2) + 1e-7
    assert np.mean(np.isclose(np.abs(steps), 0.1)) > 0.95


def test_default_wind_is_centred_with_std_0_3_in_action_units():
    env = PointRobotWind()
    assert env.wind_std == 0.3
    steps = _displacements(env, jnp.zeros(2), num_keys=4000) / 0.1  # the clip is almost never active at std 0.3
    np.testing.assert_allclose(steps.mean(0), 0.0, atol=0.03)
    np.testing.assert_allclose(steps.std(0), 0.3, atol=0.02)
    assert abs(np.corrcoef(steps.T)[0, 1]) < 0.06  # independent axes


def test_zero_wind_is_exactly_prn():
    windless, prn = PointRobotWind(wind_std=0.0), PointRobotNavigation()
    rng = np.random.default_rng(0)
    task = prn.sample_task(KEY)
    state_a, state_b = windless.reset(KEY, task), prn.reset(KEY, task)
    for key in jax.random.split(KEY, 60):
        action = jnp.asarray(rng.uniform(-1.5, 1.5, size=2), jnp.float32)
        state_a, reward_a, _ = windless.step(key, state_a, action, task)
        state_b, reward_b, _ = prn.step(key, state_b, action, task)
        np.testing.assert_array_equal(state_a.position, state_b.position)
        np.testing.assert_array_equal(reward_a, reward_b)
    assert windless.sub_episode_length == 100 and windless.num_sub_episodes == 3


def test_zero_wind_vector_env_reproduces_prn():
    actions = np.random.default_rng(2).uniform(-1, 1, size=(30, 3, 2)).astype(np.float32)
    windless, prn = make_vector("PRN-Wind", 3, seed=4, wind_std=0.0), make_vector("PRN", 3, seed=4)
    np.testing.assert_array_equal(windless.reset(), prn.reset())
    for step_actions in actions:
        a, b = windless.step(step_actions), prn.step(step_actions)
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.reward, b.reward)


def test_seeding_reproduces_windy_trajectories():
    def run(seed):
        face = gymnasium.make("mamba_rl/PRN-Wind-v0")
        obs, _ = face.reset(seed=seed)
        trajectory = [face.step(np.zeros(2, np.float32))[0] for _ in range(10)]
        return np.stack([obs] + trajectory)

    traj_a, traj_b, traj_c = run(3), run(3), run(4)
    np.testing.assert_array_equal(traj_a, traj_b)
    assert np.abs(np.diff(traj_a, axis=0)).min() > 0  # zero actions, yet the wind moves the robot every step
    assert not np.allclose(traj_a, traj_c)


def test_gymnasium_face_agrees_with_the_functional_env_step_for_step():
    env = PointRobotWind(sub_episode_length=40)
    face = GymnasiumFace(env)
    rng = np.random.default_rng(1)
    task = face.sample_task(rng)
    face.set_task(task)
    obs, _ = face.reset(seed=0)
    state = PointRobotState(jnp.asarray(obs))  # PRN starts at the origin
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    for step in range(40):
        action = rng.uniform(-2, 2, size=2).astype(np.float32)
        _, step_key = jax.random.split(face._key)  # the face's next step key (its key schedule)
        obs, reward, terminated, truncated, _ = face.step(action)
        state, expected_reward, _ = env.step(step_key, state, jnp.asarray(action), task)
        np.testing.assert_allclose(obs, env.observe(state), atol=1e-6)
        assert reward == pytest.approx(float(expected_reward), abs=1e-6)
        assert not terminated
        assert truncated == (step == 39)


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # the plane is unbounded
def test_gymnasium_checker_passes():
    check_env(gymnasium.make("mamba_rl/PRN-Wind-v0").unwrapped, skip_render_check=False)


def test_registered_ids_and_kwargs():
    assert isinstance(make_functional("PRN-Wind"), PointRobotWind)
    env = gymnasium.make("mamba_rl/PRN-Wind-v0", wind_std=0.1, goal_radius=0.3)
    assert env.unwrapped.functional_env.wind_std == 0.1 and env.unwrapped.functional_env.goal_radius == 0.3
    with pytest.raises(ValueError, match="wind_std"):
        PointRobotWind(wind_std=-1.0)


def test_vector_env_runs_whole_meta_episodes():
    vector = make_vector("mamba_rl/PRN-Wind-v0", num_envs=4, seed=0)
    obs = vector.reset()
    assert obs.shape == (4, 4) and vector.meta_episode_length == 300
    rng = np.random.default_rng(0)
    for t in range(vector.meta_episode_length):
        previous = obs
        batch = vector.step(rng.uniform(-1, 1, size=(4, 2)).astype(np.float32))
        obs = batch.obs
        if t % 100 != 99:  # within a sub-episode: a step moves at most 0.1 per axis
            assert np.abs(obs[:, :2] - previous[:, :2]).max() <= 0.1 + 1e-6
        assert batch.is_last.all() == (t == 299)
    assert vector.step(np.zeros((4, 2), np.float32)).is_first.all()


def _mean_return(env, policy, tasks):
    """Mean meta-episode return of ``policy(policy_state, obs) -> (action, policy_state)`` on ``tasks``."""
    meta = MetaEpisodeFn(env)
    goals = jnp.asarray(np.stack([task.goal for task in tasks]))

    def episode(goal, key):
        meta_state, obs = meta.reset(key, PointRobotTask(goal))

        def body(carry, step_key):
            meta_state, obs, policy_state = carry
            action, policy_state = policy(policy_state, obs)
            meta_state, obs, reward, _, _ = meta.step(step_key, meta_state, action)
            return (meta_state, obs, policy_state), reward

        carry = (meta_state, obs, prn_reference_policy_init())
        _, rewards = jax.lax.scan(body, carry, jax.random.split(key, meta.meta_episode_length))
        return rewards.sum()

    keys = jax.random.split(jax.random.key(7), len(tasks))
    return float(jax.jit(jax.vmap(episode))(goals, keys).mean())


def test_reference_policy_copes_with_the_wind_and_beats_task_blind_behaviour():
    env = PointRobotWind()
    held_out = FunctionalVectorEnv(MetaEpisodeFn(env), num_envs=1, seed=0).sample_tasks(200, seed=12345)
    reference = _mean_return(env, prn_wind_reference_policy, held_out)
    windless_script = _mean_return(env, prn_reference_policy, held_out)
    straight_up = _mean_return(env, lambda state, obs: (jnp.array([0.0, 1.0]), state), held_out)
    # ~249 over 1000 tasks (PRN's script gets ~263 without wind): the goal is found in the first sub-episode
    # and the next two are spent almost entirely on it; 220 leaves room for sampling noise only
    assert reference >= 220.0
    assert reference > windless_script + 40.0  # PRN's script stalls its sweep in the wind (~169)
    assert straight_up < 0.5 * reference
