"""Tests for mamba_rl.dreamer.agent.DreamerAgent: train_step, slow critic, act, resets, discrete actions,
determinism. Tiny networks only (one train_step compile per action type)."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.config import make_config
from mamba_rl.dreamer import agent as agent_module
from mamba_rl.dreamer.agent import LOOP_ONLY_FIELDS, DreamerAgent, PolicyCarry
from mamba_rl.dreamer.world_model import Batch

# The same tiny settings (and obs 4 / action 2 / T 21 batches) as the trainer tests, so that a shared
# pytest process compiles train_step once.
TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1,
            imag_starts=8, wm_indices=8, batch_size=2, bins=31, head_layers=1)
OBS_DIM, T = 4, 21
N = 8  # environments in act (one shape: one compile)


def tiny_config(**overrides):
    return make_config("mamba", "PRN", {**TINY, **overrides})


def make_batch(action_dim: int, seed: int = 0, discrete: bool = False) -> Batch:
    rng = np.random.default_rng(seed)
    b = TINY["batch_size"]
    is_first = np.zeros((b, T), bool)
    is_first[:, 0] = True
    if discrete:
        action = np.eye(action_dim, dtype=np.float32)[rng.integers(0, action_dim, (b, T))]
    else:
        action = rng.uniform(-1, 1, (b, T, action_dim)).astype(np.float32)
    action[is_first] = 0.0
    reward = (rng.random((b, T)) < 0.3).astype(np.float32)
    return Batch(obs=jnp.asarray(rng.normal(size=(b, T, OBS_DIM)).astype(np.float32)),
                 action=jnp.asarray(action), reward=jnp.asarray(reward), is_first=jnp.asarray(is_first),
                 is_terminal=jnp.zeros((b, T), bool), mask=jnp.ones((b, T), np.float32))


def snapshot(tree):
    return jax.tree_util.tree_map(lambda x: np.array(x), tree)


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def any_leaf_differs(a, b) -> bool:
    return any(not np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))


@pytest.fixture(scope="module")
def continuous():
    agent = DreamerAgent(tiny_config(), OBS_DIM, 2, discrete=False)
    batch = make_batch(2)
    state0 = snapshot(agent.init_state())
    state1, metrics1 = agent.train_step(agent.init_state(), batch, jax.random.PRNGKey(1))
    state1_copy = snapshot(state1)
    state2, metrics2 = agent.train_step(state1, batch, jax.random.PRNGKey(2))
    return dict(agent=agent, batch=batch, state0=state0, state1=state1_copy, metrics1=snapshot(metrics1),
                state2=snapshot(state2), metrics2=snapshot(metrics2))


@pytest.fixture(scope="module")
def discrete():
    agent = DreamerAgent(tiny_config(), OBS_DIM, 3, discrete=True)
    state0 = snapshot(agent.init_state())
    state1, metrics = agent.train_step(agent.init_state(), make_batch(3, discrete=True), jax.random.PRNGKey(1))
    return dict(agent=agent, state0=state0, state1=snapshot(state1), metrics=snapshot(metrics))


# ----------------------------------------------------------------------------- train_step

@pytest.mark.slow
def test_train_step_returns_finite_metrics(continuous):
    assert continuous["agent"].reinforce is False  # actor_grad auto + continuous: through the dynamics
    for metrics in (continuous["metrics1"], continuous["metrics2"]):
        for key in ("wm/loss", "wm/decoder", "wm/reward", "wm/cont", "wm/dyn_kl", "wm/rep_kl", "actor/loss",
                    "actor/entropy", "actor/return_scale", "critic/loss", "wm/grad_norm", "actor/grad_norm",
                    "critic/grad_norm"):
            assert key in metrics, key
            assert np.isfinite(metrics[key]), key
            assert np.shape(metrics[key]) == ()
    assert continuous["metrics1"]["wm/grad_norm"] > 0
    assert continuous["metrics1"]["critic/grad_norm"] > 0


@pytest.mark.slow
def test_train_step_increments_updates(continuous):
    assert int(continuous["state0"].updates) == 0
    assert int(continuous["state1"].updates) == 1
    assert int(continuous["state2"].updates) == 2


@pytest.mark.slow
def test_train_step_changes_world_model_actor_and_critic(continuous):
    s0, s1 = continuous["state0"], continuous["state1"]
    assert any_leaf_differs(s0.world_model, s1.world_model)
    assert any_leaf_differs(s0.actor, s1.actor)
    assert any_leaf_differs(s0.critic, s1.critic)
    # the optimiser states moved too
    assert any_leaf_differs(s0.world_model_opt, s1.world_model_opt)
    assert any_leaf_differs(s0.actor_opt, s1.actor_opt)


@pytest.mark.slow
def test_return_norm_is_updated(continuous):
    s0, s1 = continuous["state0"], continuous["state1"]
    assert float(s0.return_norm.low) == 0.0 and float(s0.return_norm.high) == 0.0
    assert (float(s1.return_norm.low), float(s1.return_norm.high)) != (0.0, 0.0)
    assert float(s1.return_norm.low) <= float(s1.return_norm.high)


@pytest.mark.slow
def test_slow_critic_starts_as_the_critic_and_moves_by_the_ema_fraction(continuous):
    s0, s1, s2 = continuous["state0"], continuous["state1"], continuous["state2"]
    fraction = continuous["agent"].config.slow_critic_fraction
    for slow, critic in zip(leaves(s0.slow_critic), leaves(s0.critic)):
        np.testing.assert_array_equal(slow, critic)
    moved = 0
    for before, after in ((s0, s1), (s1, s2)):
        for slow_old, slow_new, critic_new in zip(leaves(before.slow_critic), leaves(after.slow_critic),
                                                  leaves(after.critic)):
            expected = (1 - fraction) * slow_old.astype(np.float64) + fraction * critic_new.astype(np.float64)
            np.testing.assert_allclose(slow_new, expected, rtol=1e-6, atol=1e-7)
            # the ratio is only well-conditioned in float32 where the parameter is small (LayerNorm scales
            # sit at 1.0, where one ulp is ~1e-7, comparable to 0.02 * an Adam step of ~3e-5)
            gap = (np.abs(critic_new - slow_old) > 1e-6) & (np.abs(slow_old) < 0.1)
            if gap.any():
                moved += 1
                ratio = (slow_new - slow_old)[gap] / (critic_new - slow_old)[gap]
                np.testing.assert_allclose(np.median(ratio), fraction, rtol=0.05)
    assert moved > 0
    # after two updates the slow critic lags behind the critic
    assert any_leaf_differs(s2.slow_critic, s2.critic)


# ----------------------------------------------------------------------------- acting

def random_carry(agent, n, seed):
    key_d, key_s, key_a = jax.random.split(jax.random.PRNGKey(seed), 3)
    c = agent.config
    return PolicyCarry(jax.random.normal(key_d, (n, c.deter)),
                       jax.nn.one_hot(jax.random.randint(key_s, (n, c.stoch), 0, c.classes), c.classes),
                       jax.random.uniform(key_a, (n, agent.action_dim), minval=-1, maxval=1))


@pytest.mark.slow
def test_act_continuous_shape_and_range(continuous):
    agent, state = continuous["agent"], continuous["state1"]
    n = N
    obs = jax.random.normal(jax.random.PRNGKey(3), (n, OBS_DIM)) * 3.0
    for explore in (True, False):
        action, carry = agent.act(state.world_model, state.actor, agent.init_carry(n), obs, jnp.ones(n, bool),
                                  jax.random.PRNGKey(4), explore=explore)
        action = np.asarray(action)
        assert action.shape == (n, 2)
        assert np.all(np.isfinite(action)) and np.all(action >= -1.0) and np.all(action <= 1.0)
        assert carry.deter.shape == (n, agent.config.deter)
        assert carry.stoch.shape == (n, agent.config.stoch, agent.config.classes)
        np.testing.assert_array_equal(np.asarray(carry.prev_action), action)  # the carry holds what was executed
    # exploration noise: the sample differs from the mode
    a1, _ = agent.act(state.world_model, state.actor, agent.init_carry(n), obs, jnp.ones(n, bool),
                      jax.random.PRNGKey(4), explore=True)
    a2, _ = agent.act(state.world_model, state.actor, agent.init_carry(n), obs, jnp.ones(n, bool),
                      jax.random.PRNGKey(4), explore=False)
    assert np.abs(np.asarray(a1) - np.asarray(a2)).max() > 1e-3


@pytest.mark.slow
def test_act_with_is_first_ignores_the_carry(continuous):
    agent, state = continuous["agent"], continuous["state1"]
    n = N
    obs = jax.random.normal(jax.random.PRNGKey(5), (n, OBS_DIM))
    key = jax.random.PRNGKey(6)
    outs = [agent.act(state.world_model, state.actor, carry, obs, jnp.ones(n, bool), key, explore=True)
            for carry in (agent.init_carry(n), random_carry(agent, n, 1), random_carry(agent, n, 2))]
    for action, carry in outs[1:]:
        np.testing.assert_allclose(np.asarray(action), np.asarray(outs[0][0]), atol=1e-6)
        np.testing.assert_allclose(np.asarray(carry.deter), np.asarray(outs[0][1].deter), atol=1e-6)
    # without is_first the carry matters (so the comparison above can fail)
    kept = [agent.act(state.world_model, state.actor, carry, obs, jnp.zeros(n, bool), key, explore=True)
            for carry in (random_carry(agent, n, 1), random_carry(agent, n, 2))]
    assert np.abs(np.asarray(kept[0][1].deter) - np.asarray(kept[1][1].deter)).max() > 1e-4


@pytest.mark.slow
def test_act_resets_only_the_flagged_environments(continuous):
    agent, state = continuous["agent"], continuous["state1"]
    n = N
    obs = jax.random.normal(jax.random.PRNGKey(7), (n, OBS_DIM))
    is_first = jnp.array([True, False, True, False] * 2)
    key = jax.random.PRNGKey(8)
    _, c1 = agent.act(state.world_model, state.actor, random_carry(agent, n, 1), obs, is_first, key, explore=True)
    _, c2 = agent.act(state.world_model, state.actor, random_carry(agent, n, 2), obs, is_first, key, explore=True)
    d1, d2 = np.asarray(c1.deter), np.asarray(c2.deter)
    np.testing.assert_allclose(d1[0::2], d2[0::2], atol=1e-6)
    assert np.abs(d1[1::2] - d2[1::2]).max() > 1e-4


# ----------------------------------------------------------------------------- discrete actions

@pytest.mark.slow
def test_discrete_agent_uses_reinforce_and_trains(discrete):
    agent = discrete["agent"]
    assert agent.reinforce is True  # actor_grad auto + discrete
    assert agent.config.actor_grad == "auto"
    metrics = discrete["metrics"]
    for key, value in metrics.items():
        assert np.isfinite(value), key
    assert int(discrete["state1"].updates) == 1
    assert any_leaf_differs(discrete["state0"].actor, discrete["state1"].actor)
    assert metrics["actor/entropy"] > 0


@pytest.mark.slow
def test_discrete_act_is_one_hot(discrete):
    agent, state = discrete["agent"], discrete["state1"]
    n = N
    obs = jax.random.normal(jax.random.PRNGKey(9), (n, OBS_DIM))
    seen = set()
    for explore in (True, False):
        action, carry = agent.act(state.world_model, state.actor, agent.init_carry(n), obs, jnp.ones(n, bool),
                                  jax.random.PRNGKey(10), explore=explore)
        action = np.asarray(action)
        assert action.shape == (n, 3)
        assert set(np.unique(action).tolist()) <= {0.0, 1.0}
        np.testing.assert_array_equal(action.sum(-1), 1.0)
        np.testing.assert_array_equal(np.asarray(carry.prev_action), action)
        if explore:
            seen |= set(action.argmax(-1).tolist())
    assert len(seen) > 1  # near-uniform initial policy: sampling explores several actions


# ----------------------------------------------------------------------------- determinism

@pytest.mark.slow
def test_same_seed_same_initial_params_and_other_seed_differs(continuous):
    again = DreamerAgent(tiny_config(), OBS_DIM, 2, discrete=False).init_state()
    for a, b in zip(leaves(continuous["state0"]), leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = DreamerAgent(tiny_config(seed=1), OBS_DIM, 2, discrete=False).init_state()
    assert any_leaf_differs(continuous["state0"].world_model, other.world_model)
    assert any_leaf_differs(continuous["state0"].actor, other.actor)


@pytest.mark.slow
def test_train_step_is_deterministic(continuous):
    agent, batch = continuous["agent"], continuous["batch"]
    state, metrics = agent.train_step(agent.init_state(), batch, jax.random.PRNGKey(1))
    for a, b in zip(leaves(continuous["state1"]), leaves(state)):
        np.testing.assert_array_equal(a, b)
    for key, value in continuous["metrics1"].items():
        assert float(metrics[key]) == float(value), key
    # a different key gives a different update (the comparison above can fail)
    other, _ = agent.train_step(agent.init_state(), batch, jax.random.PRNGKey(99))
    assert any_leaf_differs(continuous["state1"].world_model, other.world_model)


@pytest.mark.slow
def test_bfloat16_compute_keeps_float32_state_and_tracks_float32(continuous):
    """compute_dtype=bfloat16 (DreamerV3's default) runs the matmuls in bfloat16 only: the parameters, the
    optimiser state, the recurrent carry and the losses stay float32, and the first update's losses agree
    with float32 compute to bfloat16 precision (same seed, same batch)."""
    agent = DreamerAgent(tiny_config(compute_dtype="bfloat16"), OBS_DIM, 2, discrete=False)
    state, metrics = agent.train_step(agent.init_state(), make_batch(2), jax.random.PRNGKey(1))
    assert {np.asarray(x).dtype for x in jax.tree_util.tree_leaves(state) if np.asarray(x).dtype.kind == "f"} \
        == {np.dtype(np.float32)}
    reference = continuous["metrics1"]
    for name in ("wm/loss", "wm/reward", "critic/loss"):
        assert np.isfinite(metrics[name])
        assert float(metrics[name]) == pytest.approx(float(reference[name]), rel=0.05), name
    carry = agent.init_carry(N)
    actions, carry = agent.act(state.world_model, state.actor, carry, jnp.zeros((N, OBS_DIM)), jnp.ones(N, bool),
                               jax.random.PRNGKey(2))
    assert actions.dtype == jnp.float32 and carry.deter.dtype == jnp.float32
    hidden = agent.world_model(state.world_model).rssm.gru
    assert hidden.dtype == jnp.bfloat16 and hidden.kernel[...].dtype == jnp.float32


def test_compute_dtype_is_validated():
    from mamba_rl.config import ConfigError

    with pytest.raises(ConfigError, match="compute_dtype"):
        tiny_config(compute_dtype="float16")


# ----------------------------------------------------------------------------- programs shared within a process

def test_agents_that_differ_only_in_loop_fields_share_compiled_programs(monkeypatch):
    first = DreamerAgent(tiny_config(seed=0), OBS_DIM, 2, discrete=False)
    later = DreamerAgent(tiny_config(seed=3, steps=777, train_ratio=0.3, eval_tasks=7), OBS_DIM, 2, discrete=False)
    assert later.train_step is first.train_step and later.act is first.act
    for other in (DreamerAgent(tiny_config(seed=3, model_lr=2e-4), OBS_DIM, 2, discrete=False),
                  DreamerAgent(tiny_config(seed=3), OBS_DIM, 3, discrete=False)):
        assert other.train_step is not first.train_step
    # the seed is an argument of the shared programs: the initial values are a fresh agent's of that seed
    monkeypatch.setattr(agent_module, "_PROGRAMS", {})
    fresh = DreamerAgent(tiny_config(seed=3), OBS_DIM, 2, discrete=False)
    assert fresh.train_step is not first.train_step
    assert not any_leaf_differs(later.init_state(), fresh.init_state())
    assert any_leaf_differs(first.init_state(), fresh.init_state())


def test_an_agent_built_with_xla_optimisations_switched_gets_its_own_programs():
    """Jit's cache ignores `jax_disable_most_optimizations`: without it in the key an `optimized` test could run
    programs an unoptimised test compiled for the same config."""
    unoptimised = bool(jax.config.read("jax_disable_most_optimizations"))
    first = DreamerAgent(tiny_config(), OBS_DIM, 2, discrete=False)
    try:
        jax.config.update("jax_disable_most_optimizations", not unoptimised)
        other = DreamerAgent(tiny_config(), OBS_DIM, 2, discrete=False)
    finally:
        jax.config.update("jax_disable_most_optimizations", unoptimised)
    assert other.train_step is not first.train_step
    assert DreamerAgent(tiny_config(), OBS_DIM, 2, discrete=False).train_step is first.train_step


def test_the_agent_reads_no_loop_only_field():
    """A program shared across `LOOP_ONLY_FIELDS` is only right while the agent's code never reads them."""
    reads = set()
    for path in Path(agent_module.__file__).parent.glob("*.py"):
        reads |= set(re.findall(r"\b(?:c|config)\.([a-z_]+)", path.read_text()))
    assert "model_lr" in reads and "imag_starts" in reads  # the pattern sees the reads
    assert reads & LOOP_ONLY_FIELDS == {"seed"}  # the seed only as the initial values' argument
