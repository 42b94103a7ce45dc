"""PRN-Wind: wind before the clip, zero wind is PRN, seeding, the Gymnasium face, vectorisation, reference policy."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mamba_rl.envs  # noqa: F401  (registers the ids)
from env_checks import (
    assert_face_matches_functional,
    check_registered_env,
    held_out_tasks,
    mean_meta_episode_return,
    run_whole_meta_episode,
)
from mamba_rl.envs.families.prn.env import PointRobotNavigation, PointRobotState, PointRobotTask
from mamba_rl.envs.families.prn.policy import prn_reference_policy, prn_reference_policy_init
from mamba_rl.envs.families.prn_wind.env import PointRobotWind
from mamba_rl.envs.families.prn_wind.policy import prn_wind_reference_policy
from mamba_rl.envs.registry import make_functional, make_vector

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
    def start_at_origin(obs, task):
        np.testing.assert_array_equal(obs, [0.0, 0.0])
        return PointRobotState(jnp.asarray(obs))  # PRN starts at the origin

    assert_face_matches_functional(
        PointRobotWind(sub_episode_length=40),
        40,
        lambda rng: rng.uniform(-2, 2, size=2).astype(np.float32),
        start_state=start_at_origin,
        step_key=lambda face: jax.random.split(face._key)[1],  # the face's next step key (its key schedule)
    )


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # the plane is unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/PRN-Wind-v0")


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

    def check_step(t, previous, batch):
        if t % 100 != 99:  # within a sub-episode: a step moves at most 0.1 per axis
            assert np.abs(batch.obs[:, :2] - previous[:, :2]).max() <= 0.1 + 1e-6

    run_whole_meta_episode(
        vector,
        obs,
        lambda rng: rng.uniform(-1, 1, size=(4, 2)).astype(np.float32),
        299,
        np.zeros((4, 2), np.float32),
        check_step,
    )


def test_reference_policy_copes_with_the_wind_and_beats_task_blind_behaviour():
    env = PointRobotWind()
    held_out = held_out_tasks(env, 200, seed=12345)
    init = prn_reference_policy_init()
    reference = mean_meta_episode_return(env, prn_wind_reference_policy, init, held_out, seed=7)
    windless_script = mean_meta_episode_return(env, prn_reference_policy, init, held_out, seed=7)
    straight_up = mean_meta_episode_return(
        env, lambda state, obs: (jnp.array([0.0, 1.0]), state), init, held_out, seed=7
    )
    # ~249 over 1000 tasks (PRN's script gets ~263 without wind): the goal is found in the first sub-episode
    # and the next two are spent almost entirely on it; 220 leaves room for sampling noise only
    assert reference >= 220.0
    assert reference > windless_script + 40.0  # PRN's script stalls its sweep in the wind (~169)
    assert straight_up < 0.5 * reference
