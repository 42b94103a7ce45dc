"""Tests for the meta-episode pictures (mamba_rl.viz) and `mamba-rl envs --show`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.cli import main
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.families.prn.policy import prn_reference_policy, prn_reference_policy_init
from mamba_rl.envs.registry import make_functional
from mamba_rl.viz import plot_meta_episode, scripted_env_ids, scripted_meta_episode

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FAMILIES = ["PRN", "PRN-Wind", "EscapeRoom", "Rooms-3"]


@pytest.fixture(scope="module", params=FAMILIES)
def episode(request):
    return scripted_meta_episode(request.param, seed=0)


def test_picture_is_a_png_of_some_size(episode, tmp_path):
    path = plot_meta_episode(episode, tmp_path / "picture.png")
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 3000  # an empty figure is ~1-2 kB


def test_sub_episode_indices_cover_every_sub_episode_in_order(episode):
    T, K = episode["sub_episode_length"], episode["num_sub_episodes"]
    sub = episode["sub_episode"]
    assert len(sub) == len(episode["rewards"]) == len(episode["positions"]) == T * K
    assert np.all(np.diff(sub) >= 0)
    assert np.array_equal(np.unique(sub), np.arange(K))
    assert episode["start_positions"].shape == (K, 2)


def test_sub_episode_returns_sum_to_the_total(episode):
    K = episode["num_sub_episodes"]
    assert len(episode["sub_episode_returns"]) == K
    assert episode["return"] == pytest.approx(float(np.sum(episode["sub_episode_returns"])))
    assert episode["return"] == pytest.approx(float(np.sum(episode["rewards"])), abs=1e-3)


def test_scripted_policies_earn_something(episode):
    assert episode["return"] > 0


def test_rewards_match_the_meta_episode_wrapper():
    """The rollout shows the policy what MetaEpisodeFn would: PRN (deterministic) gives the same rewards."""
    episode = scripted_meta_episode("mamba_rl/PRN-v0", seed=3)
    meta = MetaEpisodeFn(make_functional("PRN"))
    key = jax.random.key(0)
    meta_state, obs = meta.reset(key, jax.tree_util.tree_map(jnp.asarray, episode["task"]))

    def body(carry, _):
        meta_state, obs, policy_state = carry
        action, policy_state = prn_reference_policy(policy_state, obs)
        meta_state, obs, reward, _, _ = meta.step(key, meta_state, action)
        return (meta_state, obs, policy_state), reward

    carry = (meta_state, obs, prn_reference_policy_init())
    _, rewards = jax.jit(lambda c: jax.lax.scan(body, c, None, meta.meta_episode_length))(carry)
    np.testing.assert_allclose(episode["rewards"], np.asarray(rewards), atol=1e-5)


def test_env_kwargs_reach_the_env():
    episode = scripted_meta_episode("Rooms-3", seed=1, sub_episode_length=30)
    assert episode["sub_episode_length"] == 30 and len(episode["rewards"]) == 60


def test_unsupported_id_names_the_scripted_ids():
    with pytest.raises(ValueError, match="no scripted reference policy.*PRN.*EscapeRoom.*Rooms-3"):
        scripted_meta_episode("CartPole-v1")
    assert {"PRN", "mamba_rl/PRN-v0", "PRN-Wind", "EscapeRoom", "Rooms-3"} <= set(scripted_env_ids())


def test_cli_show_writes_the_picture(tmp_path, capsys):
    output = tmp_path / "tmp.png"
    assert main(["envs", "--show", "PRN", "--output", str(output)]) == 0
    assert output.read_bytes().startswith(PNG_SIGNATURE)
    printed = capsys.readouterr().out
    assert str(output) in printed and "return" in printed


def test_cli_show_default_output_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["envs", "--show", "mamba_rl/PRN-v0", "--seed", "2"]) == 0
    assert (tmp_path / "runs" / "pictures" / "mamba_rl_PRN-v0_meta_episode.png").exists()  # never the directory itself


@pytest.mark.parametrize("env_id", ["NoSuchEnv-v9", "CartPole-v1"])
def test_cli_show_unknown_id_is_a_clear_error(env_id, tmp_path, capsys):
    assert main(["envs", "--show", env_id, "--output", str(tmp_path / "x.png")]) == 2
    error = capsys.readouterr().err
    assert "no scripted reference policy" in error and "Rooms-3" in error and "Reacher-2" in error  # physics too
    assert not (tmp_path / "x.png").exists()
