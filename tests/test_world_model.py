"""Tests for the RSSM and the world-model loss: shapes, resets, free bits, index sampling, padding masks."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mamba_rl.config import make_config
from mamba_rl.dreamer.agent import world_model_kwargs, world_model_loss_kwargs
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.dreamer.world_model import (Batch, WorldModel, gather_time, sample_indices, unusual_reward_steps,
                                          world_model_loss)

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1,
            imag_starts=8, wm_indices=8, batch_size=2, bins=31, head_layers=1)
OBS_DIM, ACTION_DIM = 4, 2
B, T = 2, 10


def tiny_config(**overrides):
    return make_config("mamba", "PRN", {**TINY, **overrides})


@pytest.fixture(scope="module")
def model():
    return WorldModel(OBS_DIM, ACTION_DIM, **world_model_kwargs(tiny_config()), rngs=nnx.Rngs(0))


def make_batch(seed=0, is_first_at=(0,), mask_lengths=None) -> Batch:
    rng = np.random.default_rng(seed)
    is_first = np.zeros((B, T), bool)
    is_first[:, list(is_first_at)] = True
    action = rng.uniform(-1, 1, (B, T, ACTION_DIM)).astype(np.float32)
    action[is_first] = 0.0
    mask = np.ones((B, T), np.float32)
    if mask_lengths is not None:
        for b, n in enumerate(mask_lengths):
            mask[b, n:] = 0.0
    return Batch(obs=jnp.asarray(rng.normal(size=(B, T, OBS_DIM)).astype(np.float32)),
                 action=jnp.asarray(action),
                 reward=jnp.asarray(rng.uniform(0, 1, (B, T)).astype(np.float32)),
                 is_first=jnp.asarray(is_first), is_terminal=jnp.zeros((B, T), bool), mask=jnp.asarray(mask))


@nnx.jit
def _observe(model, batch, key):
    embed = model.encoder(batch.obs)
    return model.rssm.observe(embed, batch.action, batch.is_first, key)


def observe(model, batch, key=0):
    return _observe(model, batch, jax.random.PRNGKey(key))


# ----------------------------------------------------------------------------- RSSM

def test_observe_shapes(model):
    states, log_probs = observe(model, make_batch())
    assert states.deter.shape == (B, T, 32)
    assert states.stoch.shape == (B, T, 4, 4)
    assert log_probs.shape == (B, T, 4, 4)
    np.testing.assert_allclose(np.asarray(states.stoch).sum(-1), 1.0, atol=1e-5)  # one-hot per variable
    np.testing.assert_allclose(np.exp(np.asarray(log_probs)).sum(-1), 1.0, atol=1e-5)


def test_initial_state_shapes(model):
    init = model.rssm.initial_state((3,))
    assert init.deter.shape == (3, 32) and init.stoch.shape == (3, 4, 4)
    np.testing.assert_allclose(np.asarray(init.deter[0]), np.asarray(init.deter[2]))


def test_observe_resets_exactly_at_is_first(model):
    batch = make_batch(seed=1, is_first_at=(0, 5))
    # arbitrary (non-zero) actions at the reset step must be ignored
    batch = batch._replace(action=batch.action.at[:, 5].set(0.9))
    states, log_probs = observe(model, batch, key=1)
    deter = np.asarray(states.deter)
    # at a reset the deterministic state depends only on the initial state and a zeroed previous action
    np.testing.assert_allclose(deter[:, 5], deter[:, 0], atol=1e-6)

    # a fresh sequence that starts at step 5 with the same inputs: same deter and posterior at its step 0
    fresh = Batch(*(x[:, 5:] for x in batch))
    fresh_states, fresh_log_probs = observe(model, fresh, key=2)
    np.testing.assert_allclose(deter[:, 5], np.asarray(fresh_states.deter[:, 0]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(log_probs[:, 5]), np.asarray(fresh_log_probs[:, 0]), atol=1e-5)

    # ... and ONLY there: every other step has moved away from the initial deterministic state
    for t in [1, 2, 3, 4, 6, 7, 8, 9]:
        assert np.abs(deter[:, t] - deter[:, 0]).max() > 1e-4, t


def test_sub_episode_boundary_does_not_reset(model):
    with_reset = make_batch(seed=1, is_first_at=(0, 5))
    no_reset = with_reset._replace(is_first=with_reset.is_first.at[:, 5].set(False))
    deter_reset = np.asarray(observe(model, with_reset, key=1)[0].deter)
    deter_carry = np.asarray(observe(model, no_reset, key=1)[0].deter)
    # identical before the boundary (same inputs, same noise) ...
    np.testing.assert_allclose(deter_carry[:, :5], deter_reset[:, :5], atol=1e-6)
    # ... but without is_first the state carries on rather than returning to the initial state
    assert np.abs(deter_carry[:, 5] - deter_reset[:, 5]).max() > 1e-4
    assert np.abs(deter_carry[:, 5] - deter_carry[:, 0]).max() > 1e-4


def test_reset_everywhere_gives_initial_deter_everywhere(model):
    batch = make_batch(seed=2, is_first_at=tuple(range(T)))
    deter = np.asarray(observe(model, batch)[0].deter)
    np.testing.assert_allclose(deter, np.broadcast_to(deter[:, :1], deter.shape), atol=1e-6)


def test_obs_step_reset_matches_observe(model):
    """The acting path (obs_step) resets like observe: with is_first the carry passed in is irrelevant."""
    batch = make_batch(seed=3)
    states, log_probs = observe(model, batch)
    embed = model.encoder(batch.obs[:, 0])
    junk = LatentState(jax.random.normal(jax.random.PRNGKey(9), (B, 32)),
                       jax.nn.one_hot(jnp.ones((B, 4), jnp.int32), 4))
    step = nnx.jit(lambda m, *a: m.rssm.obs_step(*a))
    stepped = step(model, junk, jnp.ones((B, ACTION_DIM)), embed, jnp.ones(B, bool), jax.random.PRNGKey(4))
    np.testing.assert_allclose(np.asarray(stepped.deter), np.asarray(states.deter[:, 0]), atol=1e-6)
    kept = step(model, junk, jnp.ones((B, ACTION_DIM)), embed, jnp.zeros(B, bool), jax.random.PRNGKey(4))
    assert np.abs(np.asarray(kept.deter) - np.asarray(states.deter[:, 0])).max() > 1e-4


# ----------------------------------------------------------------------------- sample_indices / gather

def test_sample_indices_stay_within_valid_steps():
    mask = np.zeros((3, 12), np.float32)
    lengths = [3, 12, 1]
    for b, n in enumerate(lengths):
        mask[b, :n] = 1.0
    index = np.asarray(sample_indices(jax.random.PRNGKey(0), jnp.asarray(mask), 400))
    assert index.shape == (3, 400)
    for b, n in enumerate(lengths):
        assert index[b].min() >= 0 and index[b].max() < n
        assert set(index[b].tolist()) == set(range(n))  # uniform over all valid steps: every one drawn


def test_sample_indices_zero_count_returns_all_indices():
    mask = jnp.asarray(np.tril(np.ones((4, 7), np.float32))[:, ::-1].copy())
    index = np.asarray(sample_indices(jax.random.PRNGKey(0), mask, 0))
    np.testing.assert_array_equal(index, np.broadcast_to(np.arange(7), (4, 7)))


def test_unusual_reward_steps_are_those_off_the_median():
    reward = np.zeros((3, 8), np.float32)
    reward[0, [2, 5]] = 0.9  # PRN: goal steps among zeros
    reward[1] = -0.1  # Rooms: step costs, one goal
    reward[1, 6] = 1.0
    mask = np.ones((3, 8), np.float32)
    mask[2, 4:] = 0.0
    reward[2, 6] = 5.0  # a reward in the padding does not count
    special = np.asarray(unusual_reward_steps(jnp.asarray(reward), jnp.asarray(mask)))
    assert [np.flatnonzero(row).tolist() for row in special] == [[2, 5], [6], []]


def test_reward_indices_take_their_share_at_unusual_steps_and_fall_back_to_uniform():
    special = np.zeros((2, 300), bool)
    special[0, [10, 200]] = True  # sequence 1 has none
    mask = np.ones((2, 300), np.float32)
    index = np.asarray(sample_indices(jax.random.PRNGKey(1), jnp.asarray(mask), 64, jnp.asarray(special), 0.25))
    assert index.shape == (2, 64)
    assert set(index[0, :16].tolist()) == {10, 200}  # round(0.25 * 64) = 16 at the rewarded steps
    assert np.isin(index[0, 16:], [10, 200]).mean() < 0.2  # the rest uniform
    assert len(set(index[1].tolist())) > 40  # no special step: all uniform
    plain = np.asarray(sample_indices(jax.random.PRNGKey(1), jnp.asarray(mask), 64, jnp.asarray(special), 0.0))
    assert np.isin(plain[0], [10, 200]).mean() < 0.2


def test_gather_time():
    x = jnp.arange(2 * 5 * 3).reshape(2, 5, 3)
    index = jnp.array([[4, 0], [2, 2]])
    out = np.asarray(gather_time(x, index))
    np.testing.assert_array_equal(out, np.stack([np.asarray(x)[0, [4, 0]], np.asarray(x)[1, [2, 2]]]))


# ----------------------------------------------------------------------------- loss

@functools.lru_cache(maxsize=None)
def _jitted_loss(model, wm_indices: int, with_grad: bool):
    """One compiled loss per (model, wm_indices); the KL settings are traced so that they do not recompile."""
    graph, _ = nnx.split(model)
    base = world_model_loss_kwargs(tiny_config(wm_indices=wm_indices))

    def f(params, batch, key, free_bits, dyn_scale, rep_scale):
        kwargs = {**base, "free_bits": free_bits, "dyn_scale": dyn_scale, "rep_scale": rep_scale}
        loss, (_, metrics) = world_model_loss(nnx.merge(graph, params), batch, key, **kwargs)
        return loss, metrics

    return jax.jit(jax.grad(lambda *a: f(*a)[0]) if with_grad else f)


def _kl_args(free_bits=1.0, dyn_scale=0.5, rep_scale=0.1):
    return jnp.float32(free_bits), jnp.float32(dyn_scale), jnp.float32(rep_scale)


def loss_and_metrics(model, batch, key=0, wm_indices=8, **kl):
    loss, metrics = _jitted_loss(model, wm_indices, False)(nnx.state(model), batch, jax.random.PRNGKey(key),
                                                           *_kl_args(**kl))
    return float(loss), {k: float(v) for k, v in metrics.items()}


def loss_grads(model, batch, key=0, wm_indices=8, **kl):
    grads = _jitted_loss(model, wm_indices, True)(nnx.state(model), batch, jax.random.PRNGKey(key), *_kl_args(**kl))
    return nnx.to_pure_dict(grads)


def test_world_model_loss_is_finite_and_sums_its_terms(model):
    loss, m = loss_and_metrics(model, make_batch(), free_bits=0.0)
    assert np.isfinite(loss)
    expected = m["wm/decoder"] + m["wm/reward"] + m["wm/cont"] + 0.5 * m["wm/dyn_kl"] + 0.1 * m["wm/rep_kl"]
    expected += m["wm/multi_decoder"] + m["wm/multi_reward"] + m["wm/multi_cont"]
    assert m["wm/multi_decoder"] > 0
    assert loss == pytest.approx(expected, rel=1e-5)


def test_free_bits_clip_kl_terms_to_a_constant(model):
    batch = make_batch(seed=4)
    big = 100.0  # above any KL of 4 variables x 4 classes with 1% unimix
    loss_free, m_free = loss_and_metrics(model, batch, free_bits=big)
    loss_raw, m_raw = loss_and_metrics(model, batch, free_bits=0.0)
    assert m_free["wm/dyn_kl"] < big and m_free["wm/rep_kl"] < big
    # everything else is identical (same key): the KL terms contribute exactly dyn*fb + rep*fb
    rest = loss_raw - 0.5 * m_raw["wm/dyn_kl"] - 0.1 * m_raw["wm/rep_kl"]
    assert loss_free == pytest.approx(rest + 0.5 * big + 0.1 * big, rel=1e-6)
    # other scales: the constant follows dyn_scale and rep_scale
    loss_scaled, _ = loss_and_metrics(model, batch, free_bits=big, dyn_scale=0.3, rep_scale=0.2)
    assert loss_scaled == pytest.approx(rest + 0.3 * big + 0.2 * big, rel=1e-6)


@pytest.mark.slow
def test_free_bits_clipped_kl_has_no_gradient(model):
    batch = make_batch(seed=5)
    clipped = loss_grads(model, batch, free_bits=100.0)
    without_kl = loss_grads(model, batch, free_bits=100.0, dyn_scale=0.0, rep_scale=0.0)
    unclipped = loss_grads(model, batch, free_bits=0.0)
    flat = lambda g: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g)])  # noqa: E731
    np.testing.assert_allclose(flat(clipped), flat(without_kl), atol=1e-6)
    # the prior and posterior heads get exactly the gradient they get with no KL loss at all
    for name in ("prior_out", "prior_hidden", "post_out", "post_in"):
        np.testing.assert_allclose(flat(clipped["rssm"][name]), flat(without_kl["rssm"][name]), atol=1e-7)
    # and without the clip the KL does push gradients into both (the comparisons above can fail)
    assert np.abs(flat(unclipped) - flat(without_kl)).max() > 1e-5
    for name in ("prior_out", "post_out"):
        assert np.abs(flat(unclipped["rssm"][name]) - flat(without_kl["rssm"][name])).max() > 1e-6, name


def test_free_bits_are_applied_per_step_before_the_mean(model):
    """max(kl_bt, fb) then mean: at fb = mean KL the clip still adds loss (it would add none after the mean)."""
    batch = make_batch(seed=6)
    loss_raw, m_raw = loss_and_metrics(model, batch, free_bits=0.0, wm_indices=0)
    fb = m_raw["wm/dyn_kl"]
    loss_at_mean, _ = loss_and_metrics(model, batch, free_bits=fb, wm_indices=0)
    assert loss_at_mean - loss_raw > 1e-4
    assert loss_at_mean - loss_raw <= 0.6 * fb + 1e-5


def test_padding_does_not_change_the_loss(model):
    batch = make_batch(seed=7, mask_lengths=(6, 10))
    rng = np.random.default_rng(99)
    pad = ~np.asarray(batch.mask, bool)  # [B, T]

    def scramble(x, scale=50.0):
        x = np.array(x)
        noise = rng.normal(scale=scale, size=x.shape).astype(x.dtype) if x.dtype != bool else rng.random(x.shape) < .5
        x[pad] = noise[pad]
        return jnp.asarray(x)

    changed = batch._replace(obs=scramble(batch.obs), action=scramble(batch.action, 1.0),
                             reward=scramble(batch.reward), is_terminal=scramble(batch.is_terminal),
                             is_first=scramble(batch.is_first))
    for wm_indices in (8, 0):
        loss_a, m_a = loss_and_metrics(model, batch, key=3, wm_indices=wm_indices)
        loss_b, m_b = loss_and_metrics(model, changed, key=3, wm_indices=wm_indices)
        assert loss_b == pytest.approx(loss_a, rel=1e-6, abs=1e-6)
        for k in m_a:
            assert m_b[k] == pytest.approx(m_a[k], rel=1e-5, abs=1e-6), k
    # changing a VALID step does change the loss (the comparison above can fail)
    valid_changed = batch._replace(obs=batch.obs.at[0, 2].add(5.0))
    assert loss_and_metrics(model, valid_changed, key=3, wm_indices=0)[0] != pytest.approx(
        loss_and_metrics(model, batch, key=3, wm_indices=0)[0], rel=1e-6)


@pytest.mark.slow
def test_reward_indices_put_the_prediction_losses_at_the_rewarded_step(model):
    """wm_reward_indices=1: every loss index is the one rewarded step, so the decoder loss is that step's."""
    batch = make_batch(seed=6)._replace(reward=jnp.zeros((B, T)).at[:, 5].set(0.9))
    config = tiny_config(wm_reward_indices=1.0, reconstruction_window=0)
    _, (states, metrics) = world_model_loss(model, batch, jax.random.PRNGKey(0), **world_model_loss_kwargs(config))
    per_step = model.decoder.loss(features(states), batch.obs)  # [B, T]: the same posterior sample
    np.testing.assert_allclose(float(metrics["wm/decoder"]), float(per_step[:, 5].mean()), rtol=1e-5)
    _, (_, uniform) = world_model_loss(model, batch, jax.random.PRNGKey(0),
                                       **world_model_loss_kwargs(tiny_config(reconstruction_window=0)))
    assert abs(float(uniform["wm/decoder"]) - float(per_step[:, 5].mean())) > 1e-3


