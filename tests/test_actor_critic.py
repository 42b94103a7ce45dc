"""Tests for mamba_rl.dreamer.actor_critic: lambda-returns, return normalisation, imagination weights."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mamba_rl.config import make_config
from mamba_rl.dreamer.actor_critic import Actor, ReturnNorm, imagine, lambda_returns, update_return_norm
from mamba_rl.dreamer.agent import actor_kwargs, world_model_kwargs
from mamba_rl.dreamer.dists import twohot_bins
from mamba_rl.dreamer.rssm import LatentState
from mamba_rl.dreamer.world_model import WorldModel

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1,
            imag_starts=8, wm_indices=8, batch_size=2, bins=31, head_layers=1)

# A 3-step example, time-major [H=3, N=1]; value has H+1 entries.
REWARD = [1.0, 2.0, 3.0]
DISCOUNT = [0.9, 0.8, 0.5]
VALUE = [10.0, 20.0, 30.0, 40.0]


def returns_of(lam, reward=REWARD, discount=DISCOUNT, value=VALUE):
    col = lambda x: jnp.asarray(x, jnp.float32)[:, None]  # noqa: E731
    return np.asarray(lambda_returns(col(reward), col(discount), col(value), lam))[:, 0]


def test_lambda_returns_hand_computed():
    # lambda = 0.5:
    #   R_3 = v_3 = 40
    #   R_2 = 3 + 0.5 * (0.5 * 40 + 0.5 * 40)   = 23
    #   R_1 = 2 + 0.8 * (0.5 * 30 + 0.5 * 23)   = 2 + 0.8 * 26.5 = 23.2
    #   R_0 = 1 + 0.9 * (0.5 * 20 + 0.5 * 23.2) = 1 + 0.9 * 21.6 = 20.44
    np.testing.assert_allclose(returns_of(0.5), [20.44, 23.2, 23.0], rtol=1e-6)


def test_lambda_one_is_discounted_monte_carlo_plus_bootstrap():
    # R_2 = 3 + 0.5 * 40 = 23; R_1 = 2 + 0.8 * 23 = 20.4; R_0 = 1 + 0.9 * 20.4 = 19.36
    np.testing.assert_allclose(returns_of(1.0), [19.36, 20.4, 23.0], rtol=1e-6)
    # the intermediate values do not matter at lambda = 1
    np.testing.assert_allclose(returns_of(1.0, value=[-7.0, 123.0, -55.0, 40.0]), [19.36, 20.4, 23.0], rtol=1e-6)


def test_lambda_zero_is_one_step_td():
    # R_t = r_t + d_t v_{t+1}
    np.testing.assert_allclose(returns_of(0.0), [1 + 0.9 * 20, 2 + 0.8 * 30, 3 + 0.5 * 40], rtol=1e-6)


def test_lambda_returns_columns_are_independent_and_shaped():
    rng = np.random.default_rng(0)
    h, n = 5, 4
    reward = rng.normal(size=(h, n)).astype(np.float32)
    discount = rng.uniform(0.5, 1.0, (h, n)).astype(np.float32)
    value = rng.normal(size=(h + 1, n)).astype(np.float32)
    out = np.asarray(lambda_returns(jnp.asarray(reward), jnp.asarray(discount), jnp.asarray(value), 0.95))
    assert out.shape == (h, n)
    # reference recursion written out in numpy
    expected = np.zeros((h, n))
    nxt = value[-1]
    for t in reversed(range(h)):
        nxt = reward[t] + discount[t] * (0.05 * value[t + 1] + 0.95 * nxt)
        expected[t] = nxt
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)


def test_lambda_returns_zero_discount_cuts_the_future():
    np.testing.assert_allclose(returns_of(0.7, discount=[0.9, 0.0, 0.5]),
                               [1 + 0.9 * (0.3 * 20 + 0.7 * 2.0), 2.0, 3 + 0.5 * 40], rtol=1e-6)


# ----------------------------------------------------------------------------- return normalisation

def test_return_norm_single_update_is_an_ema_of_the_percentiles():
    returns = jnp.arange(101.0)  # P5 = 5, P95 = 95 exactly
    norm, scale = update_return_norm(ReturnNorm(jnp.float32(1.0), jnp.float32(2.0)), returns, 0.99)
    assert float(norm.low) == pytest.approx(0.99 * 1.0 + 0.01 * 5.0, rel=1e-6)
    assert float(norm.high) == pytest.approx(0.99 * 2.0 + 0.01 * 95.0, rel=1e-6)
    assert float(scale) == pytest.approx(2.93 - 1.04, rel=1e-5)  # spread above 1: used as is
    norm, scale = update_return_norm(ReturnNorm(jnp.float32(0.0), jnp.float32(0.0)), returns, 0.99)
    assert float(norm.high) - float(norm.low) == pytest.approx(0.9, rel=1e-5)
    assert float(scale) == 1.0  # spread 0.95 - 0.05 = 0.9 < 1: floored at 1


def test_return_norm_scale_converges_to_percentile_spread():
    update = jax.jit(lambda n, r: update_return_norm(n, r, 0.99))
    returns = jnp.arange(101.0) * 2.0 - 30.0  # P5 = -20, P95 = 160
    norm = ReturnNorm(jnp.float32(0.0), jnp.float32(0.0))
    scales = []
    for _ in range(1000):
        norm, scale = update(norm, returns)
        scales.append(float(scale))
    assert float(norm.low) == pytest.approx(-20.0 * (1 - 0.99 ** 1000), rel=1e-3)
    assert float(norm.high) == pytest.approx(160.0 * (1 - 0.99 ** 1000), rel=1e-3)
    assert scales[-1] == pytest.approx(180.0, rel=1e-3)
    # after 10 updates: the EMA has only moved 1 - 0.99^10 of the way
    assert scales[9] == pytest.approx(180.0 * (1 - 0.99 ** 10), rel=1e-3)
    assert np.all(np.diff(scales) >= -1e-4)


def test_return_norm_small_returns_keep_scale_one():
    update = jax.jit(lambda n, r: update_return_norm(n, r, 0.99))
    returns = jax.random.uniform(jax.random.PRNGKey(0), (512,)) * 0.5
    norm = ReturnNorm(jnp.float32(0.0), jnp.float32(0.0))
    for _ in range(300):
        norm, scale = update(norm, returns)
        assert float(scale) == 1.0
    assert 0.0 < float(norm.high) - float(norm.low) < 0.5


# ----------------------------------------------------------------------------- imagination weights

@pytest.fixture(scope="module")
def imagined():
    config = make_config("mamba", "PRN", TINY)
    rngs = nnx.Rngs(0)
    world_model = WorldModel(4, 2, **world_model_kwargs(config), rngs=rngs)
    feat_dim = config.stoch * config.classes + config.deter
    actor = Actor(feat_dim, 2, False, **actor_kwargs(config), rngs=rngs)
    n, horizon, discount = 6, 5, 0.9
    start = LatentState(jax.random.normal(jax.random.PRNGKey(1), (n, config.deter)),
                        jax.nn.one_hot(jax.random.randint(jax.random.PRNGKey(2), (n, config.stoch), 0, 4), 4))
    start_cont = jnp.array([1.0, 1.0, 0.0, 1.0, 0.0, 1.0])

    @nnx.jit
    def run(world_model, actor, start, start_cont, key):
        return imagine(world_model, actor, start, start_cont, key, horizon=horizon, discount=discount,
                       bin_values=twohot_bins(config.bins))

    traj = run(world_model, actor, start, start_cont, jax.random.PRNGKey(3))
    cont = nnx.jit(lambda wm, f: jax.nn.sigmoid(wm.cont_head(f)[..., 0]))(world_model, traj.feat)
    return traj, np.asarray(cont), np.asarray(start_cont), horizon, discount, n, config


def test_imagine_shapes(imagined):
    traj, _, _, horizon, _, n, config = imagined
    feat_dim = config.stoch * config.classes + config.deter
    assert traj.feat.shape == (horizon + 1, n, feat_dim)
    for x in (traj.reward, traj.discount, traj.weight, traj.entropy, traj.log_prob):
        assert x.shape == (horizon, n)


def test_imagine_discount_is_gamma_times_continue(imagined):
    traj, cont, _, _, discount, _, _ = imagined
    np.testing.assert_allclose(np.asarray(traj.discount), discount * cont[1:], rtol=1e-5)


def test_imagination_weights_are_cumulative_discounts_of_valid_states(imagined):
    traj, cont, start_cont, horizon, discount, n, _ = imagined
    weight = np.asarray(traj.weight)
    # weight_t = prod_{j<=t} c_j * gamma^t: c_0 the start's true continue flag, c_j (j >= 1) the model's
    c = np.concatenate([start_cont[None], cont[1:horizon]], 0)  # [H, N]
    expected = np.cumprod(discount * c, 0) / discount
    np.testing.assert_allclose(weight, expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(weight[0], start_cont)
    # a terminal start gets no weight at all
    np.testing.assert_array_equal(weight[:, start_cont == 0.0], 0.0)
    assert np.all(weight[:, start_cont == 1.0] > 0) and np.all(np.diff(weight, axis=0) <= 1e-7)
