"""Tests for mamba_rl.config: presets, per-environment defaults, overrides, validation, round trips."""

from __future__ import annotations

import dataclasses
import json

import pytest

from mamba_rl.config import (FIELDS, PRESETS, Config, ConfigError, config_from_dict, describe_fields, make_config,
                             parse_overrides)


def test_default_config_is_the_reference_mamba():
    c = make_config()
    assert c.preset == "mamba" and c.env_id == "PRN"
    assert (c.deter, c.hidden, c.stoch, c.classes, c.units) == (512, 64, 16, 16, 128)
    assert (c.free_bits, c.dyn_scale, c.rep_scale) == (1.0, 0.5, 0.1)
    assert (c.batch_size, c.wm_indices, c.imag_starts) == (16, 64, 512)
    assert (c.discount, c.lambda_, c.actor_entropy) == (0.997, 0.95, 3e-4)
    assert (c.model_lr, c.actor_lr, c.critic_lr) == (1e-4, 3e-5, 3e-5)
    assert c.reward_in_obs and c.time_in_obs


def test_preset_mamba_follows_each_reference_config_schedule():
    c = make_config("mamba", "PRN")
    assert c.sampling == "full" and c.wm_indices == 64 and c.imag_starts == 512
    # PRN's reference config: initial_wm_horizon = the whole meta-episode, i.e. no schedule; no pretraining
    assert c.wm_horizon_steps == 0 and c.pretrain_updates == 0
    assert make_config("mamba", "EscapeRoom").wm_horizon_steps == 0
    # Rooms / Reacher: 50 growing over the reference's 5e6 doubled-counter steps = 2.5M real steps
    rooms = make_config("mamba", "Rooms-3")
    assert (rooms.initial_wm_horizon, rooms.wm_horizon_steps) == (50, 2_500_000)
    assert make_config("mamba", "HumanoidDir").wm_horizon_steps == 7_500_000
    # the schedule on its own, on PRN
    assert make_config("mamba-schedule", "PRN").wm_horizon_steps > 0


def test_reference_world_model_mechanisms_are_on_in_the_mamba_and_dreamer_presets():
    for preset in ("mamba", "dreamer-tune", "dreamer-vanilla"):
        c = make_config(preset, "PRN")
        assert (c.init_scheme, c.reconstruction_window, c.reconstruction_pairing, c.kl_steps) == (
            "reference", 3, "reference", "all"), preset
    assert make_config("mamba", "PRN").imag_horizon == 2  # 2 states = 1 imagined transition


def test_bad_world_model_mechanism_values_are_rejected():
    with pytest.raises(ConfigError, match="reconstruction_window"):
        make_config("mamba", "PRN", {"reconstruction_window": 2})
    with pytest.raises(ConfigError, match="imag_horizon"):
        make_config("mamba", "PRN", {"imag_horizon": 1})
    with pytest.raises(ConfigError, match="kl_steps"):
        make_config("mamba", "PRN", {"kl_steps": "some"})


def test_preset_dreamer_tune():
    c = make_config("dreamer-tune", "PRN")
    base = make_config("mamba", "PRN")
    assert c.sampling == "chunks" and c.wm_horizon_steps == 0
    assert c.preset == "dreamer-tune"
    # MAMBA's sizes
    assert (c.deter, c.hidden, c.stoch, c.classes, c.units) == (base.deter, base.hidden, base.stoch, base.classes,
                                                                 base.units)


def test_preset_dreamer_vanilla():
    c = make_config("dreamer-vanilla", "PRN")
    assert c.sampling == "chunks"
    assert (c.stoch, c.classes, c.units, c.hidden, c.deter) == (32, 32, 512, 512, 512)
    assert c.imag_horizon == 15  # the preset wins over the PRN default of 2
    assert c.wm_horizon_steps == 0


def test_ablation_presets():
    no_schedule = make_config("mamba-no-schedule", "PRN")
    assert no_schedule.sampling == "full" and no_schedule.wm_horizon_steps == 0 and no_schedule.reward_in_obs
    no_reward = make_config("mamba-no-reward-obs", "PRN")
    assert no_reward.sampling == "full" and no_reward.reward_in_obs is False and no_reward.time_in_obs
    assert no_reward.wm_horizon_steps == make_config("mamba", "PRN").wm_horizon_steps


