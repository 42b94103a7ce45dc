"""Checks shared by the environment tests (tests/test_envs_*.py).

Plain functions, imported by the test files: the Gymnasium face against the functional env step for step,
gymnasium's env checker on a registered id, one whole meta-episode through a vector env, seeding
reproducibility, and the meta-episode returns of a scripted policy over held-out tasks.
"""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mamba_rl.envs  # noqa: F401  (registers the ids)
from mamba_rl.envs.core import GymnasiumAdapter
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.vector import FunctionalVectorEnv

KEY = jax.random.key(0)


def assert_face_matches_functional(env, num_steps, sample_action, start_state=None, step_key=None, key=KEY):
    """Step ``GymnasiumAdapter(env)`` and ``env`` side by side on ``num_steps`` random actions and compare them.

    The face gets a task sampled from ``np.random.default_rng(1)`` and is reset with seed 0; that same
    Generator then draws every action as ``sample_action(rng)``. The functional env starts from
    ``start_state(obs, task)`` given the face's first observation (which may assert on it too); by default
    from ``env.reset(key, task)``, whose observation must match the face's. Each functional step uses
    ``step_key(face)``, taken before the face steps (default: ``key``). Every step the observations and
    rewards agree (1e-6), nothing terminates, and only step ``num_steps - 1`` is truncated.
    """
    face = GymnasiumAdapter(env)
    rng = np.random.default_rng(1)
    task = face.sample_task(rng)
    face.set_task(task)
    obs, _ = face.reset(seed=0)
    if start_state is None:
        state = env.reset(key, task)
        np.testing.assert_allclose(obs, env.observe(state))
    else:
        state = start_state(obs, task)
    for step in range(num_steps):
        action = sample_action(rng)
        this_key = key if step_key is None else step_key(face)
        obs, reward, terminated, truncated, _ = face.step(action)
        state, expected_reward, _ = env.step(this_key, state, jnp.asarray(action), task)
        np.testing.assert_allclose(obs, env.observe(state), atol=1e-6)
        assert reward == pytest.approx(float(expected_reward), abs=1e-6)
        assert not terminated
        assert truncated == (step == num_steps - 1)


def check_registered_env(env_id):
    """Run gymnasium's env checker, render check included, on the unwrapped env of the registered ``env_id``."""
    check_env(gymnasium.make(env_id).unwrapped, skip_render_check=False)


def render_registered_env(env_id):
    """The first frame of ``gymnasium.make(env_id, render_mode='rgb_array')`` after ``reset(seed=0)``; the test is
    skipped where no headless OpenGL backend works (the physics envs raise RuntimeError then)."""
    env = gymnasium.make(env_id, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        return env.render()
    except RuntimeError as error:
        pytest.skip(f"no headless OpenGL here: {error}")
    finally:
        env.close()


def run_whole_meta_episode(vector, obs, sample_actions, last_step, final_actions, check_step=None):
    """Step ``vector`` (just reset, with first observation ``obs``) through one whole meta-episode.

    Actions are ``sample_actions(rng)`` with ``rng = np.random.default_rng(0)``. After every step ``t``,
    ``check_step(t, previous_obs, batch)`` runs (if given) and ``is_last`` must hold in every env exactly
    at ``t == last_step``. Then one more step with ``final_actions`` must auto-reset every env (``is_first``).
    """
    rng = np.random.default_rng(0)
    for t in range(vector.meta_episode_length):
        batch = vector.step(sample_actions(rng))
        if check_step is not None:
            check_step(t, obs, batch)
        assert batch.is_last.all() == (t == last_step)
        obs = batch.obs
    assert vector.step(final_actions).is_first.all()


def assert_seeding_reproduces(run, seed, other_seed):
    """``run(seed) -> (tasks, trajectory)``: the same seed gives the same tasks and trajectory, another seed
    other tasks. Returns the ``(tasks, trajectory)`` of ``seed``."""
    tasks_a, traj_a = run(seed)
    tasks_b, traj_b = run(seed)
    tasks_c, _ = run(other_seed)
    np.testing.assert_array_equal(tasks_a, tasks_b)
    np.testing.assert_array_equal(traj_a, traj_b)
    assert not np.allclose(tasks_a, tasks_c)
    return tasks_a, traj_a


def held_out_tasks(env, num_tasks, seed):
    """``num_tasks`` held-out tasks of ``env``, drawn from ``seed`` by its functional vector env."""
    return FunctionalVectorEnv(MetaEpisodeFn(env), num_envs=1, seed=0).sample_tasks(num_tasks, seed=seed)


def meta_episode_returns(env, policy, policy_init, tasks, seed=None):
    """Meta-episode returns f32[len(tasks)] (a jax array) of ``policy(policy_state, obs) -> (action,
    policy_state)``, starting from ``policy_init``, on ``MetaEpisodeFn(env)`` in each of ``tasks``.

    With ``seed`` None every reset and step uses the fixed key ``KEY``; otherwise each task gets its own key
    from ``jax.random.split(jax.random.key(seed), len(tasks))``, used for the reset and split into one key a
    step.
    """
    meta = MetaEpisodeFn(env)
    batched_tasks = jax.tree_util.tree_map(lambda *leaves: jnp.asarray(np.stack(leaves)), *tasks)

    def episode(task, key):
        meta_state, obs = meta.reset(key, task)

        def body(carry, step_key):
            meta_state, obs, policy_state = carry
            action, policy_state = policy(policy_state, obs)
            meta_state, obs, reward, _, _ = meta.step(key if step_key is None else step_key, meta_state, action)
            return (meta_state, obs, policy_state), reward

        step_keys = None if seed is None else jax.random.split(key, meta.meta_episode_length)
        _, rewards = jax.lax.scan(body, (meta_state, obs, policy_init), step_keys, meta.meta_episode_length)
        return rewards.sum()

    if seed is None:
        return jax.jit(jax.vmap(lambda task: episode(task, KEY)))(batched_tasks)
    keys = jax.random.split(jax.random.key(seed), len(tasks))
    return jax.jit(jax.vmap(episode))(batched_tasks, keys)


def mean_meta_episode_return(env, policy, policy_init, tasks, seed=None):
    """The mean over ``tasks`` of :func:`meta_episode_returns`, as a float."""
    return float(meta_episode_returns(env, policy, policy_init, tasks, seed).mean())
