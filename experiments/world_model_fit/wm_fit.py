"""How fast does a world model learn PRN's sparse reward per update? Ours and the reference's, on the same data.

    .venv/bin/python experiments/world_model_fit/wm_fit.py --out results/wm_fit --updates 600 --eval-every 50 \\
        [--set reconstruction_window=0 ...] [--name label] \\
        [--reference-dir /path/to/mamba --python /path/to/torch/python]

The agent's learning on PRN hinges on the world model: imagination only sees a reward the reward head
predicts. This benchmark takes the agent out of the loop. It collects a fixed replay of random-policy PRN
meta-episodes (the data the agent has at the start: uniform actions, as the prefill), draws one fixed sequence
of training batches (B whole meta-episodes each), and trains only the world model on it, reading out every
--eval-every updates on held-out rewarded meta-episodes:

- `post_reward_at_hits`: the reward head on the posterior at the rewarded steps (the reward is part of the
  observation, so a model that reads its input gets this right);
- `prior_reward_at_hits`: the reward head on the prior's mode at those steps (what imagination sees: only
  predictable where the goal was found before in the meta-episode);
- the same two elsewhere, and the fraction of rewarded steps predicted above half their real reward.

With --reference-dir it then trains the reference's `models.py: WorldModel` (its `halfcircle` config, built by
`mamba_rl.reference_code.reference_checkout` from a patched copy in OUT/reference_src, as
calibration/reference_run.py builds it) on exactly the same batches, converted to its keys (`state`, `reward`,
`time_step`, ...), in the reference's interpreter, and writes its rows beside ours. Our model trains with the
`mamba` preset on PRN and any --set overrides, which name the run (or --name).

Results: OUT/data.npz (the replay and the batch order, made by the first run in OUT), OUT/curves.json
({name: [rows]}, one entry per run, updated at every read-out).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
HELD_OUT = 16  # held-out rewarded meta-episodes for the read-out


def add_curve(out: Path, name: str, rows: list[dict]) -> None:
    """OUT/curves.json with `name`'s rows, replaced whole (a reader never sees half a file)."""
    path = out / "curves.json"
    curves = json.loads(path.read_text()) if path.exists() else {}
    curves[name] = rows
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(curves, indent=1))
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------------------
# data: random-policy meta-episodes of the project's PRN, and the batch order
# ---------------------------------------------------------------------------------------------------------

def collect(episodes: int, seed: int) -> dict[str, np.ndarray]:
    """`episodes` whole meta-episodes with uniform random actions -> arrays [N, T, ...]."""
    from mamba_rl.config import make_config
    from mamba_rl.run_setup import make_env

    config = make_config("mamba", "PRN")
    env = make_env(config, 50, seed)
    rng = np.random.default_rng(seed)
    obs = env.reset()
    is_first = np.ones(env.num_envs, bool)
    running = [[] for _ in range(env.num_envs)]
    done: list[dict] = []
    action = np.zeros((env.num_envs, env.action_dim), np.float32)
    reward = np.zeros(env.num_envs, np.float32)
    terminal = np.zeros(env.num_envs, bool)
    while len(done) < episodes:
        for i in range(env.num_envs):
            if is_first[i]:
                running[i] = []
                action[i] = 0.0  # the action that led to obs is zero at is_first
            running[i].append((obs[i].copy(), action[i].copy(), 0.0 if is_first[i] else reward[i], is_first[i],
                               terminal[i] and not is_first[i]))
        action = rng.uniform(-1.0, 1.0, action.shape).astype(np.float32)
        step = env.step(action)
        for i in np.flatnonzero(step.is_first):  # env i finished a meta-episode and reset
            steps = running[i]
            done.append({key: np.stack([s[k] for s in steps]) for k, key in
                         enumerate(("obs", "action", "reward", "is_first", "is_terminal"))})
        obs, is_first, reward, terminal = step.obs, step.is_first, step.reward, step.is_terminal
    env.close()
    length = min(len(e["reward"]) for e in done)
    return {key: np.stack([e[key][:length] for e in done[:episodes]]) for key in done[0]}


