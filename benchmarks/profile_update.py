"""Where one training update's time goes: each component jitted on its own and timed in turn, with XLA's FLOP count.

    .venv/bin/python benchmarks/profile_update.py --env PRN --preset mamba [--set imag_starts=64] [--trace DIR]

Components (each one compiled call, the same arrays every time; rounds interleave them so that machine load hits
them alike): the world-model loss (forward only), the world-model loss and its gradient, the actor's imagination
and loss, the same with its gradient, the critic loss and its gradient, and the whole `train_step` (the three
gradients, three Adam steps, the slow critic). The actor and critic pieces start from the posterior of the same
batch, as in `train_step`. `gflop` is XLA's cost analysis of the compiled call; `gflop_per_s` what it sustained.
Writes benchmarks/results/profile_ENV_PRESET.json (or --out). With --trace DIR, also records a `jax.profiler`
trace of three whole updates (TensorBoard's profile plugin reads DIR; DIR/**/perfetto_trace.json.gz opens in
ui.perfetto.dev). docs/profiling.md says how to read both.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.bench import random_batch
from mamba_rl.config import make_config, parse_overrides
from mamba_rl.dreamer.agent import DreamerAgent, actor_loss_kwargs, critic_loss_kwargs, world_model_loss_kwargs
from mamba_rl.dreamer.actor_critic import actor_loss, critic_loss
from mamba_rl.dreamer.rssm import LatentState
from mamba_rl.dreamer.world_model import gather_time, sample_indices, world_model_loss
from mamba_rl.run_setup import make_env

RESULTS = Path(__file__).resolve().parent / "results"


def components(agent: DreamerAgent, state, batch, key):
    """name -> (jitted function, its arguments): the pieces of `DreamerAgent._train_step`, one by one."""
    c = agent.config
    sg = jax.lax.stop_gradient

    def wm_loss(params):
        return world_model_loss(agent.world_model(params), batch, key, **world_model_loss_kwargs(c))

    def wm_grad(params):
        return jax.value_and_grad(wm_loss, has_aux=True)(params)

    _, (posterior, _) = jax.jit(wm_loss)(state.world_model)
    index = sample_indices(key, batch.mask, c.imag_starts)  # [B, M]
    flat = lambda x: sg(gather_time(x, index)).reshape(-1, *x.shape[2:])  # noqa: E731  [B*M, ...]
    start = LatentState(flat(posterior.deter), flat(posterior.stoch))
    start_cont = 1.0 - flat(batch.is_terminal).astype(jnp.float32)

    def behaviour_loss(actor_params, wm_params, critic_params):
        return actor_loss(agent.actor(actor_params), agent.world_model(sg(wm_params)), agent.critic(critic_params),
                          state.return_norm, start, start_cont, key, **actor_loss_kwargs(c, agent.discrete))

    def behaviour_grad(actor_params, wm_params, critic_params):
        return jax.value_and_grad(behaviour_loss, has_aux=True)(actor_params, wm_params, critic_params)

    _, (traj, returns, _, _) = jax.jit(behaviour_loss)(state.actor, state.world_model, state.critic)

    def value_grad(critic_params, slow_params):
        return jax.value_and_grad(lambda p: critic_loss(agent.critic(p), agent.critic(slow_params), traj.feat,
                                                        returns, traj.weight, **critic_loss_kwargs(c)),
                                  has_aux=True)(critic_params)

    behaviour_args = (state.actor, state.world_model, state.critic)
    return {"world model: loss": (jax.jit(wm_loss), (state.world_model,)),
            "world model: loss + gradient": (jax.jit(wm_grad), (state.world_model,)),
            "actor: imagination + loss": (jax.jit(behaviour_loss), behaviour_args),
            "actor: imagination + loss + gradient": (jax.jit(behaviour_grad), behaviour_args),
            "critic: loss + gradient": (jax.jit(value_grad), (state.critic, state.slow_critic)),
            "whole update (train_step)": (jax.jit(agent._train_step), (state, batch, key))}


def summarise_trace(trace_dir: Path, fn, fn_args, updates: int, top: int = 12) -> dict:
    """Seconds per update by HLO op from the trace's perfetto file, split into ops inside a `while` loop (the
    world-model scan and its reverse) and the rest, the top ops named with their `op_name` from the compiled HLO."""
    import gzip
    import re
    from collections import Counter

    path = max(trace_dir.glob("plugins/profile/*/perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    events = json.loads(gzip.open(path).read())["traceEvents"]
    seconds, calls = Counter(), Counter()
    for event in events:
        if event.get("ph") == "X" and event.get("args", {}).get("hlo_module") == "jit__train_step":
            seconds[event["name"]] += event["dur"] / 1e6 / updates
            calls[event["name"]] += 1
    op_names = dict(re.findall(r'%([\w.-]+) = [^\n]*?metadata=\{op_name="([^"]*)"', fn.lower(*fn_args).compile().as_text()))
    in_loop = {name for name in seconds if "/while/" in op_names.get(name, "")}
    rows = [{"op": name, "s_per_update": value, "calls_per_update": calls[name] / updates,
             "op_name": op_names.get(name, "")} for name, value in seconds.most_common(top)]
    return {"trace": str(path), "op_seconds_per_update": sum(seconds.values()),
            "in_while_loops_s": sum(seconds[n] for n in in_loop),
            "elsewhere_s": sum(v for n, v in seconds.items() if n not in in_loop), "top_ops": rows}


def gflop(fn, args) -> float | None:
    analysis = fn.lower(*args).compile().cost_analysis()
    if isinstance(analysis, list):  # older JAX: one dict per computation
        analysis = analysis[0] if analysis else {}
    flops = (analysis or {}).get("flops")
    return None if flops is None or flops < 0 else float(flops) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PRN")
    parser.add_argument("--preset", default="mamba")
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", default=None, help="JSON to write (default benchmarks/results/profile_ENV_PRESET.json)")
    parser.add_argument("--trace", default=None, metavar="DIR", help="also write a jax.profiler trace to DIR")
    args = parser.parse_args()

    overrides = parse_overrides(args.set)
    config = make_config(args.preset, args.env, overrides)
    env = make_env(config, 1, 0)
    agent = DreamerAgent(config, env.obs_dim, env.action_dim, env.discrete)
    batch = random_batch(env, config.batch_size, env.meta_episode_length + 1, np.random.default_rng(0))
    env.close()
    state = agent.init_state()
    pieces = components(agent, state, batch, jax.random.PRNGKey(0))
    rows = {}
    for name, (fn, fn_args) in pieces.items():
        start = time.perf_counter()
        jax.block_until_ready(fn(*fn_args))
        rows[name] = {"compile_and_first_call_s": time.perf_counter() - start, "gflop": gflop(fn, fn_args),
                      "times_s": []}
        print(f"compiled {name} ({rows[name]['compile_and_first_call_s']:.1f} s)", flush=True)
    for _ in range(args.rounds):
        for name, (fn, fn_args) in pieces.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(*fn_args))
            rows[name]["times_s"].append(time.perf_counter() - start)
    print(f"\n{'component':40s} {'median s':>9s} {'GFLOP':>8s} {'GFLOP/s':>8s}")
    for name, row in rows.items():
        row["median_s"] = float(np.median(row["times_s"]))
        row["gflop_per_s"] = None if row["gflop"] is None else row["gflop"] / row["median_s"]
        flop_text = "-" if row["gflop"] is None else f"{row['gflop']:8.1f} {row['gflop_per_s']:8.1f}"
        print(f"{name:40s} {row['median_s']:9.3f} {flop_text}")
    result = {"env_id": args.env, "preset": args.preset, "overrides": overrides, "rounds": args.rounds,
              "batch_size": config.batch_size, "sequence_length": int(batch.mask.shape[1]),
              "imag_starts": config.imag_starts, "imag_horizon": config.imag_horizon, "wm_indices": config.wm_indices,
              "components": rows,
              "machine": {"platform": platform.platform(), "jax": jax.__version__,
                          "devices": [str(d) for d in jax.devices()], "date": time.strftime("%Y-%m-%d %H:%M")}}
    out = Path(args.out) if args.out else RESULTS / f"profile_{args.env}_{args.preset}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"written to {out}")
    if args.trace:
        whole, whole_args = pieces["whole update (train_step)"]
        with jax.profiler.trace(args.trace, create_perfetto_trace=True):
            for _ in range(3):
                jax.block_until_ready(whole(*whole_args))
        summary = summarise_trace(Path(args.trace), whole, whole_args, updates=3)
        print(f"trace of 3 updates in {args.trace} (tensorboard --logdir {args.trace}, or perfetto_trace.json.gz "
              f"in ui.perfetto.dev); per update: ops {summary['op_seconds_per_update']:.2f} s (summed over threads), "
              f"in the scans {summary['in_while_loops_s']:.2f} s, elsewhere {summary['elsewhere_s']:.2f} s")
        for row in summary["top_ops"]:
            print(f"  {row['s_per_update']:.3f} s  {row['calls_per_update']:5.0f} calls  {row['op']:24s} {row['op_name']}")
        result["trace"] = summary
        out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
