"""The image update's memory without running it: XLA's `memory_analysis()` of the compiled training update of an
image env (default VisualReacher, `mamba` preset) at a given sequence length (world-model horizon + 1).

    MUJOCO_GL=egl .venv/bin/python benchmarks/image_update_memory.py --length 601 --set conv_chunk=0
    MUJOCO_GL=egl .venv/bin/python benchmarks/image_update_memory.py --length 601 --out results/image_memory.json

Compiles only (about a minute on 2 cores): the temporaries XLA preallocates for one update, the arguments (the
state and the batch) and the outputs, in GB. Writes them as JSON with --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import make_config, parse_overrides
from mamba_rl.dreamer.agent import DreamerAgent
from mamba_rl.dreamer.world_model import Batch
from mamba_rl.run_setup import make_env


def image_batch(env, batch_size: int, length: int) -> Batch:
    """A zero batch with an image env's shapes (contents do not change the memory)."""
    is_first = np.zeros((batch_size, length), bool)
    is_first[:, 0] = True
    obs = {"vector": jnp.zeros((batch_size, length, env.obs_dim), jnp.float32),
           "image": jnp.zeros((batch_size, length, *env.image_shape), jnp.uint8)}
    return Batch(obs=obs, action=jnp.zeros((batch_size, length, env.action_dim)),
                 reward=jnp.zeros((batch_size, length)), is_first=jnp.asarray(is_first),
                 is_terminal=jnp.zeros((batch_size, length), bool), mask=jnp.ones((batch_size, length)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="VisualReacher")
    parser.add_argument("--preset", default="mamba")
    parser.add_argument("--length", type=int, default=601, help="sequence length of the batch (horizon + 1)")
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument("--out", default=None, help="JSON file to write")
    args = parser.parse_args()
    config = make_config(args.preset, args.env, parse_overrides(args.set))
    env = make_env(config, 1, 0)
    if env.image_shape is None:
        raise SystemExit(f"{args.env} has no image observations")
    agent = DreamerAgent(config, env.obs_dim, env.action_dim, env.discrete, env.image_shape)
    batch = image_batch(env, config.batch_size, args.length)
    env.close()
    start = time.perf_counter()
    compiled = agent.train_step.lower(agent.init_state(), batch, jax.random.PRNGKey(0)).compile()
    memory = compiled.memory_analysis()
    result = {"env": args.env, "preset": args.preset, "length": args.length, "overrides": args.set,
              "batch_size": config.batch_size, "conv_chunk": config.conv_chunk,
              "temp_gb": memory.temp_size_in_bytes / 1e9, "argument_gb": memory.argument_size_in_bytes / 1e9,
              "output_gb": memory.output_size_in_bytes / 1e9, "compile_s": time.perf_counter() - start}
    print(json.dumps(result, indent=2))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