def make_data(out: Path, train_episodes: int, updates: int, batch: int, seed: int) -> Path:
    path = out / "data.npz"
    if path.exists():
        planned = len(np.load(path)["order"])
        if planned < updates:
            sys.exit(f"{path} holds a batch order for {planned} updates, fewer than --updates {updates}: use "
                     f"--updates {planned} or less, or another --out (which collects new data)")
        return path
    data = collect(train_episodes + 200, seed)
    hits = data["reward"].max(-1) > 0
    held = np.flatnonzero(hits)[-HELD_OUT:]
    train = np.setdiff1d(np.arange(len(hits)), held)[:train_episodes]
    order = np.random.default_rng(seed + 1).integers(0, len(train), (updates, batch))
    np.savez_compressed(path, **{f"train_{k}": v[train] for k, v in data.items()},
                        **{f"held_{k}": v[held] for k, v in data.items()}, order=order)
    print(f"data: {len(train)} train meta-episodes ({hits[train].mean():.0%} with a reward, "
          f"{(data['reward'][train] > 0).mean():.2%} of steps rewarded), {len(held)} held out, -> {path}")
    return path


def fit(out: Path, name: str, updates: int, eval_every: int, train_one, predict, real) -> None:
    """train_one(u) does update u; predict() -> (posterior, prior) reward means [N, T] on the held-out set.
    Each read-out row is added to OUT/curves.json as it comes, so a run stopped early keeps its rows."""
    rows, start = [], time.time()
    for u in range(updates + 1):
        if u % eval_every == 0:
            post, prior = predict()
            rows.append({"updates": u, "seconds": round(time.time() - start, 1), **readout(post, prior, real)})
            print(json.dumps(rows[-1]), flush=True)
            add_curve(out, name, rows)
        if u < updates:
            train_one(u)


def readout(post_reward, prior_reward, real) -> dict:
    hit = real > 0
    return {"post_reward_at_hits": float(post_reward[hit].mean()),
            "post_reward_elsewhere": float(post_reward[~hit].mean()),
            "prior_reward_at_hits": float(prior_reward[hit].mean()),
            "prior_reward_elsewhere": float(prior_reward[~hit].mean()),
            "post_hits_above_half": float((post_reward[hit] > 0.5 * real[hit]).mean()),
            "prior_hits_above_half": float((prior_reward[hit] > 0.5 * real[hit]).mean())}


# ---------------------------------------------------------------------------------------------------------
# ours
# ---------------------------------------------------------------------------------------------------------

def train_ours(out: Path, name: str, data_path: Path, overrides: list[str], eval_every: int, updates: int) -> None:
    import jax
    import jax.numpy as jnp
    import optax

    from mamba_rl.config import make_config, parse_overrides
    from mamba_rl.dreamer.agent import DreamerAgent, world_model_loss_kwargs
    from mamba_rl.dreamer.dists import symexp, twohot_bins
    from mamba_rl.dreamer.rssm import LatentState, features
    from mamba_rl.dreamer.world_model import Batch, world_model_loss

    config = make_config("mamba", "PRN", parse_overrides(overrides))
    data = dict(np.load(data_path))
    obs_dim, action_dim = data["train_obs"].shape[-1], data["train_action"].shape[-1]
    agent = DreamerAgent(config, obs_dim, action_dim, discrete=False)
    state = agent.init_state()
    learner = {"params": state.world_model, "opt": state.world_model_opt, "key": jax.random.PRNGKey(config.seed)}

    def to_batch(prefix: str, rows) -> Batch:
        pick = lambda key: jnp.asarray(data[f"{prefix}_{key}"][rows])  # noqa: E731
        return Batch(pick("obs"), pick("action"), pick("reward"), pick("is_first"), pick("is_terminal"),
                     jnp.ones(pick("reward").shape, jnp.float32))

    loss_kwargs = world_model_loss_kwargs(config)

    @jax.jit
    def update(params, opt, batch, key):
        loss_fn = lambda p: world_model_loss(agent.world_model(p), batch, key, **loss_kwargs)[0]  # noqa: E731
        grads = jax.grad(loss_fn)(params)
        updates_, opt = agent.wm_tx.update(grads, opt, params)
        return optax.apply_updates(params, updates_), opt

    bins = twohot_bins(config.bins)
    mean_of = lambda logits: symexp(jnp.sum(jax.nn.softmax(logits, -1) * bins, -1))  # noqa: E731

    @jax.jit
    def predict(params, batch):
        model = agent.world_model(params)
        states, _ = model.rssm.observe(model.encoder(batch.obs), batch.action, batch.is_first,
                                       jax.random.PRNGKey(0))
        prior = jax.nn.one_hot(jnp.argmax(model.rssm.prior_log_probs(states.deter), -1), config.classes)
        return (mean_of(model.reward_logits(features(states))),
                mean_of(model.reward_logits(features(LatentState(states.deter, prior)))))

    held = to_batch("held", slice(None))

    def train_one(u: int) -> None:
        learner["key"], key = jax.random.split(learner["key"])
        learner["params"], learner["opt"] = update(learner["params"], learner["opt"],
                                                   to_batch("train", data["order"][u]), key)

    fit(out, name, updates, eval_every, train_one,
        lambda: tuple(np.asarray(x) for x in predict(learner["params"], held)), data["held_reward"])


