"""Typed run configuration, named presets (MAMBA, the Dreamer baselines, ablations) and `key=value` overrides.

A `Config` is a frozen dataclass; every field carries a one-line meaning in its metadata (shown by
`mamba-rl train --help-config`). `make_config(preset, env_id, overrides)` applies, in order: the defaults below
(the DreamerV3 / MAMBA reference values; docs/mamba.md), the per-environment defaults of the reference
configs (each family's `training_defaults`, envs/families/<name>/spec.py), the preset, the preset's per-family settings (`PRESET_ENV_DEFAULTS`), then the user's overrides, and
validates the result. `load_config_file` reads overrides from a JSON or YAML file (`mamba-rl train --config`).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def _f(default: Any, meaning: str, **kw) -> Any:
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata={"help": meaning, **kw})
    return field(default=default, metadata={"help": meaning, **kw})


@dataclass(frozen=True)
class Config:
    # --- run ---
    env_id: str = _f("PRN", "environment id (see `mamba-rl envs`)")
    env_kwargs: dict = _f({}, "keyword arguments for the environment constructor (set as env_kwargs.NAME=VALUE)")
    preset: str = _f("mamba", "preset the config was built from (informational)")
    agent: str = _f("dreamer", "the agent that trains: 'dreamer' (MAMBA and the Dreamer presets) or a model-free "
                    "baseline ('rl2', 'varibad', 'hyperx': their presets set it); a baseline reads only the run "
                    "fields (env, seed, steps, evaluation, checkpoints, logging) and `baseline`",
                    choices=("dreamer", "rl2", "varibad", "hyperx"))
    baseline: dict = _f({}, "a model-free baseline's own hyperparameters by name, over its defaults and its "
                        "per-environment ones (set as baseline.NAME=VALUE, e.g. baseline.lr=3e-4, "
                        "baseline.num_tasks=64; docs/baselines.md)")
    seed: int = _f(0, "seed of every random number in the run")
    steps: int = _f(100_000, "real environment steps to train for")
    max_hours: float = _f(0.0, "a wall-clock budget beside `steps`: stop once the run has trained this many hours "
                               "(summed over resumed sessions), at the next safe point, with the final evaluation "
                               "(0: no limit; a resume may change it, as it may change `steps`)")
    num_envs: int = _f(10, "parallel environments used for collection")
    # --- observation (MAMBA change 1) ---
    reward_in_obs: bool = _f(True, "append the last reward to the observation")
    time_in_obs: bool = _f(True, "append the time step t/H to the observation")
    # --- world model ---
    deter: int = _f(512, "GRU deterministic state size")
    hidden: int = _f(64, "RSSM hidden layer size")
    stoch: int = _f(16, "number of stochastic categorical variables")
    classes: int = _f(16, "classes per stochastic variable")
    unimix: float = _f(0.01, "uniform mixture of the latent and discrete-action categoricals")
    encoder_layers: int = _f(4, "layers of the vector encoder and decoder MLPs")
    encoder_units: int = _f(512, "units of the vector encoder and decoder MLPs")
    cnn_depth: int = _f(32, "channels of the first image-encoder conv (doubling per stage, 64x64 -> 4x4; image envs)")
    conv_chunk: int = _f(512, "image frames the conv encoder / decoder take at a time, each chunk recomputed in the "
                         "backward pass (0: all B x T at once): the same values, update memory bounded by the chunk "
                         "instead of the sequence length; each chunk's forward pass runs twice (image envs)")
    compute_dtype: str = _f("float32", "matmul dtype: float32 (the MAMBA reference) or bfloat16 (DreamerV3's "
                            "default, for GPUs: slower on the 2-core CPU); parameters, norms, distributions and "
                            "losses stay float32", choices=("float32", "bfloat16"))
    init_scheme: str = _f("reference", "weight initialisation: 'reference' (the MAMBA reference's truncated-normal "
                          "fan-average over each layer's concatenated inputs, uniform fan-average outputs) or "
                          "'lecun' (LeCun-normal fan-in per input part: the earlier behaviour, for ablations)",
                          choices=("reference", "lecun"))
    reconstruction_window: int = _f(3, "local-reconstruction window w (odd; 0 = off): multi_decoder / multi_reward "
                                       "/ multi_cont heads on [latent, embedding of a neighbouring step] predict "
                                       "the step after that neighbour (reference `reconstruction_window`)")
    reconstruction_pairing: str = _f("reference", "which latent the local-reconstruction heads see: 'reference' "
                                     "(as the reference computes it: latents tiled while windows interleave, so "
                                     "most entries pair another random step's latent of the same sequence) or "
                                     "'local' (the latent of step i with the embeddings of steps i-(w-1)/2.."
                                     "i+(w-1)/2)", choices=("reference", "local"))
    kl_steps: str = _f("all", "where the KL terms are taken: 'all' steps of the sequence (the reference) or only "
                              "the L world-model indices ('indices', the earlier behaviour)",
                       choices=("all", "indices"))
    reward_head_input: str = _f("features", "what the reward head reads: 'features' ([stoch, deter], the paper) "
                                            "or 'deter' (the deterministic state only, which has not seen the "
                                            "step's observation, so the reward cannot be copied from it)",
                                choices=("features", "deter"))
    units: int = _f(128, "units of the reward, continue, actor and critic MLPs")
    head_layers: int = _f(2, "layers of the reward, continue, actor and critic MLPs")
    bins: int = _f(255, "two-hot bins of the reward and value heads")
    free_bits: float = _f(1.0, "KL free bits (nats, per step after summing over latent variables)")
    dyn_scale: float = _f(0.5, "scale of the dynamics KL loss")
    rep_scale: float = _f(0.1, "scale of the representation KL loss")
    model_lr: float = _f(1e-4, "world-model Adam learning rate")
    model_eps: float = _f(1e-8, "world-model Adam epsilon")
    model_clip: float = _f(1000.0, "world-model gradient-norm clip")
    # --- sampling (MAMBA change 2) ---
    sampling: str = _f("full", "'full': whole meta-episodes from their first step (MAMBA); 'chunks': random "
                               "sub-sequences of chunk_length (Dreamer)", choices=("full", "chunks"))
    batch_size: int = _f(16, "sequences per update (B)")
    chunk_length: int = _f(64, "sub-sequence length for sampling='chunks'")
    wm_indices: int = _f(64, "time indices per sequence at which the world-model loss is taken (L); 0 = all")
    wm_reward_indices: float = _f(0.0, "fraction of the L world-model indices drawn among the steps whose reward "
                                        "differs from the sequence's median reward (uniform among them; uniform "
                                        "over all steps in a sequence without one); 0 = all uniform (the paper)")
    imag_starts: int = _f(512, "imagination start states per sequence (sampled with replacement); 0 = all")
    # --- world-model horizon schedule (MAMBA change 3) ---
    initial_wm_horizon: int = _f(50, "encoded prefix length H' at the start of training (sampling='full')")
    wm_horizon_steps: int = _f(200_000, "env steps over which H' grows linearly to the full meta-episode; 0 = "
                                        "no schedule (full length from the start)")
    horizon_bucket: int = _f(50, "H' is rounded up to a multiple of this, so that each length compiles once")
    # --- behaviour ---
    imag_horizon: int = _f(10, "imagination horizon in states, the start included (the reference's meaning): "
                               "imag_horizon - 1 imagined transitions, actor and critic losses at the first "
                               "imag_horizon - 1 states")
    discount: float = _f(0.997, "discount")
    meta_episode_end_terminal: bool = _f(False, "store the last step of each meta-episode as terminal (continue "
                                                "target 0), so that the critic learns the value of what is left of "
                                                "the meta-episode; off: a time-limit truncation, bootstrapped past "
                                                "the end, as the reference and DreamerV3 do (not the paper when on)")
    lambda_: float = _f(0.95, "lambda of the lambda-returns")
    actor_entropy: float = _f(3e-4, "actor entropy bonus")
    actor_min_std: float = _f(0.1, "minimum std of the continuous actor")
    actor_max_std: float = _f(1.0, "maximum std of the continuous actor")
    actor_grad: str = _f("auto", "'dynamics' (backprop through the model), 'reinforce', or 'auto' (dynamics for "
                                 "continuous actions, reinforce for discrete)", choices=("auto", "dynamics", "reinforce"))
    actor_lr: float = _f(3e-5, "actor Adam learning rate")
    critic_lr: float = _f(3e-5, "critic Adam learning rate")
    ac_eps: float = _f(1e-5, "actor and critic Adam epsilon")
    ac_clip: float = _f(100.0, "actor and critic gradient-norm clip")
    retnorm_decay: float = _f(0.99, "EMA decay of the 5th / 95th return percentiles (update fraction 0.01)")
    slow_critic_fraction: float = _f(0.02, "EMA fraction of the slow critic per update")
    slow_critic_reg: float = _f(1.0, "weight of the slow-critic regulariser in the critic loss")
    scan_unroll: int = _f(1, "unroll factor of the world-model scan (a speed knob, same result)")
    # --- training loop ---
    train_ratio: float = _f(0.01, "updates per collected env step times K: after S steps, do ratio*S/K updates")
    prefill_episodes: int = _f(25, "meta-episodes collected with a random policy before training")
    pretrain_updates: int = _f(0, "updates right after the prefill (the reference's `pretrain` 100 are never run "
                                  "by its loop, so 0)")
    replay_capacity: int = _f(1_000_000, "replay capacity in env steps")
    eval_every: int = _f(30_000, "env steps between evaluations")
    eval_tasks: int = _f(100, "held-out tasks per evaluation (a fixed set, seeded apart from training)")
    checkpoint_every: int = _f(30_000, "env steps between 'latest' checkpoints (also saved at every evaluation)")
    log_every: int = _f(3_000, "env steps between metric log lines")
    tensorboard: bool = _f(True, "write TensorBoard event files beside metrics.jsonl")
    wandb: str = _f("", "Weights & Biases project to log the metrics to as well ('': off; needs the [wandb] extra)")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


FIELDS = {f.name: f for f in dataclasses.fields(Config)}
MAPPING_FIELDS = ("env_kwargs", "baseline")  # set key by key: `--set env_kwargs.NAME=VALUE`, `baseline.NAME=VALUE`


class ConfigError(ValueError):
    """A config that cannot work: names the field and the allowed values."""


PRESETS: dict[str, dict[str, Any]] = {
    # MAMBA: full meta-episodes, L random indices, horizon schedule, reward and time in the observation.
    "mamba": dict(sampling="full"),
    # Dreamer-Vanilla: DreamerV3 defaults (paper Appendix D): bigger latents and MLPs, horizon 15, chunks.
    "dreamer-vanilla": dict(sampling="chunks", deter=512, hidden=512, stoch=32, classes=32, units=512,
                            imag_horizon=15, wm_indices=0, imag_starts=0, wm_horizon_steps=0),
    # Dreamer-Tune: MAMBA's sizes with DreamerV3's random sub-sequences, no horizon schedule.
    "dreamer-tune": dict(sampling="chunks", wm_indices=0, imag_starts=0, wm_horizon_steps=0),
    "mamba-no-schedule": dict(sampling="full", wm_horizon_steps=0),
    # The schedule on its own, where the reference config has none (PRN and the other full-horizon families):
    # H' from 50 to the full meta-episode over the first 200k real env steps.
    "mamba-schedule": dict(sampling="full", initial_wm_horizon=50, wm_horizon_steps=200_000),
    "mamba-no-reward-obs": dict(sampling="full", reward_in_obs=False),
    # Not the paper: MAMBA tuned for few updates (1 per 300 env steps on PRN at the paper's train ratio). A 10x
    # world-model learning rate and a quarter of the loss indices at unusual-reward steps let the reward head fit
    # PRN's rare goal rewards in hundreds of updates instead of thousands (docs/results.md, "The paper presets and
    # the paper's code"); the reward head reads the deterministic state only, so that it predicts the reward as
    # imagination needs it instead of copying it from the observation (docs/mamba.md, "mamba-fast"); the paper's
    # own Dreamer-Tune table's imagination horizon of 10, from 64 starts per sequence (DreamerV3's B x 64) so that
    # an update costs about what the reference's 512 starts x 1 transition cost; faster actor and critic.
    "mamba-fast": dict(sampling="full", model_lr=1e-3, wm_reward_indices=0.25, reward_head_input="deter",
                       imag_horizon=10, imag_starts=64, actor_lr=1e-4, critic_lr=3e-4),
    # Not the paper: `mamba-fast` with an update ~4x cheaper on a CPU (deter 256, encoder / decoder MLPs 2 x 256,
    # 8 sequences per batch, 64 imagination starts each), for runs on a wall-clock budget. On PRN seed 0 it reached
    # what `mamba-fast` reaches at the same update count (203.7 against 202.5 at 3,333 updates), seed 3 141.1, and
    # its curves swing as `mamba-fast`'s do (docs/results.md, "Time to return on PRN").
    "mamba-lean": dict(sampling="full", model_lr=1e-3, wm_reward_indices=0.25, reward_head_input="deter",
                       imag_horizon=10, imag_starts=64, actor_lr=1e-4, critic_lr=3e-4,
                       deter=256, encoder_units=256, encoder_layers=2, batch_size=8),
    # Not the paper: a first run that finishes in minutes on a laptop CPU. `mamba-fast`'s learning settings on
    # small networks and batches, a short prefill, more updates per env step, frequent evaluations and logs, and
    # (PRESET_ENV_DEFAULTS) shorter sub-episodes where the family allows them.
    "mamba-tiny": dict(sampling="full", model_lr=1e-3, wm_reward_indices=0.25, reward_head_input="deter",
                       imag_horizon=10, actor_lr=1e-4, critic_lr=3e-4,
                       deter=128, hidden=64, stoch=8, classes=8, units=64, encoder_units=128, encoder_layers=2,
                       bins=63, batch_size=8, wm_indices=32, imag_starts=32, num_envs=4, prefill_episodes=8,
                       train_ratio=0.3, steps=20_000, eval_every=4_000, eval_tasks=50, checkpoint_every=4_000,
                       log_every=1_000),
    # The model-free baselines (src/mamba_rl/baselines): the original hyperparameters in `baseline` defaults and
    # their per-environment values (baselines/run.py); their own step budgets (a fraction of the paper's 10-100M
    # frames: docs/results.md, "Model-free baselines"), evaluations every 500k and checkpoints every 1M steps.
    **{name: dict(agent=agent, baseline=baseline, steps=20_000_000, eval_every=500_000, checkpoint_every=1_000_000,
                  log_every=50_000)
       for name, agent, baseline in (("rl2", "rl2", {}), ("varibad", "varibad", {}),
                                     ("varibad-local", "varibad", {"decode_window": 10}), ("hyperx", "hyperx", {}))},
}

# Per-preset, per-family settings applied after the preset (before the user's overrides): the tiny preset's short
# sub-episodes (PRN's goal is 10 steps away, so 30 steps still leave room to search the half circle), and
# mamba-fast's two updates per 300 PRN steps (its learning follows the update count, so twice the updates reach
# the same return in half the env steps: docs/results.md, "mamba-fast on PRN").
PRESET_ENV_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "mamba-fast": {"PRN": dict(train_ratio=0.02)},
    # PRN-Wind is PRN with a drift: the reference's ratio there (0.2, 20x PRN's) costs ~6 h per 500k steps with the
    # lean update, so the lean preset keeps PRN's ratio (docs/results.md, "The paper's table beyond PRN").
    # Escape Room: the reference's 0.2 is 5x the lean run's 0.04 (~30k updates, >2 h per 300k steps); at 0.04 seed 0
    # reached 59.5 on 1000 tasks at 100k steps in 12 min (benchmarks/results/paper_table/probes/).
    # Rooms: Escape Room's lean ratio 0.04 (the reference's 0.1 would halve the steps a 0.6 h run reaches: ~51
    # against ~23 min per 300k here, `mamba-rl sweep --dry-run`), and the reference's horizon schedule scaled to
    # the lean run's length: it reaches the full meta-episode at 5/6 of its 3M real steps (2.5M), so here at
    # 300k of ~360k; at 2.5M the world model would still see only the first ~70 of 200 steps at the end.
    # Reacher: the family's ratio (the reference's 0.03), the horizon schedule scaled as the reference's (full at
    # 1/4 of its 10M real steps): 250k of the ~1M a 3 h run reaches (~125 real steps/s here, a 0.4 h probe).
    "mamba-lean": {"PRN": dict(train_ratio=0.02), "PRN-Wind": dict(train_ratio=0.02),
                   "EscapeRoom": dict(train_ratio=0.04), "Rooms": dict(train_ratio=0.04, wm_horizon_steps=300_000),
                   "Reacher": dict(wm_horizon_steps=250_000)},
    "mamba-tiny": {"PRN": dict(env_kwargs={"sub_episode_length": 30}),
                   "PRN-Wind": dict(env_kwargs={"sub_episode_length": 30})},
}


def env_family(env_id: str) -> str | None:
    """The family name of a built-in id or alias ('Rooms-3' -> 'Rooms'), the key of the per-family settings
    (``PRESET_ENV_DEFAULTS``, the baselines'); None for any other id."""
    family = _family_of(env_id)
    return None if family is None else family.name


def _family_of(env_id: str):
    """The FamilySpec of a built-in id (its ``training_defaults``: the reference's per-environment config), or None."""
    from mamba_rl.envs.registry import family_of  # the env stack, only once a config is made

    return family_of(env_id)


def parse_value(name: str, text: str) -> Any:
    """Parse a command-line value for field `name` to the field's type."""
    kind = type(FIELDS[name].default) if FIELDS[name].default is not dataclasses.MISSING else dict
    if kind is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{name}: expected true/false, got {text!r}")
    try:
        if kind is int:
            try:
                return int(text)
            except ValueError:
                number = float(text)  # accepts 1e6
                if number != int(number):
                    raise
                return int(number)
        if kind is float:
            return float(text)
    except (ValueError, OverflowError):  # OverflowError: int(float('inf'))
        raise ConfigError(f"{name}: expected a{'n' if kind is int else ''} {kind.__name__}, got {text!r}") from None
    return text


def _parse_json_like(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """['steps=1e5', 'env_kwargs.goal_radius=0.5'] -> {'steps': 100000, 'env_kwargs': {'goal_radius': 0.5}}."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"override {pair!r} is not of the form key=value")
        key, value = pair.split("=", 1)
        key = key.strip()
        prefix, _, name = key.partition(".")
        if name and prefix in MAPPING_FIELDS:
            out.setdefault(prefix, {})[name] = _parse_json_like(value)
            continue
        if key not in FIELDS:
            raise ConfigError(unknown_field_message(key))
        if key in MAPPING_FIELDS:  # a whole mapping: a JSON object, merged like its entries
            mapping = _parse_json_like(value)
            if not isinstance(mapping, dict):
                raise ConfigError(f"{key}={value!r}: set its entries one by one as {key}.NAME=VALUE (or give a JSON "
                                  f"object)")
            out[key] = {**out.get(key, {}), **mapping}
            continue
        out[key] = parse_value(key, value)
    return out


def unknown_field_message(key: str) -> str:
    close = difflib.get_close_matches(key, FIELDS, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    return f"unknown config field {key!r}.{hint} Known fields: {', '.join(sorted(FIELDS))}"


def make_config(preset: str = "mamba", env_id: str = "PRN", overrides: dict[str, Any] | None = None) -> Config:
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    if not isinstance(env_id, str) or not env_id.strip():
        raise ConfigError(f"env_id must be an environment id (see `mamba-rl envs`), got {env_id!r}")
    values: dict[str, Any] = {"env_id": env_id, "preset": preset}
    family = _family_of(env_id)
    values.update({} if family is None else family.training_defaults)
    values.update(PRESETS[preset])
    values.update(PRESET_ENV_DEFAULTS.get(preset, {}).get(None if family is None else family.name, {}))
    overrides = dict(overrides or {})
    for name in MAPPING_FIELDS:  # merged into the preset's mapping, key by key
        if name in overrides and not isinstance(overrides[name], dict):
            raise ConfigError(f"{name} must be a mapping of names to values (set as {name}.NAME=VALUE), got "
                              f"{overrides[name]!r}")
        if name in overrides:
            values[name] = {**values.get(name, {}), **overrides.pop(name)}
    for key in overrides:
        if key not in FIELDS:
            raise ConfigError(unknown_field_message(str(key)))
    values.update(overrides)
    config = Config(**values)
    validate(config)
    return config


BUDGET_FIELDS = ("steps", "max_hours")  # the fields a resume may change of a run's saved config

_POSITIVE = ("steps", "num_envs", "deter", "hidden", "stoch", "classes", "encoder_layers", "encoder_units",
             "cnn_depth", "units", "head_layers", "bins", "batch_size", "chunk_length", "imag_horizon",
             "horizon_bucket", "eval_every", "eval_tasks", "checkpoint_every", "log_every", "scan_unroll",
             "replay_capacity", "model_lr", "actor_lr", "critic_lr", "model_eps", "ac_eps", "model_clip", "ac_clip")
_NON_NEGATIVE = ("max_hours", "wm_indices", "imag_starts", "conv_chunk", "wm_horizon_steps", "prefill_episodes",
                 "pretrain_updates", "free_bits", "dyn_scale", "rep_scale", "actor_entropy", "train_ratio",
                 "slow_critic_reg")
_UNIT_INTERVAL = ("unimix", "discount", "lambda_", "retnorm_decay", "slow_critic_fraction", "wm_reward_indices")


def validate(config: Config) -> None:
    """Fail at start-up, naming the field and what is allowed."""
    _validate_types(config)
    _validate_ranges(config)
    _validate_combinations(config)


def _validate_types(config: Config) -> None:
    """Each field holds a value of its default's type (and one of its choices, where it has them)."""
    for name, f in FIELDS.items():
        value = getattr(config, name)
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{name}={value!r} is not allowed; choose one of: {', '.join(choices)}")
        default = f.default
        if isinstance(default, str) and not isinstance(value, str):
            raise ConfigError(f"{name} must be text, got {value!r}")
        if isinstance(default, bool) and not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        if isinstance(default, int) and not isinstance(default, bool):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{name} must be an integer, got {value!r}")
        if isinstance(default, float):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {value!r}")


def _validate_ranges(config: Config) -> None:
    """Numbers inside the range each field allows."""
    if not 0 <= config.seed < 2**32:
        raise ConfigError(f"seed must be in 0 .. {2**32 - 1} (32 bits), got {config.seed}")
    for name in _POSITIVE:
        if getattr(config, name) <= 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(config, name)!r}")
    for name in _NON_NEGATIVE:
        if getattr(config, name) < 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(config, name)!r}")
    for name in _UNIT_INTERVAL:
        if not 0.0 <= getattr(config, name) <= 1.0:
            raise ConfigError(f"{name} must be in [0, 1], got {getattr(config, name)!r}")


