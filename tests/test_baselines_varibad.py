"""VariBAD: the ELBO's terms on a tiny example, VariBAD-Local's decode window, the buffer, the stopped gradient into
the encoder, training end to end."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from mamba_rl.baselines import VariBAD, VariBADConfig, train_varibad
from mamba_rl.baselines.belief import (
    BeliefConfig,
    BeliefModel,
    Transitions,
    add_meta_episodes,
    decode_pairs,
    elbo_loss,
    gaussian_kl,
    init_buffer,
    sample_meta_episodes,
)
from mamba_rl.baselines.rollout import first_observation
from mamba_rl.envs.families.prn.env import PointRobotNavigation

TINY = BeliefConfig(latent_dim=2, hidden_dim=4, action_embedding=3, encoder_state_embedding=3, reward_embedding=2,
                    decoder_units=(5,), decoder_state_embedding=3, kl_weight=0.5, subsample_elbos=None,
                    subsample_decodes=None)


def test_gaussian_kl_matches_closed_form():
    # KL(N(1, 1) || N(0, 1)) = 0.5; KL(N(0, e^2) || N(0, 1)) = 0.5 (e^2 - 1 - 2); summed over the two dimensions
    kl = gaussian_kl(jnp.array([1.0, 0.0]), jnp.array([0.0, 2.0]), jnp.zeros(2), jnp.zeros(2))
    np.testing.assert_allclose(kl, 0.5 + 0.5 * (math.e**2 - 3.0), rtol=1e-6)
    # against a non-standard previous posterior: N(1, e^-1) vs N(2, e^1)
    expected = 0.5 * (1.0 - (-1.0) + math.exp(-2.0) + 1.0 * math.exp(-1.0) - 1.0)
    np.testing.assert_allclose(gaussian_kl(jnp.array([1.0]), jnp.array([-1.0]), jnp.array([2.0]), jnp.array([1.0])),
                               expected, rtol=1e-6)


def _tiny_example():
    model = BeliefModel(state_dim=2, action_dim=1, config=TINY, rngs=nnx.Rngs(0))
    # a near-deterministic posterior (logvar = -20) so that the latent sample is the mean
    model.encoder.logvar.kernel[...] = jnp.zeros_like(model.encoder.logvar.kernel[...])
    model.encoder.logvar.bias[...] = jnp.full((2,), -20.0)
    transitions = Transitions(actions=jnp.array([[[0.5], [-1.0], [0.2]]]),  # [B=1, H=3, A=1]
                              next_states=jnp.array([[[0.1, 0.0], [0.3, 1.0], [-0.2, 0.0]]]),
                              rewards=jnp.array([[0.0, 1.0, 0.5]]),
                              decodable=jnp.array([[True, False, True]]))
    return model, transitions


def test_elbo_decodes_every_reward_from_every_belief_and_takes_kl_to_the_previous_posterior():
    model, transitions = _tiny_example()
    loss, metrics = jax.jit(lambda key: elbo_loss(model, transitions, key, TINY))(jax.random.PRNGKey(0))

    @jax.jit
    def by_hand():
        # the H + 1 = 4 beliefs by stepping the encoder: the prior (zero hidden state) first
        hidden, means, logvars = jnp.zeros((1, 4)), [], []
        for t in range(4):
            mean, logvar = model.encoder.belief(hidden)
            means.append(mean[0]), logvars.append(logvar[0])
            if t < 3:
                hidden = model.encoder.step(hidden, transitions.actions[:, t], transitions.next_states[:, t],
                                            transitions.rewards[:, t], jnp.zeros(1, bool))
        kl = gaussian_kl(means[0], logvars[0], jnp.zeros(2), jnp.zeros(2))
        kl += sum(gaussian_kl(means[t], logvars[t], means[t - 1], logvars[t - 1]) for t in range(1, 4))
        reconstruction = 0.0
        for t in range(4):  # every belief ...
            for j in (0, 2):  # ... decodes every reward (transition 1 ended a sub-episode: not decoded)
                predicted = model.decoder(means[t], transitions.next_states[0, j])
                reconstruction += (predicted - transitions.rewards[0, j]) ** 2
        return kl, reconstruction

    kl, reconstruction = by_hand()
    np.testing.assert_allclose(metrics["kl"], kl, rtol=1e-4)
    np.testing.assert_allclose(metrics["reconstruction"], reconstruction, rtol=1e-4)
    np.testing.assert_allclose(loss, reconstruction + 0.5 * kl, rtol=1e-4)


@pytest.mark.slow
def test_elbo_subsampling_scales_like_the_full_sum():
    """E ELBO terms of H + 1 and D decode targets of H, drawn uniformly: on average E / (H + 1) of the KL sum and
    E * D / ((H + 1) * H) of the reconstruction sum."""
    model, transitions = _tiny_example()
    config = dataclasses.replace(TINY, subsample_elbos=2000, subsample_decodes=1000)
    _, full = elbo_loss(model, transitions, jax.random.PRNGKey(0), TINY)
    _, sampled = elbo_loss(model, transitions, jax.random.PRNGKey(1), config)
    np.testing.assert_allclose(float(sampled["kl"]) / 2000, float(full["kl"]) / 4, rtol=0.1)
    np.testing.assert_allclose(float(sampled["reconstruction"]) / (2000 * 1000), float(full["reconstruction"]) / 12,
                               rtol=0.1)


def _pair_set(beliefs, targets, inside) -> set[tuple[int, int]]:
    """The (belief, transition) pairs of meta-episode 0 that count."""
    beliefs, targets, inside = (np.asarray(x)[0] for x in (beliefs, targets, inside))
    return {(int(b), int(j)) for b, row, keep in zip(beliefs, targets, inside) for j, k in zip(row, keep) if k}


def _window_set(horizon: int, before: int, after: int) -> set[tuple[int, int]]:
    """Belief b (after b transitions) with transitions b - before .. b + after - 1 that exist."""
    return {(b, j) for b in range(horizon + 1) for j in range(b - before, b + after) if 0 <= j < horizon}


def test_decode_window_pairs_are_centred_on_the_belief_and_cut_at_the_meta_episode_edges():
    horizon, key = 30, jax.random.PRNGKey(0)
    pairs = jax.jit(decode_pairs, static_argnums=(1, 2, 3))
    local = dataclasses.replace(TINY, decode_window=10)
    beliefs, targets, inside = pairs(key, 2, horizon, local)
    assert targets.shape == (2, horizon + 1, 10)
    assert _pair_set(beliefs, targets, inside) == _window_set(horizon, 5, 5)  # 5 seen, 5 from the belief's step on
    assert int(inside[0, 0].sum()) == 5 and int(inside[0, 15].sum()) == 10 and int(inside[0, horizon].sum()) == 5
    assert _pair_set(*pairs(key, 2, horizon, TINY)) == _window_set(horizon, horizon, horizon)  # global
    assert _pair_set(*pairs(key, 1, horizon, dataclasses.replace(local, decode_window=1))) == {
        (b, b) for b in range(horizon)}  # one step ahead
    # subsampled: 40 beliefs x 3 targets drawn inside each belief's window; a budget >= the window takes it whole
    sampled = dataclasses.replace(local, subsample_elbos=40, subsample_decodes=3)
    beliefs, targets, inside = pairs(key, 2, horizon, sampled)
    assert targets.shape == (2, 40, 3) and _pair_set(beliefs, targets, inside) <= _window_set(horizon, 5, 5)
    assert np.all(np.abs(np.asarray(targets) - np.asarray(beliefs)[..., None] + 0.5) <= 4.5)  # b - 5 .. b + 4
    beliefs, targets, inside = pairs(key, 2, horizon, dataclasses.replace(sampled, subsample_decodes=50))
    assert targets.shape == (2, 40, 10)
    assert _pair_set(beliefs, targets, inside) == {p for p in _window_set(horizon, 5, 5)
                                                   if p[0] in set(np.asarray(beliefs)[0].tolist())}


@pytest.mark.slow
def test_elbo_with_a_decode_window_sums_exactly_the_pairs_inside_it():
    """The reconstruction term against a hand-built index set: window 10 (5 back, 5 ahead) vs the global one."""
    horizon, windows = 14, (10, 0)
    decodable = np.ones((1, horizon), bool)
    decodable[0, [3, 9]] = False

    @jax.jit
    def reconstructions_and_all_errors():
        model = BeliefModel(state_dim=2, action_dim=1, config=TINY, rngs=nnx.Rngs(1))
        model.encoder.logvar.kernel[...] = jnp.zeros_like(model.encoder.logvar.kernel[...])
        model.encoder.logvar.bias[...] = jnp.full((2,), -20.0)  # the latent sample is the mean
        keys = jax.random.split(jax.random.PRNGKey(2), 3)
        transitions = Transitions(jax.random.normal(keys[0], (1, horizon, 1)),
                                  jax.random.normal(keys[1], (1, horizon, 2)), jax.random.normal(keys[2], (1, horizon)),
                                  jnp.asarray(decodable))
        reconstructions = [elbo_loss(model, transitions, jax.random.PRNGKey(3),
                                     dataclasses.replace(TINY, decode_window=w))[1]["reconstruction"] for w in windows]
        mean, _ = model.encoder.meta_episode_beliefs(transitions)  # [1, H + 1, L]
        predicted = model.decoder(jnp.broadcast_to(mean[0, :, None], (horizon + 1, horizon, 2)),
                                  jnp.broadcast_to(transitions.next_states[0][None], (horizon + 1, horizon, 2)))
        return reconstructions, jnp.square(predicted - transitions.rewards[0][None])  # [H + 1, H]: belief b, target j

    reconstructions, errors = jax.device_get(reconstructions_and_all_errors())
    for window, reconstruction in zip(windows, reconstructions):
        pairs = _window_set(horizon, 5, 5) if window else _window_set(horizon, horizon, horizon)
        expected = sum(errors[b, j] for b, j in pairs if decodable[0, j])
        np.testing.assert_allclose(reconstruction, expected, rtol=1e-4)


def test_elbo_training_fits_a_batch():
    model, transitions = _tiny_example()
    model.encoder.logvar.bias[...] = jnp.zeros(2)
    graph, params = nnx.split(model)
    optimizer = optax.adam(1e-2)

    @jax.jit
    def update(params, opt_state, key):
        loss, grads = jax.value_and_grad(lambda p: elbo_loss(nnx.merge(graph, p), transitions, key, TINY)[0])(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    opt_state, losses = optimizer.init(params), []
    for i in range(150):
        params, opt_state, loss = update(params, opt_state, jax.random.PRNGKey(i))
        losses.append(float(loss))
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_buffer_keeps_the_newest_meta_episodes():
    buffer = init_buffer(capacity=5, horizon=2, action_dim=1, state_dim=1)

    def batch(first, count):
        values = jnp.arange(first, first + count, dtype=jnp.float32)
        return Transitions(jnp.broadcast_to(values[:, None, None], (count, 2, 1)),
                           jnp.zeros((count, 2, 1)), jnp.broadcast_to(values[:, None], (count, 2)),
                           jnp.ones((count, 2), bool))

    buffer = add_meta_episodes(buffer, batch(0, 3))
    buffer = add_meta_episodes(buffer, batch(3, 4))  # wraps: entries 0 and 1 now hold meta-episodes 5 and 6
    assert int(buffer.size) == 5 and int(buffer.position) == 2
    np.testing.assert_array_equal(buffer.transitions.rewards[:, 0], [5, 6, 2, 3, 4])
    drawn = sample_meta_episodes(buffer, jax.random.PRNGKey(0), 200)
    assert set(np.asarray(drawn.rewards[:, 0]).astype(int)) == {2, 3, 4, 5, 6}


@pytest.mark.slow
def test_policy_gradient_does_not_reach_the_encoder():
    agent = VariBAD(PointRobotNavigation(sub_episode_length=5), VariBADConfig(num_tasks=8).replace(buffer_size=8))
    params = agent.init(jax.random.PRNGKey(0)).params
    observation = first_observation(jnp.ones((8, 3)), 2)._replace(task_start=jnp.zeros(8, bool))
    hidden = jnp.ones((8, 128))

    def policy_objective(params):
        _, dist, value = agent._act(params, hidden, observation)
        return jnp.sum(dist.mean) + jnp.sum(value)

    grads = jax.jit(jax.grad(policy_objective))(params)
    assert max(float(jnp.abs(g).max()) for g in jax.tree_util.tree_leaves(grads["belief"])) == 0.0
    assert max(float(jnp.abs(g).max()) for g in jax.tree_util.tree_leaves(grads["policy"])) > 0.0


@pytest.mark.slow
def test_varibad_trains_on_prn_end_to_end_with_finite_metrics():
    config = VariBADConfig().replace(buffer_size=64)
    result = train_varibad("PRN", total_steps=9_000, seed=0, num_tasks=16, config=config, eval_episodes=20,
                           iterations_per_call=2)
    assert len(result.history) == 2
    for row in result.history:
        for name in ("policy_loss", "value_loss", "entropy", "vae_loss", "reconstruction", "kl", "episode_return"):
            assert np.isfinite(row[f"train/{name}"]), (name, row)
    assert int(result.state.buffer.size) == 32  # both iterations' meta-episodes were stored
    assert all(np.isfinite(e["eval/return_mean"]) for e in result.evaluations)