@pytest.mark.slow
def test_reward_head_on_deter_ignores_the_stochastic_part():
    """reward_head_input='deter': the reward is predicted from what the prior knows, never from the posterior's
    stoch (which, with the reward in the observation, holds the reward itself)."""
    feat_dim = 4 * 4 + 32
    feat = jax.random.normal(jax.random.PRNGKey(0), (3, feat_dim))
    other_stoch = feat.at[:, :16].set(jax.random.normal(jax.random.PRNGKey(1), (3, 16)))
    other_deter = feat.at[:, 16:].set(jax.random.normal(jax.random.PRNGKey(2), (3, 32)))
    for source, stoch_matters in (("deter", False), ("features", True)):
        config = tiny_config(reward_head_input=source)
        wm = WorldModel(OBS_DIM, ACTION_DIM, **world_model_kwargs(config), rngs=nnx.Rngs(0))
        out = wm.reward_head.out  # zero-initialised: give it weights so that the logits depend on the input
        out.kernel.value = jax.random.normal(jax.random.PRNGKey(3), out.kernel.value.shape)
        base = wm.reward_logits(feat)
        assert not np.allclose(wm.reward_logits(other_deter), base)
        assert np.allclose(wm.reward_logits(other_stoch), base) != stoch_matters, source
        _, (_, metrics) = world_model_loss(wm, make_batch(seed=7), jax.random.PRNGKey(0),
                                           **world_model_loss_kwargs(config))
        assert np.isfinite(float(metrics["wm/reward"]))