def test_mamba_fast_is_the_paper_agent_with_its_documented_changes_only():
    fast, paper = make_config("mamba-fast", "PRN").to_dict(), make_config("mamba", "PRN").to_dict()
    changed = {k: fast[k] for k in fast if fast[k] != paper[k]}
    assert changed == {"preset": "mamba-fast", "model_lr": 1e-3, "wm_reward_indices": 0.25,
                       "reward_head_input": "deter", "imag_horizon": 10, "imag_starts": 64, "actor_lr": 1e-4,
                       "critic_lr": 3e-4, "train_ratio": 0.02}
    assert make_config("mamba-fast", "Rooms-3").train_ratio == make_config("mamba", "Rooms-3").train_ratio  # PRN's only
    assert make_config("mamba-fast", "PRN", {"train_ratio": 0.01}).train_ratio == 0.01  # the user's override wins
    assert paper["wm_reward_indices"] == 0.0  # the paper's uniform loss indices
    assert paper["reward_head_input"] == "features"  # the paper's reward head on [stoch, deter]


def test_mamba_lean_per_family_settings_reach_every_id_of_the_family_and_yield_to_the_user():
    # Rooms: Escape Room's ratio and the reference's horizon schedule scaled to a lean run (config.py says why)
    for env_id in ("Rooms-3", "Rooms-6", "mamba_rl/Rooms4-v0"):
        lean, paper = make_config("mamba-lean", env_id), make_config("mamba", env_id)
        assert (lean.train_ratio, lean.wm_horizon_steps) == (0.04, 300_000)
        assert (paper.train_ratio, paper.wm_horizon_steps) == (0.1, 2_500_000)
    assert make_config("mamba-lean", "EscapeRoom").train_ratio == 0.04
    assert make_config("mamba-lean", "EscapeRoom").wm_horizon_steps == make_config("mamba", "EscapeRoom").wm_horizon_steps
    assert make_config("mamba-lean", "Rooms-3", {"wm_horizon_steps": 0}).wm_horizon_steps == 0
    # Reacher-N: the family's (the reference's) train ratio, the horizon schedule over 250k real steps
    for env_id in ("Reacher-1", "Reacher-4"):
        lean, paper = make_config("mamba-lean", env_id), make_config("mamba", env_id)
        assert (lean.train_ratio, lean.wm_horizon_steps) == (paper.train_ratio, 250_000) == (0.03, 250_000)
        assert paper.wm_horizon_steps == 2_500_000


def test_every_preset_builds_and_validates():
    for name in PRESETS:
        assert make_config(name, "PRN").preset == name


@pytest.mark.parametrize("env_id", ["PRN", "mamba_rl/PRN-v0"])
def test_prn_environment_defaults(env_id):
    c = make_config("mamba", env_id)
    assert c.env_id == env_id
    assert (c.train_ratio, c.imag_horizon, c.encoder_layers, c.encoder_units) == (0.01, 2, 4, 512)


def test_environment_defaults_do_not_apply_to_other_envs():
    c = make_config("mamba", "some_module:OtherEnv-v0")
    assert c.imag_horizon == 10  # the generic DreamerV3 / MAMBA horizon, not PRN's 2


def test_overrides_beat_presets_and_env_defaults():
    c = make_config("dreamer-vanilla", "PRN", {"imag_horizon": 7, "stoch": 8, "train_ratio": 0.5})
    assert (c.imag_horizon, c.stoch, c.train_ratio) == (7, 8, 0.5)
    assert c.classes == 32  # untouched preset value


# ----------------------------------------------------------------------------- parse_overrides

def test_parse_overrides_types():
    out = parse_overrides(["steps=1e5", "batch_size=8", "model_lr=3e-4", "discount=1", "tensorboard=false",
                           "reward_in_obs=Yes", "sampling=chunks", "env_kwargs.goal_radius=0.5",
                           "env_kwargs.num_sub_episodes=2", "env_kwargs.name=abc", "env_kwargs.flag=true",
                           "env_kwargs.sizes=[1, 2]"])
    assert out["steps"] == 100000 and type(out["steps"]) is int
    assert out["batch_size"] == 8 and type(out["batch_size"]) is int
    assert out["model_lr"] == 3e-4 and type(out["model_lr"]) is float
    assert out["discount"] == 1.0 and type(out["discount"]) is float
    assert out["tensorboard"] is False and out["reward_in_obs"] is True
    assert out["sampling"] == "chunks"
    assert out["env_kwargs"] == {"goal_radius": 0.5, "num_sub_episodes": 2, "name": "abc", "flag": True,
                                 "sizes": [1, 2]}
    assert type(out["env_kwargs"]["num_sub_episodes"]) is int


