"""Does a run's world model see the sparse reward? Reward-head and critic read-outs on replayed meta-episodes.

    .venv/bin/python experiments/reward_readout/learning_diagnostics.py results/learning_prn/run \
        --out results/learning_prn/diagnostics.json

Takes the newest replayed meta-episodes that contain a reward, runs the posterior of the checkpoint's world model
over them, and compares the reward head's mean prediction with the real reward at the rewarded steps and
elsewhere (and at the arrivals alone: rewarded steps after an unrewarded one, also sub-episode by sub-episode),
and the critic's value at rewarded steps against the rest. A world model that cannot reproduce the reward it was
given (the reward is even part of the observation) gives imagination nothing to learn from.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.dreamer.dists import categorical_kl, symexp, twohot_bins
from mamba_rl.dreamer.rssm import features
from mamba_rl.load import load_policy
from mamba_rl.run_setup import make_env


def two_hot_mean(logits: jax.Array, bins: jax.Array) -> np.ndarray:
    return np.asarray(symexp(jnp.sum(jax.nn.softmax(logits, -1) * bins, -1)))


def sub_episode_of_steps(length: int, sub_episode_length: int) -> np.ndarray:
    """[T]: the sub-episode (0-based) of each replayed step; step 0 is the reset, then sub-episodes of L steps."""
    return np.maximum(np.arange(length) - 1, 0) // sub_episode_length


def sub_episode_means(values: np.ndarray, where: np.ndarray, step_sub: np.ndarray, sub_episodes: int) -> list:
    """values, where [B, T], step_sub [T] -> the mean of values at the `where` steps of each sub-episode (None
    where it has none)."""
    return [float(values[where & (step_sub == k)].mean()) if (where & (step_sub == k)).any() else None
            for k in range(sub_episodes)]


def diagnose(run_dir: Path, checkpoint: str = "latest", recent: int = 300, sequences: int = 16) -> dict:
    policy = load_policy(run_dir, checkpoint)
    agent, state = policy.agent, policy.state
    world_model, critic = agent.world_model(state.world_model), agent.critic(state.critic)
    files = sorted((run_dir / "replay").glob("*.npz"))[-recent:]
    episodes = [dict(np.load(path)) for path in files]
    rewarded = [e for e in episodes if e["reward"].max() > 0][:sequences]
    if not rewarded:
        raise SystemExit(f"none of the last {len(files)} replayed meta-episodes has a reward")
    length = min(len(e["reward"]) for e in rewarded)
    stack = lambda key: jnp.asarray(np.stack([e[key][:length] for e in rewarded]))  # noqa: E731  [B, T, ...]
    states, post = world_model.rssm.observe(world_model.encoder(stack("obs")), stack("action"), stack("is_first"),
                                            jax.random.PRNGKey(0))
    feat = features(states)  # [B, T, F]
    bins = twohot_bins(agent.config.bins)
    predicted = two_hot_mean(world_model.reward_logits(feat), bins)
    value = two_hot_mean(critic.mlp(feat), bins)
    real = np.asarray(stack("reward"))
    hit = real > 0
    # The arrivals: rewarded steps after an unrewarded one. Where the agent then sits on a paying cell (the last
    # goal of Rooms), those later steps dominate `hit`; the arrivals alone say whether one-off goals are predicted.
    onset = hit & ~np.pad(hit[:, :-1], ((0, 0), (1, 0)))  # [B, T]
    # An arrival in the first sub-episode may be at a goal the agent has not yet found (the head can only predict
    # its chance there); in a later one the task is known and the head should predict the full reward.
    env = make_env(agent.config, 1, 0)  # only for its episode lengths
    sub_episodes, step_sub = env.num_sub_episodes, sub_episode_of_steps(length, env.sub_episode_length)  # K, [T]
    env.close()
    # What the posterior adds to the prior at a step (nats), and whether the features carry the step's reward at
    # all: the decoder's reconstruction of the observation's reward entry (the observation ends [r, t / H]).
    kl = np.asarray(jnp.sum(categorical_kl(post, world_model.rssm.prior_log_probs(states.deter)), -1))  # [B, T]
    reward_entry = -2 if agent.config.time_in_obs else -1
    decoded_reward = (np.asarray(symexp(world_model.decoder.mlp(feat)[..., reward_entry]))
                      if agent.config.reward_in_obs else np.full(real.shape, np.nan))
    return {
        "run": str(run_dir), "checkpoint": checkpoint, "recent_episodes": len(files),
        "recent_episodes_with_reward": int(sum(e["reward"].max() > 0 for e in episodes)),
        "sequences": len(rewarded), "rewarded_steps": int(hit.sum()), "steps": int(hit.size),
        "real_reward_at_rewarded_steps": float(real[hit].mean()),
        "predicted_reward_at_rewarded_steps": float(predicted[hit].mean()),
        "predicted_reward_elsewhere": float(predicted[~hit].mean()),
        "value_at_rewarded_steps": float(value[hit].mean()), "value_elsewhere": float(value[~hit].mean()),
        "value_std_over_steps": float(value.std()),
        "onset_steps": int(onset.sum()), "real_reward_at_onset_steps": float(real[onset].mean()),
        "predicted_reward_at_onset_steps": float(predicted[onset].mean()),
        "value_at_onset_steps": float(value[onset].mean()),
        # one step later: a head that lags the reward by a step would show it here
        "predicted_reward_after_onset_steps": float(predicted[:, 1:][onset[:, :-1]].mean()),
        "decoded_reward_at_onset_steps": float(decoded_reward[onset].mean()),
        "onset_steps_by_sub_episode": [int((onset & (step_sub == k)).sum()) for k in range(sub_episodes)],
        "real_reward_at_onset_steps_by_sub_episode": sub_episode_means(real, onset, step_sub, sub_episodes),
        "predicted_reward_at_onset_steps_by_sub_episode": sub_episode_means(predicted, onset, step_sub, sub_episodes),
        "decoded_reward_at_rewarded_steps": float(decoded_reward[hit].mean()),
        "decoded_reward_elsewhere": float(decoded_reward[~hit].mean()),
        "posterior_kl_at_rewarded_steps": float(kl[hit].mean()), "posterior_kl_elsewhere": float(kl[~hit].mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--checkpoint", default="latest", choices=("latest", "best"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    emit(diagnose(args.run_dir, args.checkpoint), args.out)


def emit(report: dict, out: Path | None) -> None:
    """Print the report and, with an output path, write it there as JSON."""
    print(json.dumps(report, indent=2))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
