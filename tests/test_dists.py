"""Tests for mamba_rl.dreamer.dists: symlog, two-hot, unimix, straight-through categoricals, bounded normals."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamba_rl.dreamer.dists import (bounded_normal_params, categorical_entropy, categorical_kl, normal_entropy,
                                    normal_log_prob, straight_through_gumbel, straight_through_sample, symexp,
                                    symlog, twohot_bins, twohot_encode, twohot_loss, twohot_mean, unimix_logits)

BINS = twohot_bins(255)


# ----------------------------------------------------------------------------- symlog / symexp

@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False, width=32))
def test_symexp_inverts_symlog(x):
    x32 = np.float32(x)
    back = float(symexp(symlog(jnp.float32(x32))))
    assert back == pytest.approx(float(x32), rel=1e-4, abs=1e-5)


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-12.0, max_value=12.0, allow_nan=False, allow_infinity=False, width=32))
def test_symlog_inverts_symexp(x):
    back = float(symlog(symexp(jnp.float32(x))))
    assert back == pytest.approx(float(np.float32(x)), rel=1e-5, abs=1e-5)


def test_symlog_values():
    x = jnp.array([-math.e + 1.0, -1.0, 0.0, 1.0, math.e - 1.0, 99.0])
    expected = np.array([-1.0, -math.log(2.0), 0.0, math.log(2.0), 1.0, math.log(100.0)])
    np.testing.assert_allclose(np.asarray(symlog(x)), expected, rtol=1e-6, atol=1e-6)
    # odd and monotone
    grid = jnp.linspace(-50.0, 50.0, 1001)
    np.testing.assert_allclose(np.asarray(symlog(-grid)), -np.asarray(symlog(grid)), atol=1e-6)
    assert np.all(np.diff(np.asarray(symlog(grid))) > 0)


# ----------------------------------------------------------------------------- two-hot

TWOHOT_TARGETS = np.concatenate([
    np.array([0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 3.7, -3.7, 100.0, -250.0, 12345.0, -54321.0], np.float32),
    np.random.default_rng(0).uniform(-1000.0, 1000.0, 64).astype(np.float32),
    # exactly on bin centres (x == bins[i] hits the searchsorted edge case)
    np.asarray(symexp(BINS[::17]), np.float32),
])


def test_twohot_bins_layout():
    bins = np.asarray(BINS)
    assert bins.shape == (255,)
    assert bins[0] == pytest.approx(-20.0) and bins[-1] == pytest.approx(20.0)
    assert bins[127] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(np.diff(bins), 40.0 / 254, rtol=1e-4)


def test_twohot_encode_weights_sum_to_one_and_are_adjacent():
    weights = np.asarray(twohot_encode(jnp.asarray(TWOHOT_TARGETS), BINS))
    assert weights.shape == (len(TWOHOT_TARGETS), 255)
    assert np.all(weights >= 0.0)
    np.testing.assert_allclose(weights.sum(-1), 1.0, atol=1e-5)
    for row in weights:
        nonzero = np.flatnonzero(row > 1e-7)
        assert 1 <= len(nonzero) <= 2
        if len(nonzero) == 2:
            assert nonzero[1] - nonzero[0] == 1


def test_twohot_encode_round_trip():
    y = jnp.asarray(TWOHOT_TARGETS)
    weights = twohot_encode(y, BINS)
    decoded = np.asarray(symexp(jnp.sum(weights * BINS, -1)))
    np.testing.assert_allclose(decoded, TWOHOT_TARGETS, rtol=1e-4, atol=1e-4)


def test_twohot_encode_zero_is_centre_bin():
    weights = np.asarray(twohot_encode(jnp.array(0.0), BINS))
    assert weights[127] == pytest.approx(1.0, abs=1e-6)


def test_twohot_encode_clips_out_of_range_targets():
    big = np.float32(np.exp(25.0))  # symlog ~ 25 > 20
    weights = np.asarray(twohot_encode(jnp.array([big, -big]), BINS))
    np.testing.assert_allclose(weights.sum(-1), 1.0, atol=1e-6)
    assert weights[0, -1] == pytest.approx(1.0, abs=1e-6)
    assert weights[1, 0] == pytest.approx(1.0, abs=1e-6)


def test_twohot_encode_interpolates_linearly_between_bins():
    bins = twohot_bins(3, -1.0, 1.0)  # [-1, 0, 1]
    y = symexp(jnp.float32(0.25))
    np.testing.assert_allclose(np.asarray(twohot_encode(y, bins)), [0.0, 0.75, 0.25], atol=1e-6)
    y = symexp(jnp.float32(-0.6))
    np.testing.assert_allclose(np.asarray(twohot_encode(y, bins)), [0.6, 0.4, 0.0], atol=1e-6)


def test_twohot_loss_matches_hand_cross_entropy():
    bins = twohot_bins(3, -1.0, 1.0)
    logits = jnp.array([0.1, 0.2, 0.3])
    target = symexp(jnp.float32(0.25))  # two-hot [0, 0.75, 0.25]
    log_z = math.log(math.exp(0.1) + math.exp(0.2) + math.exp(0.3))
    expected = -(0.75 * (0.2 - log_z) + 0.25 * (0.3 - log_z))
    assert float(twohot_loss(logits, target, bins)) == pytest.approx(expected, rel=1e-5)


def test_twohot_loss_batched_shape_and_no_gradient_to_target():
    logits = jax.random.normal(jax.random.PRNGKey(0), (4, 3, 255))
    target = jnp.linspace(-5.0, 5.0, 12).reshape(4, 3)
    loss = twohot_loss(logits, target, BINS)
    assert loss.shape == (4, 3)
    grad = jax.grad(lambda t: jnp.sum(twohot_loss(logits, t, BINS)))(target)
    np.testing.assert_array_equal(np.asarray(grad), 0.0)


@pytest.mark.parametrize("target", [0.0, 3.7, -42.0, 800.0])
def test_twohot_loss_is_minimised_at_the_target(target):
    loss_fn = lambda logits: twohot_loss(logits, jnp.float32(target), BINS)  # noqa: E731
    grad_fn = jax.grad(loss_fn)

    @jax.jit
    def descend(logits):
        return jax.lax.fori_loop(0, 3000, lambda _, l: l - 2.0 * grad_fn(l), logits)

    start = jnp.zeros(255)
    logits = descend(start)
    assert float(loss_fn(logits)) < float(loss_fn(start))
    # the loss at the optimum is the entropy of the two-hot target; the mean decodes to the target
    weights = twohot_encode(jnp.float32(target), BINS)
    optimum = -float(jnp.sum(jnp.where(weights > 0, weights * jnp.log(jnp.maximum(weights, 1e-30)), 0.0)))
    assert float(loss_fn(logits)) == pytest.approx(optimum, abs=0.05)
    assert float(twohot_mean(logits, BINS)) == pytest.approx(target, rel=0.02, abs=0.02)


def test_twohot_mean_decodes_probabilities_through_symexp():
    bins = twohot_bins(3, -1.0, 1.0)
    logits = jnp.log(jnp.array([0.2, 0.3, 0.5]))
    expected = math.copysign(math.expm1(abs(0.3)), 0.3)  # 0.2*-1 + 0.5*1 = 0.3 in symlog space
    assert float(twohot_mean(logits, bins)) == pytest.approx(expected, rel=1e-5)
    # zero logits over symmetric bins decode to 0
    assert float(twohot_mean(jnp.zeros(255), BINS)) == pytest.approx(0.0, abs=1e-4)


# ----------------------------------------------------------------------------- unimix / categoricals

@pytest.mark.parametrize("unimix", [0.01, 0.3])
def test_unimix_mixes_with_uniform_exactly(unimix):
    logits = jax.random.normal(jax.random.PRNGKey(1), (5, 7)) * 4.0
    probs = np.exp(np.asarray(unimix_logits(logits, unimix), np.float64))
    soft = np.asarray(jax.nn.softmax(logits, -1), np.float64)
    np.testing.assert_allclose(probs, (1 - unimix) * soft + unimix / 7, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
    assert probs.min() >= unimix / 7 * (1 - 1e-5)


def test_unimix_zero_is_log_softmax():
    logits = jnp.array([[1.0, -2.0, 30.0]])
    np.testing.assert_allclose(np.asarray(unimix_logits(logits, 0.0)), np.asarray(jax.nn.log_softmax(logits)),
                               atol=1e-6)


def test_straight_through_gumbel_value_is_one_hot_of_argmax():
    log_probs = unimix_logits(jax.random.normal(jax.random.PRNGKey(2), (6, 4, 5)), 0.01)
    gumbel = jax.random.gumbel(jax.random.PRNGKey(3), log_probs.shape)
    sample = np.asarray(straight_through_gumbel(log_probs, gumbel))
    index = np.asarray(jnp.argmax(log_probs + gumbel, -1))
    np.testing.assert_allclose(sample, np.eye(5)[index], atol=1e-6)


def test_straight_through_gradient_is_that_of_the_probabilities():
    log_probs = unimix_logits(jax.random.normal(jax.random.PRNGKey(4), (3, 5)), 0.01)
    weights = jax.random.normal(jax.random.PRNGKey(5), (3, 5))
    key = jax.random.PRNGKey(6)
    g_st = jax.grad(lambda lp: jnp.sum(weights * straight_through_sample(key, lp)))(log_probs)
    g_probs = jax.grad(lambda lp: jnp.sum(weights * jnp.exp(lp)))(log_probs)
    np.testing.assert_allclose(np.asarray(g_st), np.asarray(g_probs), rtol=1e-5, atol=1e-6)
    assert np.abs(np.asarray(g_st)).max() > 1e-3  # not a zero gradient


def test_straight_through_sample_frequencies_follow_the_probabilities():
    probs = jnp.array([0.1, 0.6, 0.3])
    log_probs = jnp.broadcast_to(jnp.log(probs), (20000, 3))
    sample = np.asarray(straight_through_sample(jax.random.PRNGKey(7), log_probs))
    np.testing.assert_allclose(sample.sum(-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(sample.mean(0), np.asarray(probs), atol=0.015)


def test_categorical_kl_and_entropy():
    p = jnp.log(jnp.array([0.5, 0.25, 0.25]))
    q = jnp.log(jnp.array([0.25, 0.25, 0.5]))
    expected = 0.5 * math.log(2.0) + 0.25 * math.log(0.5)
    assert float(categorical_kl(p, q)) == pytest.approx(expected, rel=1e-5)
    assert float(categorical_kl(p, p)) == pytest.approx(0.0, abs=1e-7)
    assert float(categorical_entropy(p)) == pytest.approx(1.5 * math.log(2.0), rel=1e-5)


# ----------------------------------------------------------------------------- normals

def test_bounded_normal_params_are_in_range():
    raw = jax.random.normal(jax.random.PRNGKey(8), (1000, 6)) * 30.0
    raw = raw.at[0].set(jnp.array([1e4, -1e4, 0.0, 1e4, -1e4, 0.0]))
    mean, std = bounded_normal_params(raw, 0.1, 1.0)
    mean, std = np.asarray(mean), np.asarray(std)
    assert mean.shape == std.shape == (1000, 3)
    assert np.all(mean >= -1.0) and np.all(mean <= 1.0)
    assert np.all(std >= 0.1 - 1e-7) and np.all(std <= 1.0 + 1e-7)
    assert mean.min() < -0.99 and mean.max() > 0.99  # the whole range is reachable
    assert std.min() < 0.11 and std.max() > 0.99


def test_bounded_normal_params_values():
    raw = jnp.array([[0.5, -0.3, 0.0, 1.0]])  # means (0.5, -0.3); std logits (0, 1)
    mean, std = bounded_normal_params(raw, 0.2, 0.7)
    np.testing.assert_allclose(np.asarray(mean), np.tanh([[0.5, -0.3]]), rtol=1e-6)
    sigmoid = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    np.testing.assert_allclose(np.asarray(std), 0.5 * sigmoid(np.array([[2.0, 3.0]])) + 0.2, rtol=1e-6)


def test_normal_entropy_closed_form():
    std = jnp.array([[0.1, 0.5, 2.0], [1.0, 1.0, 1.0]])
    expected = np.sum(0.5 * np.log(2 * np.pi * np.e * np.asarray(std, np.float64) ** 2), -1)
    np.testing.assert_allclose(np.asarray(normal_entropy(std)), expected, rtol=1e-5)


def test_normal_log_prob_and_entropy_agree_by_monte_carlo():
    mean = jnp.array([0.3, -0.2])
    std = jnp.array([0.4, 1.5])
    x = mean + std * jax.random.normal(jax.random.PRNGKey(9), (50000, 2))
    hand = np.sum(-0.5 * ((np.asarray(x[:3]) - np.asarray(mean)) / np.asarray(std)) ** 2
                  - np.log(np.asarray(std)) - 0.5 * np.log(2 * np.pi), -1)
    np.testing.assert_allclose(np.asarray(normal_log_prob(x[:3], mean, std)), hand, rtol=1e-5)
    mc_entropy = -float(jnp.mean(normal_log_prob(x, mean, std)))
    assert mc_entropy == pytest.approx(float(normal_entropy(std)), abs=0.02)
