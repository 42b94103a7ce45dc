"""What does a PRN run's world model imagine? Rolls the prior from replayed states under three action sources.

    .venv/bin/python experiments/reward_readout/imagination_probe.py results/mamba_fast_prn_s0/run \
        --out results/mamba_fast_prn_s0/imagination.json

Takes replayed meta-episodes whose first sub-episode found the goal, runs the posterior over them, and from the
latent at the first step of the second sub-episode (the robot back at the origin, the goal seen once) imagines
`--horizon` transitions under
  - `to_goal`: actions that steer the true position straight into the goal (estimated from the rewarded
    positions of the first sub-episode) and hold it there,
  - `away`: the opposite direction,
  - `actor`: the run's actor (sampled, as in training).
For each it reports the imagined reward summed over the horizon against the true reward of the same actions, the
decoded position against the true one, and the critic's value at the start and the end. Last, the open-loop
reward: from the posterior `lead` steps before each rewarded step of sub-episodes 2 and 3, the prior fed the
replayed actions, and the reward head read at the rewarded step. A model that imagines
reward for `to_goal` and none for `away` gives imagination something to learn from; an actor whose true
position runs away from the goal while the model imagines reward is exploiting the model.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import env_family
from mamba_rl.dreamer.dists import symexp, twohot_bins, twohot_mean
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.envs.families.prn.env import STEP_SCALE, PointRobotNavigation, PointRobotTask
from mamba_rl.load import load_policy

from learning_diagnostics import emit  # beside this file


def probe(run_dir: Path, checkpoint: str = "latest", recent: int = 600, sequences: int = 32, horizon: int = 15,
          seed: int = 0) -> dict:
    policy = load_policy(run_dir, checkpoint)
    agent, state = policy.agent, policy.state
    config = agent.config
    world_model, actor, critic = (agent.world_model(state.world_model), agent.actor(state.actor),
                                  agent.critic(state.critic))
    if env_family(config.env_id) != "PRN":
        raise SystemExit(f"the probe knows PRN's dynamics only; {run_dir} trained on {config.env_id}")
    env = PointRobotNavigation(**config.env_kwargs)
    length = env.sub_episode_length
    files = sorted((run_dir / "replay").glob("*.npz"))[-recent:]
    episodes = [dict(np.load(path)) for path in files]
    found = [e for e in episodes if e["reward"][: length + 1].max() > 0][:sequences]
    if not found:
        raise SystemExit(f"none of the last {len(files)} replayed meta-episodes found the goal in sub-episode 1")
    goals = []
    for e in found:  # the goal: the rewarded positions' reward-weighted mean, pushed out to the unit circle
        hit = e["reward"][: length + 1] > 0
        mean = np.average(e["obs"][: length + 1][hit, :2], axis=0, weights=e["reward"][: length + 1][hit])
        goals.append(mean / max(np.linalg.norm(mean), 1e-6))
    goal = np.stack(goals)  # [B, 2]
    true_reward = jax.vmap(env.reward)  # positions [B, 2], PointRobotTask(goals [B, 2]) -> [B]
    obs, action, reward, is_first = (np.stack([e[key] for e in found])  # [B, T, ...]
                                     for key in ("obs", "action", "reward", "is_first"))
    states, _ = world_model.rssm.observe(world_model.encoder(jnp.asarray(obs)), jnp.asarray(action),
                                         jnp.asarray(is_first), jax.random.PRNGKey(seed))
    start_index = length  # obs[length] is the first observation of sub-episode 2 (the origin)
    start = LatentState(states.deter[:, start_index], states.stoch[:, start_index])
    start_position = obs[:, start_index, :2]
    bins = twohot_bins(config.bins)
    reward_entry = -2 if config.time_in_obs else -1

    def rollout(source: str) -> dict:
        latent, position, key = start, start_position.copy(), jax.random.PRNGKey(seed + 1)
        imagined, real, decoded, values = [], [], [], [np.asarray(twohot_mean(critic(features(start)), bins))]
        for _ in range(horizon):
            key, action_key, dyn_key = jax.random.split(key, 3)
            direction = (goal - position) / STEP_SCALE  # [B, 2]: the action that lands on the goal
            if source == "to_goal":
                action = np.clip(direction, -1.0, 1.0)
            elif source == "away":
                action = -np.clip(direction, -1.0, 1.0)
            else:
                action = np.asarray(actor.sample(features(latent), action_key)[0])
            latent = world_model.rssm.img_step(latent, jnp.asarray(action, jnp.float32), dyn_key)
            position = position + STEP_SCALE * np.clip(action, -1.0, 1.0)
            feat = features(latent)
            imagined.append(np.asarray(twohot_mean(world_model.reward_logits(feat), bins)))
            real.append(np.asarray(true_reward(jnp.asarray(position, jnp.float32), PointRobotTask(jnp.asarray(goal)))))
            decoded.append(np.asarray(symexp(world_model.decoder(feat))))
            values.append(np.asarray(twohot_mean(critic(feat), bins)))
        imagined, real, decoded = np.stack(imagined, 1), np.stack(real, 1), np.stack(decoded, 1)  # [B, H(, D)]
        return {
            "imagined_return": float(imagined.sum(1).mean()), "true_return": float(real.sum(1).mean()),
            "imagined_reward_where_true_reward": float(imagined[real > 0].mean()) if (real > 0).any() else None,
            "imagined_reward_where_none": float(imagined[real == 0].mean()),
            "decoded_reward_obs_entry": float(decoded[..., reward_entry].mean()),
            "final_true_distance_to_goal": float(np.linalg.norm(position - goal, axis=-1).mean()),
            "final_decoded_position_error": float(np.linalg.norm(decoded[:, -1, :2] - position, axis=-1).mean()),
            "final_true_position_norm": float(np.linalg.norm(position, axis=-1).mean()),
            "value_start": float(values[0].mean()), "value_end": float(values[-1].mean()),
        }

    def open_loop(lead: int) -> dict:
        """The prior fed the replayed actions for `lead` steps up to each rewarded step of sub-episodes 2 and 3."""
        rows, cols = np.nonzero(reward[:, length + lead:] > 0)
        cols = cols + length + lead  # the rewarded steps
        if rows.size == 0:
            return {"hits": 0}
        latent = LatentState(states.deter[rows, cols - lead], states.stoch[rows, cols - lead])
        key = jax.random.PRNGKey(seed + 2)
        for offset in range(lead - 1, -1, -1):  # action[t] led to obs[t]
            key, dyn_key = jax.random.split(key)
            latent = world_model.rssm.img_step(latent, jnp.asarray(action[rows, cols - offset]), dyn_key)
        imagined = np.asarray(twohot_mean(world_model.reward_logits(features(latent)), bins))
        return {"hits": int(rows.size), "real_reward": float(reward[rows, cols].mean()),
                "imagined_reward": float(imagined.mean()), "imagined_over_half": float((imagined > 0.5).mean())}

    return {"run": str(run_dir), "checkpoint": checkpoint, "sequences": len(found), "horizon": horizon,
            **{source: rollout(source) for source in ("to_goal", "away", "actor")},
            "open_loop_at_rewarded_steps": {str(lead): open_loop(lead) for lead in (1, 2, 4, 8, 12)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--checkpoint", default="latest", choices=("latest", "best"))
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--sequences", type=int, default=32)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    emit(probe(args.run_dir, args.checkpoint, sequences=args.sequences, horizon=args.horizon), args.out)


if __name__ == "__main__":
    main()
