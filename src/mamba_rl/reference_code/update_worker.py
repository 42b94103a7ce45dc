"""Time the paper's own code's training update (`dreamer.Dreamer._train`): the reference side of
`mamba-rl bench --reference-dir`.

A script run by its path under the reference's interpreter (torch, gym 0.23), never imported by mamba-rl: `timing.py`
starts it once per environment with the patched copy of the checkout on its PYTHONPATH
(`reference_checkout.child_environment`) and drives it over stdin / stdout, so that the two implementations' updates
alternate in one run on one machine:

    PYTHON update_worker.py --reference-src COPY --section halfcircle --task halfcircle_prn \\
        [--set num_meta_episodes=2 ...]

It builds the reference's agent from its config section (merged over `defaults`, with `dreamer.py: main`'s
rewrites), fills a replay with `--prefill` random meta-episodes collected by the reference's own collector
(`tools.simulate`), runs one warm-up update, and prints `READY {json}`. Each stdin line `N` then runs N updates, each
on a fresh batch from the reference's sampler (drawn before the clock starts, as the batch of mamba-rl's side is),
and prints `TIMES [seconds, ...]`; `quit` or end of input stops it. Every other line it prints is the reference's own
output and carries no prefix.
"""

from __future__ import annotations

import argparse
import ast
import collections
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import reference_checkout  # beside this file


def parse_sets(pairs: list[str]) -> dict:
    overrides = {}
    for pair in pairs:
        key, value = pair.split("=", 1)
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference-src", required=True, help="the patched copy of the checkout (on PYTHONPATH)")
    parser.add_argument("--section", required=True, help="config section of configs.yaml, e.g. halfcircle")
    parser.add_argument("--task", required=True, help="the reference's task name, e.g. halfcircle_prn, rooms_3")
    parser.add_argument("--set", action="append", default=[], help="config override key=value (Python literal)")
    parser.add_argument("--prefill", type=int, default=20, help="random meta-episodes in the replay")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    dreamer, parallel, tools = reference_checkout.import_reference()  # first, so that a broken copy is what fails
    import numpy as np  # after the reference's modules (which import it too), for the reason above
    import torch  # likewise

    warnings.filterwarnings("ignore", category=FutureWarning, message=r".*torch\.cuda\.amp.*")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    with tempfile.TemporaryDirectory(prefix="reference_update_") as tmp:
        tmp = Path(tmp)
        config = reference_checkout.build_config(
            Path(args.reference_src), tools, args, tmp / "run", sections_used=("defaults", args.section),
            task=args.task, overrides=parse_sets(args.set))
        config.traindir = tmp / "run" / "train_eps"
        config.traindir.mkdir(parents=True)
        logger = reference_checkout.JsonLinesLogger(0, config.action_repeat, tmp / "log.jsonl")
        helper_env = dreamer.make_env(config, "train")
        envs = [parallel.Damy(dreamer.make_env(config, "train")) for _ in range(config.envs)]
        random_agent = reference_checkout.random_agent(tools, helper_env.action_space, config.envs)
        train_eps = collections.OrderedDict()
        tasks = [helper_env.sample_task() for _ in range(args.prefill)]
        tools.simulate(random_agent, envs, tasks, train_eps, config.traindir, logger, is_eval=False,
                       limit=config.dataset_size, num_meta_episodes=config.num_meta_episodes)
        agent = reference_checkout.build_agent(dreamer, tools, config, logger, helper_env, train_eps,
                                               np.random.RandomState(0))
        start = time.perf_counter()
        agent._train(next(agent._dataset))
        warmup_s = time.perf_counter() - start
        info = {"section": args.section, "task": args.task, "overrides": parse_sets(args.set),
                "batch_size": config.batch_size, "batch_length": config.batch_length,
                "wm_horizon": int(agent._wm_horizon) if config.mamba_context else config.batch_length,
                "behavior_batch_length": config.behavior_batch_length, "imag_horizon": config.imag_horizon,
                "reconstruction_window": config.reconstruction_window, "num_meta_episodes": config.num_meta_episodes,
                "max_episode_length": config.max_episode_length, "torch": torch.__version__,
                "threads": torch.get_num_threads(), "compile": bool(config.compile), "warmup_s": warmup_s,
                "episodes_in_replay": len(train_eps)}
        print("READY " + json.dumps(info), flush=True)
        for line in sys.stdin:
            if line.strip() in ("", "quit"):
                break
            times = []
            for _ in range(int(line)):
                batch = next(agent._dataset)
                start = time.perf_counter()
                agent._train(batch)
                times.append(time.perf_counter() - start)
            print("TIMES " + json.dumps(times), flush=True)


if __name__ == "__main__":
    main()
