"""A checkout of the paper's code made runnable: its interpreter, a patched copy, its config and agent, a logger.

Used on both sides: under mamba-rl's interpreter (`mamba_rl.reference_code.reference_checkout`) to make sure the
reference's interpreter exists, to write the patched copy and to start a script under that interpreter with the
copy on its PYTHONPATH (`child_environment`); and under the reference's interpreter (`import reference_checkout`,
found through that PYTHONPATH or beside the script) to read the reference's config and build its agent. The module
level is the standard library only; torch and ruamel.yaml are imported where the reference's side needs them.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REFERENCE_PACKAGES = ["torch==2.13.0", "numpy", "ruamel.yaml", "gym==0.23.1", "opencv-python-headless",
                      "pillow", "matplotlib", "shapely"]  # the last three: Escape Room's env
REFERENCE_IMPORTS = "import torch, numpy, ruamel.yaml, gym, cv2, PIL, matplotlib, shapely"
CONFIG_SECTIONS = ("defaults", "halfcircle")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

# Text patches applied to the copy (never to the checkout): (file, original, replacement, reason).
PATCHES = [
    ("tools.py", "import wandb\n", "wandb = None  # reference_run: wandb off\n",
     "wandb off: the module-level import goes; the driver passes its own JSON-lines logger, so the wandb "
     "calls in tools.Logger are never reached"),
    ("tools.py", "    random = np.random.RandomState(seed)\n",
     "    random = seed if isinstance(seed, np.random.RandomState) else np.random.RandomState(seed)\n",
     "sample_episodes accepts a RandomState, so that the replay sampler's RNG can be checkpointed; the driver "
     "passes RandomState(0), the stream of the reference's default seed=0"),
]


# ---------------------------------------------------------------------------------------------------------
# mamba-rl's side: the interpreter, the patched copy, the environment of a script run under the reference
# ---------------------------------------------------------------------------------------------------------

def has_reference_packages(python: str) -> bool:
    return subprocess.run([python, "-c", REFERENCE_IMPORTS], capture_output=True).returncode == 0


def ensure_interpreter(requested: str | None, default_venv: Path) -> str:
    """`requested` if it has the reference's packages (a ValueError if not), else the Python of `default_venv`,
    created and filled on first use."""
    if requested:
        if not has_reference_packages(requested):
            raise ValueError(f"{requested} cannot `{REFERENCE_IMPORTS}`; install {' '.join(REFERENCE_PACKAGES)} "
                             f"into it")
        return requested
    python = default_venv / "bin" / "python"
    if not python.exists():
        print(f"creating {default_venv}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(default_venv)], check=True)
    if not has_reference_packages(str(python)):
        # torch==2.13.0 resolves to the CPU wheel kept on this kind of machine; a bare `torch` would not
        subprocess.run([str(python), "-m", "pip", "install", *REFERENCE_PACKAGES], check=True)
    return str(python)


def prepare_reference_copy(reference_dir: Path, target: Path, extra_patches=()) -> Path:
    """Copy the checkout's Python files, configs.yaml and envs/ to `target` (emptied first) and apply PATCHES and
    `extra_patches` there; a ValueError when `reference_dir` is not a checkout or a patch target is not found."""
    if not (reference_dir / "dreamer.py").exists() or not (reference_dir / "configs.yaml").exists():
        raise ValueError(f"{reference_dir} does not look like a checkout of zoharri/mamba (no dreamer.py / "
                         f"configs.yaml)")
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for item in reference_dir.iterdir():
        if item.suffix == ".py" or item.name in ("configs.yaml", "LICENSE"):
            shutil.copy2(item, target / item.name)
    shutil.copytree(reference_dir / "envs", target / "envs")
    for filename, original, replacement, _ in [*PATCHES, *extra_patches]:
        path = target / filename
        text = path.read_text()
        if text.count(original) != 1:
            raise ValueError(f"{reference_dir}: patch target not found exactly once in {filename}: {original!r}")
        path.write_text(text.replace(original, replacement))
    return target


def child_environment(reference_copy: Path, threads: int) -> dict[str, str]:
    """The environment of a script run under the reference's interpreter: the patched copy and this module's folder
    first on PYTHONPATH (so `import dreamer` and `import reference_checkout` work there), `threads` for the thread
    pools, unbuffered output."""
    path = [str(reference_copy), str(Path(__file__).resolve().parent)]
    if os.environ.get("PYTHONPATH"):
        path.append(os.environ["PYTHONPATH"])
    return {**os.environ, "PYTHONPATH": os.pathsep.join(path), "PYTHONUNBUFFERED": "1",
            **{name: str(threads) for name in THREAD_VARIABLES}}


# ---------------------------------------------------------------------------------------------------------
# the reference's side: its modules, config and agent
# ---------------------------------------------------------------------------------------------------------

def import_reference():
    """The reference's `dreamer`, `parallel` and `tools` modules, from the patched copy on PYTHONPATH (so only
    under `child_environment`)."""
    return tuple(importlib.import_module(name) for name in ("dreamer", "parallel", "tools"))


class JsonLinesLogger:
    """Stands in for tools.Logger: the same `step` bookkeeping, scalars appended to a JSON-lines file."""

    def __init__(self, step: int, action_repeat: int, path: Path):
        self.step = step
        self._action_repeat = action_repeat
        self._path = path
        self._pending: dict = {}
        self.last_written: dict = {}

    def get_agent_frames(self) -> int:
        return self.step // self._action_repeat

    def scalar(self, name, value) -> None:
        self._pending[name] = value

    def image(self, name, value) -> None:
        pass

    def video(self, name, value) -> None:
        pass

    def write(self, fps=False) -> None:
        if not self._pending:
            return
        row = {"reference_logged_steps": int(self.step)}
        for name, value in self._pending.items():
            try:
                row[name] = float(value)
            except (TypeError, ValueError):
                row[name] = str(value)
        with self._path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        self.last_written = row
        self._pending = {}


def merge_config(base: dict, update: dict) -> None:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merge_config(base[key], value)
        else:
            base[key] = value


def build_config(src: Path, tools, args, out: Path, sections_used=CONFIG_SECTIONS, task="halfcircle_prn",
                 overrides: dict | None = None) -> argparse.Namespace:
    """The reference's config for `sections_used` (merged in order, then `overrides`), as its dreamer.py makes it."""
    from ruamel.yaml import YAML  # the reference's interpreter has it, mamba-rl's need not

    sections = YAML(typ="safe", pure=True).load((src / "configs.yaml").read_text())
    merged: dict = {}
    for name in sections_used:
        merge_config(merged, sections[name])
    merge_config(merged, overrides or {})
    # what dreamer.py's argparse makes of each default
    config = argparse.Namespace(**{key: tools.args_type(value)(value) for key, value in merged.items()})

    # the rewrites of dreamer.py: main
    if config.all_layers != 0:
        config.reward_layers = config.cont_layers = config.all_layers
        config.value_layers = config.actor_layers = config.all_layers
    config.decoder["input_reward"] = config.meta_learning
    config.encoder["input_reward"] = config.meta_learning
    if config.mamba_context:
        config.batch_length = config.num_meta_episodes * config.max_episode_length
    config.sample_first = config.mamba_context
    config.steps //= config.action_repeat
    config.log_every //= config.action_repeat
    config.time_limit //= config.action_repeat

    config.task = task
    config.device = "cpu"
    config.seed = args.seed
    config.logdir = out
    config.traindir = out / "train_eps"
    config.evaldir = out / "eval_eps"
    if getattr(args, "prefill_episodes", None) is not None:
        config.prefill = args.prefill_episodes
    return config


