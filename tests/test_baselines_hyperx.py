"""HyperX: the RND novelty bonus, the VAE-error bonus, the anneal (trained end to end: test_baseline_runs.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from mamba_rl.baselines import HyperX, HyperXConfig
from mamba_rl.baselines.belief import BeliefConfig, BeliefModel, Transitions
from mamba_rl.baselines.hyperx import beliefs_after, bonus_weight, decoder_error, init_rnd, rnd_update
from mamba_rl.envs.families.prn.env import PointRobotNavigation

SMALL_RND = dict(rnd_units=(32, 32), rnd_output_dim=16, rnd_embedding=8)


def test_rnd_target_is_scaled_and_both_networks_see_state_and_belief():
    config = HyperXConfig(**SMALL_RND)
    _, scaled = init_rnd(3, 4, config, jax.random.PRNGKey(1))
    _, unscaled = init_rnd(3, 4, config.replace(rnd_target_scale=1.0), jax.random.PRNGKey(1))
    for a, b in zip(jax.tree_util.tree_leaves(scaled["target"]), jax.tree_util.tree_leaves(unscaled["target"])):
        np.testing.assert_allclose(a, 10.0 * b, rtol=1e-6)
    bound = 1.0 / np.sqrt(32)  # PyTorch's linear init: kernel and bias uniform in +- 1 / sqrt(fan in)
    hidden = unscaled["predictor"]["hidden"][1]
    assert 0 < np.abs(hidden["bias"]).max() <= bound and np.abs(hidden["kernel"]).max() <= bound
    assert set(scaled["target"]) == {"state_embed", "belief_embed", "body"}


def test_rnd_bonus_falls_on_the_hyper_states_it_is_trained_on_and_stays_high_on_unseen_ones():
    config = HyperXConfig(**SMALL_RND, rnd_lr=1e-2)  # the original's x10 target; a faster predictor for the test
    init_key, seen_key, unseen_key = jax.random.split(jax.random.PRNGKey(0), 3)
    seen = 0.3 * jax.random.normal(seen_key, (64, 7))  # hyper-states [M, S + 2L]: state 3, belief (mean, logvar) 4
    unseen = 2.0 + 0.3 * jax.random.normal(unseen_key, (64, 7))
    optimizer = optax.adam(config.rnd_lr)

    graph, params = init_rnd(3, 4, config, init_key)

    @jax.jit
    def bonuses_before_and_after():
        def bonus(params, hyper_states):
            return jnp.mean(nnx.merge(graph, params)(hyper_states[:, :3], hyper_states[:, 3:]))

        def step(carry, _):
            trained, opt_state = carry
            trained, opt_state, loss = rnd_update(graph, trained, opt_state, optimizer, seen[:, :3], seen[:, 3:])
            return (trained, opt_state), loss

        (trained, _), losses = jax.lax.scan(step, (params, optimizer.init(params["predictor"])), None, length=300)
        return (bonus(params, seen), bonus(params, unseen), bonus(trained, seen), bonus(trained, unseen), losses,
                trained["target"])

    seen_before, unseen_before, seen_after, unseen_after, losses, target = bonuses_before_and_after()
    for before, after in zip(jax.tree_util.tree_leaves(params["target"]), jax.tree_util.tree_leaves(target)):
        np.testing.assert_array_equal(before, after)  # only the predictor trains
    np.testing.assert_allclose(losses[0], seen_before, rtol=1e-5)  # the loss is the bonus on the batch
    assert seen_after < 0.1 * seen_before
    assert unseen_after > 0.25 * unseen_before and unseen_after > 10 * seen_after


def test_bonus_weight_anneals_linearly_from_one_to_zero():
    np.testing.assert_allclose([bonus_weight(s, 1000) for s in (0, 250, 500, 1000, 1500)], [1.0, 0.75, 0.5, 0.0, 0.0])


def test_vae_error_bonus_is_larger_where_the_decoder_is_wrong():
    config = BeliefConfig(latent_dim=2, hidden_dim=4, action_embedding=3, encoder_state_embedding=3, reward_embedding=2,
                          decoder_units=(5,), decoder_state_embedding=3)
    transitions = Transitions(jnp.zeros((1, 5, 1)), jnp.linspace(-1.0, 1.0, 10).reshape(1, 5, 2),
                              rewards=jnp.array([[1.0, 0.5, -1.0, 1.0, 4.0]]),
                              decodable=jnp.array([[True, True, True, True, False]]))

    @jax.jit
    def bonus(key):
        model = BeliefModel(state_dim=2, action_dim=1, config=config, rngs=nnx.Rngs(0))
        model.decoder.output.kernel[...] = jnp.zeros_like(model.decoder.output.kernel[...])
        model.decoder.output.bias[...] = jnp.ones(1)  # the decoder predicts a reward of 1 everywhere
        mean, logvar = beliefs_after(model.encoder, transitions)  # [1, H, L]: the belief including each transition
        return mean.shape, decoder_error(model.decoder, mean, logvar, transitions, key)

    shape, error = bonus(jax.random.PRNGKey(0))
    assert shape == (1, 5, 2)
    np.testing.assert_allclose(error[0], [0.0, 0.25, 4.0, 0.0, 0.0], atol=1e-6)  # not decodable: no bonus


def test_hyperx_needs_the_span_of_its_anneal():
    with pytest.raises(ValueError, match="total_steps"):
        HyperX(PointRobotNavigation(sub_episode_length=5), HyperXConfig(num_tasks=8))


# HyperX trained end to end (the `hyperx` preset, resumed): tests/test_baseline_runs.py