def _validate_combinations(config: Config) -> None:
    """Fields that constrain each other, and the mappings."""
    if config.preset not in PRESETS:  # a saved run's name for its preset: reports print it
        raise ConfigError(f"preset={config.preset!r} is not a known preset; choose one of: {', '.join(PRESETS)}")
    if not 0 < config.actor_min_std <= config.actor_max_std:
        raise ConfigError("actor_min_std must be > 0 and <= actor_max_std")
    if config.initial_wm_horizon <= 1:
        raise ConfigError(f"initial_wm_horizon must be > 1, got {config.initial_wm_horizon}")
    if config.bins < 2:
        raise ConfigError(f"bins must be >= 2 (a two-hot target spreads over two neighbouring bins; 255 in the "
                          f"reference), got {config.bins}")
    if config.imag_horizon < 2:
        raise ConfigError(f"imag_horizon counts states including the start, so it must be >= 2 (one imagined "
                          f"transition), got {config.imag_horizon}")
    if config.reconstruction_window < 0 or (config.reconstruction_window and config.reconstruction_window % 2 == 0):
        raise ConfigError(f"reconstruction_window must be 0 (off) or an odd number (3 in the reference), got "
                          f"{config.reconstruction_window}")
    if not isinstance(config.env_kwargs, dict) or not all(isinstance(k, str) and k for k in config.env_kwargs):
        raise ConfigError(f"env_kwargs must be a mapping of constructor argument names to values (set as "
                          f"env_kwargs.NAME=VALUE), got {config.env_kwargs!r}")
    if not isinstance(config.baseline, dict):
        raise ConfigError("baseline must be a mapping of a baseline's hyperparameters (baseline.NAME=VALUE)")


