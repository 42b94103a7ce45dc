"""Meta-episode logic (functional and Gymnasium), user MetaEnvs through make_vector, and registry errors."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.envs import list_envs, make_functional, make_vector
from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter, MetaEnv, check_meta_env
from mamba_rl.envs.meta import MetaEpisode, MetaEpisodeFn
from mamba_rl.envs.families.prn.env import PointRobotNavigation, PointRobotTask
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv

KEY = jax.random.key(0)
T, K = 10, 3
H = T * K
UP_GOAL = PointRobotTask(goal=jnp.array([0.0, 1.0]))


def run_functional(meta, task, actions):
    """All outputs of a meta-episode of MetaEpisodeFn, as numpy (obs has H + 1 rows)."""
    meta_state, obs = jax.jit(meta.reset)(KEY, task)
    step = jax.jit(meta.step)
    observations, rewards, lasts, starts = [np.asarray(obs)], [], [], []
    for action in actions:
        meta_state, obs, reward, is_last, start = step(KEY, meta_state, action)
        observations.append(np.asarray(obs))
        rewards.append(float(reward))
        lasts.append(bool(is_last))
        starts.append(bool(start))
    return np.stack(observations), np.array(rewards), np.array(lasts), np.array(starts)


def test_meta_episode_has_k_sub_episodes_of_t_steps_and_exact_features():
    meta = MetaEpisodeFn(PointRobotNavigation(sub_episode_length=T, num_sub_episodes=K))
    assert meta.meta_episode_length == H and meta.obs_dim_aug == 4
    up = jnp.array([0.0, 1.0])
    obs, rewards, lasts, starts = run_functional(meta, UP_GOAL, [up] * H)
    assert obs.shape == (H + 1, 4)
    assert lasts.tolist() == [False] * (H - 1) + [True]
    boundaries = [T * (k + 1) - 1 for k in range(K - 1)]  # transitions that ended sub-episodes 1..K-1
    assert np.flatnonzero(starts).tolist() == boundaries
    # time feature: t / H; reward feature: the reward returned by the transition that produced the obs
    np.testing.assert_allclose(obs[:, 3], np.arange(H + 1) / H, atol=1e-7)
    np.testing.assert_allclose(obs[1:, 2], rewards)
    assert obs[0, 2] == 0.0
    # going straight up: y = 0.1 * steps in the sub-episode, reset to the origin at each boundary
    steps_in_sub = np.concatenate([[0], np.tile(np.arange(1, T + 1), K)])
    steps_in_sub[np.array(boundaries) + 1] = 0
    np.testing.assert_allclose(obs[:, 1], 0.1 * steps_in_sub, atol=1e-5)
    np.testing.assert_allclose(obs[:, 0], 0.0)
    # the reward at a boundary is the one of the transition that ended the sub-episode (y = 1.0, at the goal)
    np.testing.assert_allclose(rewards[boundaries], 1.0, atol=1e-5)
    expected_sub_return = 0.8 + 0.9 + 1.0  # y = 0.8, 0.9, 1.0 are within 0.2 of the goal
    np.testing.assert_allclose(rewards.reshape(K, T).sum(-1), expected_sub_return, atol=1e-4)


@pytest.mark.parametrize("reward_in_obs, time_in_obs, dim", [(False, False, 2), (True, False, 3), (False, True, 3)])
def test_features_can_be_switched_off(reward_in_obs, time_in_obs, dim):
    meta = MetaEpisodeFn(PointRobotNavigation(sub_episode_length=T, num_sub_episodes=K), reward_in_obs, time_in_obs)
    assert meta.obs_dim_aug == dim
    obs, rewards, _, _ = run_functional(meta, UP_GOAL, [jnp.array([0.0, 1.0])] * 9)
    assert obs.shape == (10, dim)
    if dim == 3:
        expected = rewards[-1] if reward_in_obs else 9 / H
        np.testing.assert_allclose(obs[-1, 2], expected, atol=1e-6)


class CountToThree(FunctionalEnv):
    """A tiny functional env that terminates on its third step (to test early sub-episode ends)."""

    obs_dim, action_dim, discrete = 1, 1, False
    sub_episode_length, num_sub_episodes = 5, 2

    def sample_task(self, key):
        return jnp.zeros(())

    def reset(self, key, task):
        return jnp.zeros((), jnp.int32)

    def step(self, key, state, action, task):
        return state + 1, jnp.float32(1.0), state + 1 >= 3

    def observe(self, state):
        return state.astype(jnp.float32)[None]


def test_inner_termination_ends_the_sub_episode_in_both_versions():
    env = CountToThree()
    _, _, lasts, starts = run_functional(MetaEpisodeFn(env), env.sample_task(KEY), [jnp.zeros(1)] * 6)
    assert np.flatnonzero(starts).tolist() == [2] and np.flatnonzero(lasts).tolist() == [5]
    wrapped = MetaEpisode(GymnasiumAdapter(env))
    wrapped.reset(seed=0)
    outcomes = [wrapped.step(np.zeros(1, np.float32)) for _ in range(6)]
    assert [o[4]["sub_episode_start"] for o in outcomes] == starts.tolist()
    assert [o[3] for o in outcomes] == lasts.tolist()
    assert [o[2] for o in outcomes] == [False] * 6  # the meta-episode is truncated, never terminated
    assert outcomes[-1][4]["inner_terminated"]
    np.testing.assert_allclose(outcomes[2][4]["final_sub_episode_obs"][0], 3.0)


def test_gymnasium_wrapper_agrees_with_the_functional_meta_episode_on_prn():
    env = PointRobotNavigation(sub_episode_length=T, num_sub_episodes=K)
    wrapped = MetaEpisode(GymnasiumAdapter(env))
    assert wrapped.observation_space.shape == (4,) and wrapped.observation_space.dtype == np.float32
    task = wrapped.sample_task(np.random.default_rng(5))
    actions = np.random.default_rng(6).uniform(-1.5, 1.5, size=(H, 2)).astype(np.float32)
    obs_fn, rewards_fn, lasts_fn, starts_fn = run_functional(MetaEpisodeFn(env), task, list(actions))

    obs, info = wrapped.reset(seed=1, options={"task": task})
    assert info["is_first"] and info["sub_episode"] == 0
    np.testing.assert_allclose(obs, obs_fn[0])
    for i, action in enumerate(actions):
        obs, reward, terminated, truncated, info = wrapped.step(action)
        np.testing.assert_allclose(obs, obs_fn[i + 1], atol=1e-5)
        assert reward == pytest.approx(rewards_fn[i], abs=1e-6)
        assert truncated == lasts_fn[i] and not terminated and not info["is_first"]
        assert info["sub_episode_start"] == starts_fn[i]
        assert info["sub_episode"] == min((i + 1) // T, K - 1)
        np.testing.assert_array_equal(info["task"].goal, task.goal)
        if starts_fn[i]:
            # the last observation of the ended sub-episode, before the reset to the origin
            expected_position = obs_fn[i][:2] + 0.1 * np.clip(action, -1, 1)
            np.testing.assert_allclose(info["final_sub_episode_obs"][:2], expected_position, atol=1e-5)
            np.testing.assert_allclose(obs[:2], 0.0)
        else:
            assert "final_sub_episode_obs" not in info


def test_meta_episode_reset_samples_new_tasks_reproducibly():
    def goals(seed):
        wrapped = MetaEpisode(GymnasiumAdapter(PointRobotNavigation()))
        first = wrapped.reset(seed=seed)[1]["task"].goal
        return first, wrapped.reset()[1]["task"].goal

    a, b = goals(0), goals(0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], a[1])


# ---------------------------------------------------------------------------------------------
# A user-defined Gymnasium MetaEnv, used through make_vector with no library change
# ---------------------------------------------------------------------------------------------


class TwoArmedBandit(gymnasium.Env):
    """Pull the arm that pays; which one is the task."""

    sub_episode_length = 4
    num_sub_episodes = 2

    def __init__(self):
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(2)
        self.paying_arm = 0

    def sample_task(self, rng):
        return int(rng.integers(2))

    def set_task(self, task):
        self.paying_arm = int(task)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.ones(1, np.float32), float(action == self.paying_arm), False, False, {}


class BanditWithoutSetTask(gymnasium.Env):
    def __init__(self):
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(2)

    def sample_task(self, rng):
        return 0


class BanditWithoutLengths(TwoArmedBandit):
    sub_episode_length = None
    num_sub_episodes = None

    def __init__(self, sub_episode_length=None):
        super().__init__()
        self.constructor_got = sub_episode_length


for _id, _cls in [
    ("test_user/Bandit-v0", TwoArmedBandit),
    ("test_user/NoSetTask-v0", BanditWithoutSetTask),
    ("test_user/NoLengths-v0", BanditWithoutLengths),
]:
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_cls)


def test_user_meta_env_works_through_make_vector():
    vector = make_vector("test_user/Bandit-v0", num_envs=3, seed=0)
    assert isinstance(vector, GymnasiumVectorEnv)
    assert (vector.obs_dim, vector.action_dim, vector.discrete, vector.meta_episode_length) == (3, 2, True, 8)
    assert make_functional("test_user/Bandit-v0") is None
    obs = vector.reset(tasks=[0, 1, 1])
    np.testing.assert_allclose(obs, [[0, 0, 0]] * 3)
    for t in range(8):
        batch = vector.step(np.array([0, 0, 1]))
        np.testing.assert_allclose(batch.reward, [1, 0, 1])
        assert batch.is_last.tolist() == [t == 7] * 3
        np.testing.assert_allclose(batch.obs[:, 2], (t + 1) / 8)
    assert vector.step(np.zeros(3, int)).is_first.all()


def test_user_env_lengths_from_kwargs_and_forwarded_to_an_accepting_constructor():
    vector = make_vector("test_user/NoLengths-v0", num_envs=1, seed=0, sub_episode_length=3, num_sub_episodes=2)
    assert vector.meta_episode_length == 6
    assert vector.envs[0].unwrapped.constructor_got == 3
    with pytest.raises(ValueError, match="num_sub_episodes"):
        make_vector("test_user/NoLengths-v0", num_envs=1, seed=0, sub_episode_length=3)


def test_user_env_missing_set_task_gets_a_clear_error():
    with pytest.raises(TypeError, match=r"(?s)lacks set_task.*def set_task\(self, task\)"):
        make_vector("test_user/NoSetTask-v0", num_envs=1, seed=0)
    with pytest.raises(TypeError, match="not a MetaEnv"):
        check_meta_env(BanditWithoutSetTask())
    assert not isinstance(BanditWithoutSetTask(), MetaEnv)
    assert isinstance(TwoArmedBandit(), MetaEnv) and isinstance(GymnasiumAdapter(PointRobotNavigation()), MetaEnv)
    check_meta_env(gymnasium.make("test_user/Bandit-v0"))  # found through Gymnasium's wrappers


def test_unknown_id_lists_the_known_ids():
    with pytest.raises(ValueError, match=r"mamba_rl/PRN-v0.*MetaEnv protocol"):
        make_vector("NoSuchEnv-v9", num_envs=1, seed=0)
    with pytest.raises(ValueError, match="PRN"):
        make_functional("NoSuchEnv-v9")


def test_registry_aliases_kwargs_and_listing():
    env = make_functional("PRN", goal_radius=0.25, num_sub_episodes=2)
    assert isinstance(env, PointRobotNavigation) and env.goal_radius == 0.25 and env.num_sub_episodes == 2
    vector = make_vector("mamba_rl/PRN-v0", num_envs=2, seed=0, time_in_obs=False, sub_episode_length=20)
    assert isinstance(vector, FunctionalVectorEnv)
    assert (vector.obs_dim, vector.meta_episode_length) == (3, 60)
    (row,) = [r for r in list_envs() if r["id"] == "mamba_rl/PRN-v0"]
    assert row["alias"] == "PRN" and (row["T"], row["K"]) == (100, 3) and row["description"]
    assert "Box" in row["observation_space"] and "Box" in row["action_space"]


def test_an_id_in_another_case_names_its_env_and_a_near_miss_is_suggested():
    from mamba_rl.envs.registry import canonical_id, make_functional

    assert canonical_id("prn") == canonical_id("PRN") == "mamba_rl/PRN-v0"
    assert canonical_id("rooms-3") == "mamba_rl/Rooms3-v0"
    with pytest.raises(ValueError, match=r"unknown environment id 'PNR'\. Did you mean PRN\?") as error:
        make_functional("PNR")
    assert len(str(error.value)) < 700  # the aliases, not every id twice
    with pytest.raises(ValueError, match=r"'NoSuchEnv-v9'\. Known: PRN, "):
        make_functional("NoSuchEnv-v9")


@pytest.mark.parametrize("program", [
    "import gymnasium as gym, mamba_rl; env = gym.make('mamba_rl/PRN-v0')",
    "import gymnasium as gym; env = gym.make('mamba_rl:mamba_rl/Rooms3-v0')",
    "import mamba_rl, gymnasium as gym; env = gym.make('mamba_rl/PRN-v0')",  # mamba_rl first: when Gymnasium comes
    "import mamba_rl; import gymnasium as gym; gym.register_envs(mamba_rl); env = gym.make('mamba_rl/Reacher1-v0')",
    "import mamba_rl, mamba_rl.envs, gymnasium as gym; env = gym.make('mamba_rl/PRN-v0')",
    "import sys, mamba_rl; assert 'jax' not in sys.modules and 'gymnasium' not in sys.modules",
])
def test_import_mamba_rl_registers_the_gymnasium_ids_for_a_gymnasium_user(program):
    """In a fresh interpreter: `import mamba_rl` registers the ids, before or after Gymnasium; alone, it loads
    neither."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