def random_agent(tools, action_space, num_envs: int):
    """The reference's prefill policy for `num_envs` envs, as its dreamer.py main builds it: one-hot uniform
    actions for a discrete action space, uniform in [low, high] otherwise."""
    import torch  # only under the reference's interpreter
    from torch import distributions as torchd  # likewise

    if hasattr(action_space, "discrete"):  # as dreamer.py: main tells them apart
        actor = tools.OneHotDist(torch.zeros(num_envs, action_space.shape[0]))
    else:
        actor = torchd.independent.Independent(
            torchd.uniform.Uniform(torch.Tensor(action_space.low).repeat(num_envs, 1),
                                   torch.Tensor(action_space.high).repeat(num_envs, 1)), 1)

    def act(obs, done, state):
        action = actor.sample()
        return {"action": action, "logprob": actor.log_prob(action)}, None

    return act


def build_agent(dreamer, tools, config, logger, helper_env, train_eps, dataset_rng):
    acts = helper_env.action_space
    config.num_actions = acts.n if hasattr(acts, "n") else acts.shape[0]
    train_dataset = tools.from_generator(
        tools.sample_episodes(train_eps, config.batch_length, seed=dataset_rng, sample_first=config.sample_first),
        config.batch_size)
    agent = dreamer.Dreamer(helper_env.observation_space, acts, config, logger, train_dataset).to(config.device)
    agent.requires_grad_(requires_grad=False)
    return agent
