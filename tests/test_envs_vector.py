"""Vectorised meta-envs: auto-reset convention, fixed task sets and queues, seeding, action checks, and the
functional and Gymnasium implementations producing the same data."""

import jax.numpy as jnp
import numpy as np
import pytest

from env_checks import assert_seeding_reproduces
from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.families.prn.env import PointRobotNavigation
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv

T, K, N = 5, 2, 3
H = T * K


def prn():
    return PointRobotNavigation(sub_episode_length=T, num_sub_episodes=K)


def functional_prn(seed=0, num_envs=N):
    return FunctionalVectorEnv(MetaEpisodeFn(prn()), num_envs, seed)


def gymnasium_prn(seed=0, num_envs=N):
    return GymnasiumVectorEnv([lambda: GymnasiumAdapter(prn())] * num_envs, seed)


def goals(tasks):
    return np.stack([task.goal for task in tasks])


@pytest.mark.parametrize("make", [functional_prn, gymnasium_prn])
def test_auto_reset_happens_on_the_call_after_is_last(make):
    vector = make()
    assert (vector.obs_dim, vector.action_dim, vector.discrete, vector.meta_episode_length) == (4, 2, False, H)
    obs = vector.reset()
    assert obs.shape == (N, 4) and obs.dtype == np.float32
    first_tasks = goals(vector.current_tasks())
    up = np.tile([0.0, 1.0], (N, 1)).astype(np.float32)
    for t in range(H):
        batch = vector.step(up)
        assert batch.obs.shape == (N, 4) and batch.obs.dtype == np.float32
        assert not batch.is_first.any() and not batch.is_terminal.any()
        assert batch.is_last.tolist() == [t == H - 1] * N
        assert batch.sub_episode.tolist() == [min((t + 1) // T, K - 1)] * N
    np.testing.assert_allclose(batch.obs[:, 3], 1.0)  # t / H at the last observation
    batch = vector.step(np.full((N, 2), 0.7, np.float32))  # action ignored: this call resets
    assert batch.is_first.all() and not batch.is_last.any()
    np.testing.assert_array_equal(batch.reward, 0.0)
    np.testing.assert_array_equal(batch.obs, 0.0)  # origin, last reward 0, time 0
    assert batch.sub_episode.tolist() == [0] * N
    assert not np.allclose(goals(vector.current_tasks()), first_tasks)  # new tasks from the sampler
    batch = vector.step(up)
    assert not batch.is_first.any()
    np.testing.assert_allclose(batch.obs[:, :2], [[0.0, 0.1]] * N, atol=1e-6)


@pytest.mark.parametrize("make", [functional_prn, gymnasium_prn])
def test_fixed_tasks_reproduce_and_extra_tasks_queue_for_auto_resets(make):
    vector = make()
    tasks = vector.sample_tasks(2 * N + 1, seed=99)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(H, N, 2)).astype(np.float32)

    def rollout():
        observations = [vector.reset(tasks=tasks)]
        observations += [vector.step(a).obs for a in actions]
        return np.stack(observations)

    first = rollout()
    np.testing.assert_array_equal(goals(vector.current_tasks()), goals(tasks[:N]))
    np.testing.assert_array_equal(first, rollout())
    vector.step(actions[0])  # auto-reset: the queued tasks, in env order
    np.testing.assert_array_equal(goals(vector.current_tasks()), goals(tasks[N : 2 * N]))
    for a in actions:
        vector.step(a)
    vector.step(actions[0])  # the one task left goes to env 0, the others sample
    now = goals(vector.current_tasks())
    np.testing.assert_array_equal(now[0], tasks[2 * N].goal)
    assert not np.isin(now[1:], goals(tasks)).all()
    with pytest.raises(ValueError, match="at least num_envs"):
        vector.reset(tasks=tasks[:1])


@pytest.mark.parametrize("make", [functional_prn, gymnasium_prn])
def test_same_seed_same_tasks_and_trajectories(make):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(H + 3, N, 2)).astype(np.float32)

    def run(seed):
        vector = make(seed)
        observations = [vector.reset()]
        observations += [vector.step(a).obs for a in actions]
        return goals(vector.current_tasks()), np.stack(observations)

    tasks_a, _ = assert_seeding_reproduces(run, 1, 2)
    assert len({tuple(g) for g in tasks_a}) == N  # the envs do not share a task


def test_held_out_task_sets_depend_only_on_the_seed_and_match_across_implementations():
    a = goals(functional_prn(seed=0).sample_tasks(20, seed=5))
    np.testing.assert_array_equal(a, goals(functional_prn(seed=1).sample_tasks(20, seed=5)))
    np.testing.assert_allclose(a, goals(gymnasium_prn().sample_tasks(20, seed=5)), atol=1e-7)
    assert not np.allclose(a, goals(functional_prn().sample_tasks(20, seed=6)))


