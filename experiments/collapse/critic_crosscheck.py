"""Whose fault is a collapse: the world model or the critic? Each checkpoint's model and critic along each
checkpoint's own held-out meta-episodes.

    .venv/bin/python experiments/collapse/critic_crosscheck.py results/mamba_fast_prn_s1/run \
        --out benchmarks/results/mamba_fast_prn_s1_critic_crosscheck.json

Rolls the deterministic policy of every checkpoint named in --checkpoints (default best, latest) on the same
--tasks fresh tasks, then, for every pair (trajectories of A, world model and critic of B), runs B's posterior
over A's meta-episodes and reads B's reward head (against the real reward) and B's critic (against the true
discounted return-to-go) at a few steps. A model that predicts the reward it sees but a critic that ranks a
zero-return path near a good one points at the behaviour side; a reward head far off points at the model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.dreamer.dists import twohot_bins, twohot_mean
from mamba_rl.dreamer.rssm import features
from mamba_rl.evaluate import Policy
from mamba_rl.load import load_policy
from mamba_rl.run_setup import make_env

READ_STEPS = (1, 50, 101, 151, 201, 251)  # early and late in each of PRN's three 100-step sub-episodes


def rollout(policy: Policy, tasks: int, seed: int) -> dict[str, np.ndarray]:
    """One meta-episode per task in the replay's layout: obs [N, L, D], the action that led to each obs and the
    reward that came with it (zeros at the first step), is_first [N, L]."""
    env = make_env(policy.config, tasks, seed)
    obs, is_first = env.reset(), np.ones(tasks, bool)
    policy.reset(tasks)
    rows = []
    while True:
        actions, policy.carry = policy.act_with_carry(policy.carry, obs, is_first)
        step = env.step(actions)
        rows.append((np.asarray(obs), np.asarray(actions), is_first.copy(), np.asarray(step.reward)))
        obs, is_first = step.obs, step.is_first
        if step.is_last.all():
            rows.append((np.asarray(obs), np.asarray(actions), is_first.copy(), np.zeros(tasks, np.float32)))
            break
    obs, actions, first, rewards = (np.stack(column, 1) for column in zip(*rows))
    shift = lambda x: np.concatenate([np.zeros_like(x[:, :1]), x[:, :-1]], 1)  # noqa: E731
    return {"obs": obs, "action": shift(actions).astype(np.float32), "is_first": first, "reward": shift(rewards)}


def read_out(policy: Policy, episodes: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The reward head's and the critic's two-hot means [N, L] on the posterior of `policy`'s world model."""
    world_model = policy.agent.world_model(policy.state.world_model)
    critic = policy.agent.critic(policy.state.critic)
    states, _ = world_model.rssm.observe(world_model.encoder(jnp.asarray(episodes["obs"])),
                                         jnp.asarray(episodes["action"]), jnp.asarray(episodes["is_first"]),
                                         jax.random.PRNGKey(0))
    feat = features(states)  # [N, L, F]
    bins = twohot_bins(policy.agent.config.bins)
    return (np.asarray(twohot_mean(world_model.reward_logits(feat), bins)),
            np.asarray(twohot_mean(critic.mlp(feat), bins)))


def return_to_go(reward: np.ndarray, discount: float) -> np.ndarray:
    """sum_{k >= t} discount^(k - t) r_k per step, [N, L]."""
    out, running = np.zeros_like(reward), np.zeros(reward.shape[0], reward.dtype)
    for t in range(reward.shape[1] - 1, -1, -1):
        running = reward[:, t] + discount * running
        out[:, t] = running
    return out


def crosscheck(run_dir: Path, checkpoints: list[str], tasks: int = 20, seed: int = 0) -> dict:
    policies = {name: load_policy(run_dir, name) for name in checkpoints}
    report: dict = {"run": str(run_dir), "tasks": tasks, "seed": seed, "read_steps": list(READ_STEPS), "pairs": []}
    for source, policy in policies.items():
        episodes = rollout(policy, tasks, seed)
        real = episodes["reward"]
        steps = [t for t in READ_STEPS if t < real.shape[1]]
        rtg = return_to_go(real, policy.config.discount)
        for reader, other in policies.items():
            predicted, value = read_out(other, episodes)
            hit = real > 0
            report["pairs"].append({
                "trajectories_of": source, "model_and_critic_of": reader,
                "return_mean": float(real.sum(1).mean()),
                "true_return_to_go": [float(rtg[:, t].mean()) for t in steps],
                "critic_value": [float(value[:, t].mean()) for t in steps],
                "reward_head_mean": float(predicted.mean()), "real_reward_mean": float(real.mean()),
                "reward_head_where_rewarded": float(predicted[hit].mean()) if hit.any() else None,
                "reward_head_elsewhere": float(predicted[~hit].mean()),
                "mean_position": episodes["obs"][..., :2].mean((0, 1)).tolist(),
            })
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--checkpoints", default="best,latest", help="comma-separated: best, latest")
    parser.add_argument("--tasks", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="seed of the fresh tasks")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    report = crosscheck(args.run_dir, args.checkpoints.split(","), args.tasks, args.seed)
    print(json.dumps(report, indent=2))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