# ---------------------------------------------------------------------------------------------------------
# the reference (runs under its own interpreter)
# ---------------------------------------------------------------------------------------------------------

def to_reference_keys(data: dict, prefix: str, rows) -> dict:
    obs = data[f"{prefix}_obs"][rows]  # [B, T, 4] = [x, y, last reward, t / H]
    terminal = data[f"{prefix}_is_terminal"][rows].astype(np.float32)
    return {"state": obs[..., :2], "reward": data[f"{prefix}_reward"][rows], "time_step": obs[..., 3],
            "action": data[f"{prefix}_action"][rows], "is_first": data[f"{prefix}_is_first"][rows].astype(np.float32),
            "is_terminal": terminal, "discount": 1.0 - terminal}


def train_reference(args, data_path: Path, eval_every: int, updates: int) -> None:
    import warnings

    import torch

    warnings.filterwarnings("ignore", category=FutureWarning, message=r".*torch\.cuda\.amp.*")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    np.random.seed(0)
    out = Path(args.out).resolve()
    args.seed, args.prefill_episodes = 0, None
    # the package's helpers, on PYTHONPATH beside the patched copy: mamba_rl is not installed under this interpreter
    import reference_checkout

    dreamer, _, tools = reference_checkout.import_reference()
    config = reference_checkout.build_config(Path(args.reference_src), tools, args, out)
    logger = reference_checkout.JsonLinesLogger(0, config.action_repeat, Path(os.devnull))
    agent = reference_checkout.build_agent(dreamer, tools, config, logger, dreamer.make_env(config, "eval"), {}, None)
    wm = agent._wm
    data = dict(np.load(data_path))
    held = to_reference_keys(data, "held", slice(None))

    def predict():
        with torch.no_grad():
            d = wm.preprocess(held)
            post, prior = wm.dynamics.observe(wm.encoder(d), d["action"], d["is_first"])
            prior_mode = dict(prior)
            logit = prior["logit"]
            prior_mode["stoch"] = torch.nn.functional.one_hot(logit.argmax(-1), logit.shape[-1]).float()
            head = wm.heads["reward"]
            return (head(wm.dynamics.get_feat(post)).mode()[..., 0].numpy(),
                    head(wm.dynamics.get_feat(prior_mode)).mode()[..., 0].numpy())

    fit(out, "reference", updates, eval_every,
        lambda u: wm._train(to_reference_keys(data, "train", data["order"][u])), predict, data["held_reward"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/wm_fit"))
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--eval-every", type=int, default=50)
    parser.add_argument("--train-episodes", type=int, default=500, help="random-policy meta-episodes replayed")
    parser.add_argument("--batch", type=int, default=16, help="meta-episodes per batch (the reference's 16)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of our config")
    parser.add_argument("--name", default=None, help="curve name (default: 'ours' + the overrides)")
    parser.add_argument("--skip-ours", action="store_true", help="only the reference")
    parser.add_argument("--reference-dir", default=None, help="also train the reference's world model")
    parser.add_argument("--python", default=None,
                        help="the reference's interpreter (default: .venv-reference, as calibration/reference_run.py)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reference-driver", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--reference-src", default=None, help=argparse.SUPPRESS)  # the driver's patched copy
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.reference_driver:
        train_reference(args, args.out / "data.npz", args.eval_every, args.updates)
        return
    data_path = make_data(args.out, args.train_episodes, args.updates, args.batch, args.seed)
    if not args.skip_ours:
        name = args.name or " ".join(["ours", *args.set])
        train_ours(args.out, name, data_path, args.set, args.eval_every, args.updates)
    if args.reference_dir:
        # this side only: the driver runs under the reference's interpreter, which has no mamba_rl
        from mamba_rl.reference_code.reference_checkout import (child_environment, ensure_interpreter,
                                                                prepare_reference_copy)

        python = ensure_interpreter(args.python, REPO_ROOT / ".venv-reference")
        src = prepare_reference_copy(Path(args.reference_dir).resolve(), args.out.resolve() / "reference_src")
        subprocess.run([python, __file__, "--reference-driver", "--out", str(args.out), "--updates",
                        str(args.updates), "--eval-every", str(args.eval_every), "--threads", str(args.threads),
                        "--reference-dir", args.reference_dir, "--reference-src", str(src)], check=True,
                       env=child_environment(src, args.threads))


if __name__ == "__main__":
    main()