def test_parse_overrides_value_containing_equals_sign():
    assert parse_overrides(["env_kwargs.expr=a=b"]) == {"env_kwargs": {"expr": "a=b"}}


@pytest.mark.parametrize("pair, field", [("steps=1.5", "steps"), ("steps=ten", "steps"), ("model_lr=fast", "model_lr"),
                                         ("tensorboard=maybe", "tensorboard")])
def test_parse_overrides_bad_values_name_the_field(pair, field):
    with pytest.raises(ConfigError, match=field):
        parse_overrides([pair])


def test_parse_overrides_without_equals():
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["steps"])


def test_unknown_field_names_it_and_suggests():
    with pytest.raises(ConfigError) as info:
        parse_overrides(["stepz=3"])
    message = str(info.value)
    assert "'stepz'" in message and "Did you mean" in message and "steps" in message
    with pytest.raises(ConfigError, match="batchsize") as info:
        make_config("mamba", "PRN", {"batchsize": 3})
    assert "batch_size" in str(info.value)


def test_unknown_preset_lists_presets():
    with pytest.raises(ConfigError) as info:
        make_config("mambo", "PRN")
    message = str(info.value)
    assert "mambo" in message
    for name in PRESETS:
        assert name in message


# ----------------------------------------------------------------------------- validation

@pytest.mark.parametrize("overrides, field", [
    ({"steps": -5}, "steps"),
    ({"steps": 0}, "steps"),
    ({"batch_size": 0}, "batch_size"),
    ({"sampling": "foo"}, "sampling"),
    ({"actor_grad": "magic"}, "actor_grad"),
    ({"discount": 1.5}, "discount"),
    ({"lambda_": -0.1}, "lambda_"),
    ({"unimix": 2.0}, "unimix"),
    ({"actor_min_std": 2.0}, "actor_min_std"),
    ({"actor_min_std": 0.0}, "actor_min_std"),
    ({"free_bits": -1.0}, "free_bits"),
    ({"model_lr": 0.0}, "model_lr"),
    ({"wm_indices": -1}, "wm_indices"),
    ({"wm_reward_indices": 1.5}, "wm_reward_indices"),
    ({"initial_wm_horizon": 1}, "initial_wm_horizon"),
    ({"reward_in_obs": 1}, "reward_in_obs"),
    ({"deter": "big"}, "deter"),
])
def test_invalid_values_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field):
        make_config("mamba", "PRN", overrides)


def test_sampling_error_lists_the_choices():
    with pytest.raises(ConfigError) as info:
        make_config("mamba", "PRN", {"sampling": "foo"})
    assert "full" in str(info.value) and "chunks" in str(info.value)


def test_fractional_value_for_int_field_is_rejected():
    with pytest.raises(ConfigError, match="batch_size"):
        make_config("mamba", "PRN", {"batch_size": 2.5})


def test_non_mapping_env_kwargs_is_a_config_error():
    with pytest.raises(ConfigError, match="env_kwargs"):
        make_config("mamba", "PRN", {"env_kwargs": [1, 2]})


def test_config_is_frozen():
    c = make_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.steps = 5  # type: ignore[misc]


# ----------------------------------------------------------------------------- round trips

def test_config_from_dict_round_trip():
    c = make_config("dreamer-tune", "mamba_rl/PRN-v0", {"seed": 3, "env_kwargs": {"goal_radius": 0.3},
                                                        "model_lr": 2e-4})
    assert config_from_dict(c.to_dict()) == c
    # through JSON, as in run_dir/config.json
    assert config_from_dict(json.loads(json.dumps(c.to_dict()))) == c
    assert config_from_dict(c.to_dict()) != dataclasses.replace(c, seed=4)


def test_config_from_dict_rejects_unknown_and_invalid():
    values = make_config().to_dict()
    with pytest.raises(ConfigError, match="not_a_field"):
        config_from_dict({**values, "not_a_field": 1})
    with pytest.raises(ConfigError, match="discount"):
        config_from_dict({**values, "discount": 3.0})


def test_env_kwargs_are_not_shared_between_configs():
    a = make_config("mamba", "PRN", {"env_kwargs": {"goal_radius": 0.3}})
    b = make_config("mamba", "PRN")
    assert a.env_kwargs == {"goal_radius": 0.3} and b.env_kwargs == {}
    assert Config().env_kwargs == {}


def test_describe_fields_lists_every_field_with_its_meaning():
    text = describe_fields()
    for name, f in FIELDS.items():
        assert f"  {name} = " in text
        assert f.metadata["help"] in text
