"""Recurrent PPO: GAE and the clipped loss against hand-computed values, the minibatch update, reward normalisation,
the GRU's hand-written gradient, and where the recurrent state is (and is not) reset."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.baselines.ppo import (
    PPOBatch,
    PPOConfig,
    generalized_advantages,
    init_running_stats,
    make_optimizer,
    ppo_loss,
    ppo_update,
    update_running_stats,
)
from mamba_rl.baselines.recurrent_policy import Gaussian, _gru_scan, gru_cell, gru_unroll
from mamba_rl.baselines.rl2 import RL2, RL2Config, policy_input
from mamba_rl.baselines.rollout import collect
from mamba_rl.envs.families.prn.env import PointRobotNavigation


def test_gae_matches_hand_computed_values_across_a_done():
    rewards = jnp.array([[1.0], [0.0], [2.0], [1.0]])  # [T=4, B=1]
    values = jnp.array([[0.5], [0.4], [0.3], [0.2]])
    dones = jnp.array([[False], [True], [False], [False]])  # the episode ends at step 1
    last_value = jnp.array([0.6])
    advantages, returns = generalized_advantages(rewards, values, dones, last_value, gamma=0.9, gae_lambda=0.8)
    # t=3: 1 + 0.9 * 0.6 - 0.2 = 1.34                      (bootstraps from last_value)
    # t=2: 2 + 0.9 * 0.2 - 0.3 = 1.88; + 0.72 * 1.34 = 2.8448
    # t=1: 0 - 0.4 = -0.4 (done: no bootstrap, no flow from t=2)
    # t=0: 1 + 0.9 * 0.4 - 0.5 = 0.86; + 0.72 * -0.4 = 0.572
    np.testing.assert_allclose(advantages[:, 0], [0.572, -0.4, 2.8448, 1.34], atol=1e-6)
    np.testing.assert_allclose(returns[:, 0], [1.072, 0.0, 3.1448, 1.54], atol=1e-6)


def _loss_inputs():
    old_log_probs = jnp.array([0.0, 0.0, -1.0])
    log_probs = jnp.array([np.log(1.5), np.log(0.9), -1.0])  # ratios 1.5 (clipped at 1.2), 0.9, 1.0
    advantages = jnp.array([2.0, -1.0, 0.5])
    values = jnp.array([1.0, 0.0, 2.0])
    old_values = jnp.array([0.5, 0.0, 2.0])
    returns = jnp.array([1.5, 1.0, 2.0])
    entropy = jnp.array([1.0, 2.0, 3.0])
    return log_probs, old_log_probs, advantages, values, old_values, returns, entropy


def test_ppo_loss_matches_hand_computed_values_with_clipping():
    config = PPOConfig(clip_ratio=0.2, value_coef=0.5, entropy_coef=0.01)
    loss, metrics = ppo_loss(*_loss_inputs(), config)
    # surrogates: min(1.5 * 2, 1.2 * 2) = 2.4 (clipped), min(-0.9, -0.9) = -0.9, 0.5  ->  -(2.0) / 3
    np.testing.assert_allclose(metrics["policy_loss"], -2.0 / 3.0, atol=1e-6)
    # value: clipped prediction 0.5 + 0.2 = 0.7 -> max(0.25, 0.64) = 0.64; then 1.0 and 0  ->  0.5 * 1.64 / 3
    np.testing.assert_allclose(metrics["value_loss"], 0.5 * 1.64 / 3.0, atol=1e-6)
    np.testing.assert_allclose(metrics["entropy"], 2.0, atol=1e-6)
    np.testing.assert_allclose(metrics["clip_fraction"], 1.0 / 3.0, atol=1e-6)
    np.testing.assert_allclose(loss, -2.0 / 3.0 + 0.5 * 0.5 * 1.64 / 3.0 - 0.01 * 2.0, atol=1e-6)

    unclipped_values = PPOConfig(clip_ratio=0.2, clip_value_loss=False)
    _, metrics = ppo_loss(*_loss_inputs(), unclipped_values)
    np.testing.assert_allclose(metrics["value_loss"], 0.5 * 1.25 / 3.0, atol=1e-6)

    # the clipped entry gives the policy no gradient; the others do
    inputs = _loss_inputs()
    grad = jax.grad(lambda lp: ppo_loss(lp, *inputs[1:], config)[1]["policy_loss"])(inputs[0])
    assert grad[0] == 0.0
    np.testing.assert_allclose(grad[1:], [-(-1.0) * 0.9 / 3.0, -0.5 * 1.0 / 3.0], atol=1e-6)


def test_running_stats_merge_batches_like_one_variance():
    rng = np.random.default_rng(0)
    first, second = rng.normal(2.0, 3.0, size=500), rng.normal(-1.0, 0.5, size=(20, 30))
    stats = update_running_stats(update_running_stats(init_running_stats(), jnp.asarray(first)), jnp.asarray(second))
    everything = np.concatenate([first, second.ravel()])
    np.testing.assert_allclose(stats.mean, everything.mean(), rtol=1e-4)
    np.testing.assert_allclose(stats.var, everything.var(), rtol=1e-3)


def test_ppo_update_uses_whole_task_sequences_and_moves_the_policy_towards_advantage():
    num_steps, num_tasks = 5, 8
    config = PPOConfig(num_minibatches=4, epochs=3, lr=0.05, entropy_coef=0.0, normalize_advantages=False)
    seen_shapes = []

    def evaluate_fn(params, initial_carry, inputs, actions):
        seen_shapes.append((inputs.shape, initial_carry.shape))
        dist = Gaussian(jnp.broadcast_to(params["mean"], actions.shape), jnp.zeros(1))
        return dist.log_prob(actions), dist.entropy(), jnp.zeros(actions.shape[:2])

    actions = jnp.concatenate([jnp.full((num_steps, num_tasks // 2, 1), 1.0),
                               jnp.full((num_steps, num_tasks // 2, 1), -1.0)], axis=1)  # [T, N, 1]
    advantages = jnp.where(actions[..., 0] > 0, 1.0, -1.0)  # action +1 was good
    params = {"mean": jnp.zeros(1)}
    old_log_probs = Gaussian(jnp.zeros_like(actions), jnp.zeros(1)).log_prob(actions)
    batch = PPOBatch(inputs=jnp.zeros((num_steps, num_tasks, 3)), initial_carry=jnp.zeros((num_tasks, 2)),
                     actions=actions, log_probs=old_log_probs, values=jnp.zeros((num_steps, num_tasks)),
                     advantages=advantages, returns=jnp.zeros((num_steps, num_tasks)))
    optimizer = make_optimizer(config)
    new_params, _, metrics = jax.jit(
        lambda p, o, b, k: ppo_update(p, o, optimizer, evaluate_fn, b, k, config)
    )(params, optimizer.init(params), batch, jax.random.PRNGKey(0))
    assert seen_shapes == [((num_steps, num_tasks // 4, 3), (num_tasks // 4, 2))]  # minibatches over tasks, not time
    assert float(new_params["mean"][0]) > 0.05
    assert np.isfinite(float(metrics["grad_norm"])) and float(metrics["grad_norm"]) > 0


@pytest.mark.slow
def test_gru_unroll_gradient_matches_automatic_differentiation():
    num_steps, batch, hidden = 9, 3, 5
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    initial = jax.random.normal(keys[0], (batch, hidden))
    input_gates = jax.random.normal(keys[1], (num_steps, batch, 3 * hidden))
    kernel = 0.5 * jax.random.normal(keys[2], (hidden, 3 * hidden))
    bias = jax.random.normal(keys[3], (3 * hidden,))
    starts = jax.random.bernoulli(keys[4], 0.25, (num_steps, batch)).at[0, 0].set(False)
    weights = jax.random.normal(keys[5], (num_steps, batch, hidden))

    def stepped(initial, input_gates, kernel, bias):
        def step(h, inputs):
            gates, start = inputs
            h = gru_cell(jnp.where(start[:, None], 0.0, h), gates, kernel, bias)
            return h, h
        return jax.lax.scan(step, initial, (input_gates, starts))[1]

    np.testing.assert_allclose(gru_unroll(initial, input_gates, starts, kernel, bias),
                               stepped(initial, input_gates, kernel, bias), atol=1e-6)
    np.testing.assert_allclose(_gru_scan(initial, input_gates, starts, kernel, bias)[0],
                               stepped(initial, input_gates, kernel, bias), atol=1e-6)
    hand = jax.grad(lambda *a: jnp.sum(gru_unroll(a[0], a[1], starts, *a[2:]) * weights), argnums=(0, 1, 2, 3))
    auto = jax.grad(lambda *a: jnp.sum(stepped(*a) * weights), argnums=(0, 1, 2, 3))
    for ours, reference in zip(hand(initial, input_gates, kernel, bias), auto(initial, input_gates, kernel, bias)):
        np.testing.assert_allclose(ours, reference, atol=1e-5)


@pytest.fixture(scope="module")
def prn_windows():
    """RL2 on PRN (T=10, K=3: H=30) collecting two windows of 45 steps from 4 tasks: a task boundary mid-window."""
    env = PointRobotNavigation(sub_episode_length=10, num_sub_episodes=3)
    agent = RL2(env, RL2Config(num_tasks=4, rollout_steps=45).replace(num_minibatches=2))
    state = agent.init(jax.random.PRNGKey(0))
    params = jax.tree_util.tree_map(lambda x: x * 3.0, state.params)  # a policy that moves and remembers
    run = jax.jit(lambda p, r: collect(agent.meta_fn, agent.policy_step, p, r, 45))
    first_hidden = state.rollout.carry
    rollout, first, _, _ = run(params, state.rollout)
    second_hidden = rollout.carry
    _, second, _, _ = run(params, rollout)
    return agent, params, (first_hidden, first), (second_hidden, second)


def test_collection_marks_sub_episode_and_task_boundaries(prn_windows):
    _, _, (_, first), (_, second) = prn_windows
    task_start = np.concatenate([first.observations.task_start, second.observations.task_start])  # [90, N]
    sub_start = np.concatenate([first.observations.sub_episode_start, second.observations.sub_episode_start])
    dones = np.concatenate([first.dones, second.dones])
    expected_task_starts = np.zeros(90, bool)
    expected_task_starts[[0, 30, 60]] = True
    expected_sub_starts = np.zeros(90, bool)
    expected_sub_starts[[10, 20, 40, 50, 70, 80]] = True
    for n in range(4):
        np.testing.assert_array_equal(task_start[:, n], expected_task_starts)
        np.testing.assert_array_equal(sub_start[:, n], expected_sub_starts)
        np.testing.assert_array_equal(np.flatnonzero(dones[:, n]), [29, 59, 89])  # only meta-episode ends
    # the first observation of each new task carries no reward or action from the previous task
    np.testing.assert_array_equal(second.observations.prev_action[15], 0.0)
    np.testing.assert_array_equal(second.observations.obs[15, :, 2], 0.0)


def test_hidden_state_resets_at_task_boundary_and_is_kept_at_sub_episode_boundary(prn_windows):
    agent, params, _, (second_hidden, second) = prn_windows
    model = agent.model(params)
    observations = second.observations  # window 2: steps 45..89, task boundary at index 15, sub-episodes at 5, 25, 35
    inputs, task_start = policy_input(observations), observations.task_start
    assert np.abs(np.asarray(second_hidden)).max() > 0.1  # the window starts from a live hidden state
    hiddens = model.gru.unroll(second_hidden, inputs, task_start)  # [45, N, H]

    # a task boundary forgets everything before it: the same hidden states whatever came earlier
    rerun = model.gru.unroll(jnp.ones_like(second_hidden) * 5.0, inputs, task_start)
    np.testing.assert_allclose(rerun[15:], hiddens[15:], atol=1e-6)
    assert np.abs(np.asarray(rerun[14] - hiddens[14])).max() > 1e-3

    # a sub-episode boundary does not: starting afresh at index 25 gives other hidden states
    no_carry = model.gru.unroll(jnp.zeros_like(second_hidden), inputs[25:], task_start[25:])
    assert np.abs(np.asarray(no_carry[0] - hiddens[25])).max() > 1e-3
    assert not np.asarray(task_start[25]).any() and np.asarray(observations.sub_episode_start[25]).all()


def test_recomputed_log_probs_and_values_match_collection(prn_windows):
    agent, params, _, (second_hidden, second) = prn_windows
    log_probs, _, values = agent.evaluate_actions(params, second_hidden, second.observations, second.actions)
    np.testing.assert_allclose(log_probs, second.log_probs, atol=1e-4)
    np.testing.assert_allclose(values, second.values, atol=1e-5)