def test_both_implementations_produce_identical_data_on_prn():
    functional, gymnasium_based = functional_prn(), gymnasium_prn()
    tasks = functional.sample_tasks(3 * N, seed=3)
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, size=(2 * H + 4, N, 2)).astype(np.float32)
    np.testing.assert_allclose(functional.reset(tasks=tasks), gymnasium_based.reset(tasks=tasks))
    for a in actions:
        x, y = functional.step(a), gymnasium_based.step(a)
        np.testing.assert_allclose(x.obs, y.obs, atol=1e-5)
        np.testing.assert_allclose(x.reward, y.reward, atol=1e-6)
        for field in ("is_first", "is_last", "is_terminal", "sub_episode"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field), err_msg=field)
            assert getattr(x, field).dtype == getattr(y, field).dtype, field


@pytest.mark.parametrize("make", [functional_prn, gymnasium_prn])
def test_bad_actions_raise_clear_errors(make):
    vector = make()
    with pytest.raises(RuntimeError, match="reset"):
        vector.step(np.zeros((N, 2), np.float32))
    vector.reset()
    with pytest.raises(ValueError, match="shape"):
        vector.step(np.zeros((N, 3), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        vector.step(np.full((N, 2), np.nan, np.float32))


class PickTheArm(FunctionalEnv):
    """Discrete functional env: reward 1 for the arm named by the task; terminates after a correct pull."""

    obs_dim, action_dim, discrete = 1, 3, True
    sub_episode_length, num_sub_episodes = 4, 2

    def sample_task(self, key):
        import jax

        return jax.random.randint(key, (), 0, self.action_dim)

    def reset(self, key, task):
        return jnp.zeros((), jnp.float32)

    def step(self, key, state, action, task):
        correct = action == task
        return state + 1, correct.astype(jnp.float32), correct

    def observe(self, state):
        return state[None]


def test_discrete_actions_as_integers_or_one_hot_and_terminal_flag():
    env = PickTheArm()
    tasks = [np.int32(2), np.int32(0)]
    functional = FunctionalVectorEnv(MetaEpisodeFn(env), 2, seed=0)
    gymnasium_based = GymnasiumVectorEnv([lambda: GymnasiumAdapter(env)] * 2, seed=0)
    integers = np.array([0, 0])
    one_hot = np.eye(3, dtype=np.float32)[integers]
    functional.reset(tasks=tasks)
    gymnasium_based.reset(tasks=tasks)
    # env 1 is right at once (sub-episode ends by termination), env 0 never is (ends after T steps)
    for t in range(2 * 4):
        x = functional.step(integers if t % 2 else one_hot)
        y = gymnasium_based.step(one_hot if t % 2 else integers)
        for field in x._fields:
            np.testing.assert_allclose(getattr(x, field), getattr(y, field), err_msg=f"{field} at {t}")
        if t == 1:  # env 1: terminated on the second sub-episode's first step
            assert x.is_last.tolist() == [False, True] and x.is_terminal.tolist() == [False, True]
    assert x.is_last.tolist() == [True, False] and not x.is_terminal.any()  # env 0: truncated, not terminal
    with pytest.raises(ValueError, match="discrete"):
        functional.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        gymnasium_based.step(np.array([0, 3]))


@pytest.mark.parametrize("make", [functional_prn, gymnasium_prn])
def test_a_restored_rng_state_continues_the_task_stream_instead_of_restarting_it(make):
    """What a resumed training run relies on: an env rebuilt from the seed and given a saved `rng_state` draws
    new tasks (not the run's first ones), the same ones each time."""
    actions = np.zeros((N, 2), np.float32)
    running = make(seed=0)
    running.reset()
    first = goals(running.current_tasks())
    for _ in range(2 * (H + 1)):  # two meta-episodes per env
        running.step(actions)
    saved = running.rng_state()

    def resumed_tasks():
        env = make(seed=0)
        env.set_rng_state(saved)
        env.reset()
        return goals(env.current_tasks())

    continued = resumed_tasks()
    assert not np.allclose(continued, first)
    np.testing.assert_array_equal(continued, resumed_tasks())
    fresh = make(seed=0)
    fresh.reset()
    np.testing.assert_array_equal(goals(fresh.current_tasks()), first)  # without it: the stream restarts


def test_functional_rng_state_rejects_another_num_envs():
    with pytest.raises(ValueError, match="num_envs"):
        functional_prn(num_envs=2).set_rng_state(functional_prn(num_envs=3).rng_state())
