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
from mamba_rl.viz.trajectories import PATH_GID, draw_scripted_meta_episode, draw_sub_episode_path, meta_episode_figure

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
    assert (tmp_path / "runs" / "pictures" / "PRN_meta_episode.png").exists()  # by alias; never the directory itself


@pytest.mark.parametrize("env_id", ["NoSuchEnv-v9", "CartPole-v1"])
def test_cli_show_unknown_id_is_a_clear_error(env_id, tmp_path, capsys):
    assert main(["envs", "--show", env_id, "--output", str(tmp_path / "x.png")]) == 2
    error = capsys.readouterr().err
    assert "no scripted reference policy" in error and "Rooms-3" in error and "Reacher-2" in error  # physics too
    assert not (tmp_path / "x.png").exists()


# ----------------------------------------------------------------------------- what a picture says about itself

@pytest.fixture
def saved_figures(monkeypatch):
    """Every matplotlib Figure saved while the test runs (the family pictures build and save theirs inside)."""
    from matplotlib.figure import Figure

    saved, original = [], Figure.savefig

    def keep(figure, *args, **kwargs):
        saved.append(figure)
        return original(figure, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def legend_texts(figure) -> list[str]:
    legends = list(figure.legends) + [axes.get_legend() for axes in figure.axes if axes.get_legend() is not None]
    return [text.get_text() for legend in legends for text in legend.get_texts()]


def titles(figure) -> list[str]:
    found = [axes.get_title() for axes in figure.axes] + [figure.get_suptitle()]
    return [title for title in found if title]


def path_lines(axes) -> list:
    return [line for line in axes.get_lines() if line.get_gid() == PATH_GID]


def test_legend_names_the_goal_and_the_start_and_the_axes_are_labelled(episode):
    figure = meta_episode_figure(episode)
    texts = legend_texts(figure)
    assert any("goal" in text for text in texts), texts
    assert any("start" in text for text in texts), texts
    assert sum(text.startswith("sub-episode ") and "return" in text for text in texts) == episode["num_sub_episodes"]
    axes = figure.axes[0]
    assert axes.get_xlabel().strip() and axes.get_ylabel().strip()


def test_a_retraced_path_is_drawn_in_another_style_and_a_new_path_is_not():
    from matplotlib.figure import Figure

    axes = Figure().add_subplot()
    arc = np.stack([np.cos(np.linspace(0, 2, 30)), np.sin(np.linspace(0, 2, 30))], -1)
    draw_sub_episode_path(axes, arc, 0, 3, "first")
    draw_sub_episode_path(axes, arc.copy(), 1, 3, "the same again")
    draw_sub_episode_path(axes, arc * 0.3 + [0.0, -1.0], 2, 3, "elsewhere")
    first, again, elsewhere = path_lines(axes)
    assert first.get_linestyle() == "-" and again.get_linestyle() != "-"
    assert elsewhere.get_linestyle() == "-"
    again_end = axes.get_lines()[axes.get_lines().index(again) + 2]
    first_end = axes.get_lines()[axes.get_lines().index(first) + 2]
    assert again_end.get_marker() != first_end.get_marker()  # both end on the same spot


def test_a_path_that_only_ends_where_an_earlier_one_went_stays_solid():
    """Standing on a goal an earlier path passed through for most of the steps is not retracing that path."""
    from matplotlib.figure import Figure

    axes = Figure().add_subplot()
    search = np.stack([np.linspace(0, 1, 20), np.zeros(20)], -1)  # along the x axis to the goal at (1, 0)
    tent = np.stack([np.linspace(0, 1, 11), 0.5 - np.abs(np.linspace(-0.5, 0.5, 11))], -1)  # another way there
    straight_then_stay = np.concatenate([tent, np.tile([[1.0, 0.0]], (90, 1))])  # then 90 steps on the goal
    draw_sub_episode_path(axes, search, 0, 2, "search")
    draw_sub_episode_path(axes, straight_then_stay, 1, 2, "go and stay")
    assert [line.get_linestyle() for line in path_lines(axes)] == ["-", "-"]


def test_prn_picture_tells_its_identical_sub_episodes_apart():
    """PRN's scripted sub-episodes 2 and 3 go the same way to the goal: the third must not hide the second."""
    episode = scripted_meta_episode("PRN", seed=0)
    second, third = (episode["positions"][episode["sub_episode"] == k] for k in (1, 2))
    np.testing.assert_allclose(second, third, atol=1e-6)  # the premise: the same path
    lines = path_lines(meta_episode_figure(episode).axes[0])
    assert len(lines) == 3 and lines[1].get_linestyle() != lines[2].get_linestyle()


@pytest.mark.parametrize("env_id, alias", [("mamba_rl/PRN-v0", "PRN"), ("mamba_rl/Rooms3-v0", "Rooms-3"),
                                           ("mamba_rl/EscapeRoom-v0", "EscapeRoom")])
def test_titles_name_the_env_by_its_alias(env_id, alias, saved_figures, tmp_path):
    draw_scripted_meta_episode(env_id, 0, tmp_path / "picture.png")
    (figure,) = saved_figures
    assert titles(figure) and titles(figure)[0].startswith(f"{alias},")
    assert not any("mamba_rl/" in title or "-v0" in title for title in titles(figure))


def test_reacher_1_picture_tells_its_identical_sub_episodes_apart_and_is_titled_by_alias(saved_figures, tmp_path):
    pytest.importorskip("dm_control")
    from mamba_rl.envs.families.reacher.picture import scripted_reacher_meta_episode

    paths = scripted_reacher_meta_episode("mamba_rl/Reacher1-v0", 0)["paths"]
    np.testing.assert_allclose(paths[1], paths[2], atol=1e-6)  # the premise: sub-episode 3 retraces 2
    draw_scripted_meta_episode("mamba_rl/Reacher1-v0", 0, tmp_path / "reacher.png")
    (figure,) = saved_figures
    lines = path_lines(figure.axes[0])
    assert len(lines) == 3 and lines[1].get_linestyle() != lines[2].get_linestyle()
    assert titles(figure)[0].startswith("Reacher-1,") and not any("mamba_rl/" in t for t in titles(figure))