def config_from_dict(values: dict) -> Config:
    """Rebuild a saved config (run_dir/config.json); unknown keys are an error (a newer or foreign run)."""
    if not isinstance(values, dict):
        raise ConfigError(f"a config is a mapping of config fields, got {type(values).__name__}")
    for key in values:
        if key not in FIELDS:
            raise ConfigError(unknown_field_message(str(key)))
    config = Config(**values)
    validate(config)
    return config


def describe_fields(config: Config | None = None) -> str:
    """Every field with its meaning and value: the generic defaults, or `config`'s values (each that differs from
    the generic default says so)."""
    lines = []
    for name, f in FIELDS.items():
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if config is None or getattr(config, name) == default:
            value = repr(default if config is None else getattr(config, name))
        else:
            value = f"{getattr(config, name)!r}   (generic default {default!r})"
        lines.append(f"  {name} = {value}\n      {f.metadata['help']}")
    return "\n".join(lines)


def load_config_file(path: str | Path) -> dict[str, Any]:
    """The config fields in a JSON (.json) or YAML (.yaml / .yml) file of `field: value` pairs, a run's own
    config.json included, checked against the known fields; text values of numeric and boolean fields are parsed
    as `--set` would parse them (YAML reads 1e5 as text)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--config {path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise ConfigError(f"--config {path}: expected a .json, .yaml or .yml file")
    try:
        values = json.loads(path.read_text()) if suffix == ".json" else _load_yaml(path.read_text())
    except ValueError as error:  # json.JSONDecodeError, or a YAML error from _load_yaml
        raise ConfigError(f"--config {path}: not valid {'JSON' if suffix == '.json' else 'YAML'}: {error}") from None
    except RecursionError:
        raise ConfigError(f"--config {path}: nested too deeply to be a config (a flat mapping of field: value "
                          f"expected)") from None
    if not isinstance(values, dict):
        raise ConfigError(f"--config {path}: expected a mapping of config fields (field: value), got "
                          f"{type(values).__name__}")
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key not in FIELDS:
            raise ConfigError(f"--config {path}: {unknown_field_message(str(key))}")
        default = FIELDS[key].default
        if isinstance(value, str) and default is not dataclasses.MISSING and not isinstance(default, str):
            value = parse_value(key, value)
        out[key] = value
    return out


def _load_yaml(text: str) -> Any:
    import yaml  # only for a --config file written in YAML (start-up time)

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(str(error)) from None
