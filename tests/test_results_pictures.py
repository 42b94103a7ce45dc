"""Results a user can see: `mamba-rl plot` learning curves, a trained policy's meta-episode picture (`eval --show`),
and the logging backends (TensorBoard readable by tensorboard itself, Weights & Biases opt-in)."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from mamba_rl.cli import main
from mamba_rl.config import make_config
from mamba_rl.evaluate import HELD_OUT_SEED, run_meta_episodes
from mamba_rl.run_setup import make_env
from mamba_rl.logger import WANDB_ID_FILE, RunLogger
from mamba_rl.plot import RunCurves, plot_runs, run_labels
from mamba_rl.viz.policy_pictures import draw_policy_meta_episode, policy_meta_episode, write_gif

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


# ----------------------------------------------------------------------------- plot

def write_metrics(run_dir: Path, evals: list[tuple[int, float]], train_returns=()) -> None:
    with RunLogger(run_dir, use_tensorboard=False) as logger:
        for step, value in train_returns:
            logger.log(step, {"train/episode_return": value, "train/episodes": 4})
        for i, (step, value) in enumerate(evals):
            logger.log(step, {"eval/return_mean": value, "eval/return_std": 1.0, "eval/sub1_mean": value / 3,
                              "eval/sub2_mean": 2 * value / 3, "wall_time": 60.0 * (i + 1)})


def test_run_curves_read_the_evaluations_and_training_returns(tmp_path):
    write_metrics(tmp_path, [(1000, 3.0), (2000, 9.0)], train_returns=[(500, 1.0), (1500, 2.0)])
    curves = RunCurves(tmp_path, "run")
    assert curves.eval_steps.tolist() == [1000, 2000] and curves.eval_mean.tolist() == [3.0, 9.0]
    assert [m.tolist() for m in curves.sub_means] == [[1.0, 3.0], [2.0, 6.0]]
    assert curves.eval_hours.tolist() == pytest.approx([1 / 60, 2 / 60])
    assert curves.train_steps.tolist() == [500, 1500] and curves.train_return.tolist() == [1.0, 2.0]


def test_plot_command_overlays_runs_and_leaves_out_those_without_an_evaluation(tmp_path, capsys):
    for name, evals in (("a/seed_0", [(1000, 3.0), (2000, 9.0)]), ("b/seed_0", [(1000, 1.0)]), ("c/seed_0", [])):
        write_metrics(tmp_path / name, evals)
    assert run_labels([tmp_path / "a/seed_0", tmp_path / "b/seed_0"]) == ["a/seed_0", "b/seed_0"]
    out = tmp_path / "curves.png"
    assert main(["plot", str(tmp_path / "a/seed_0"), str(tmp_path / "b/seed_0"), str(tmp_path / "c/seed_0"),
                 "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"written to {out}" in captured.out and "c/seed_0 has no evaluation yet" in captured.err
    width, height = Image.open(out).size
    assert width > 2.5 * height  # three panels side by side
    path, skipped = plot_runs([tmp_path / "a/seed_0"])
    assert path == tmp_path / "a/seed_0" / "learning_curves.png" and path.is_file() and skipped == []


def test_plot_refuses_a_directory_without_metrics_and_runs_without_evaluations(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "has no metrics.jsonl" in capsys.readouterr().err
    write_metrics(tmp_path / "run", [])
    assert main(["plot", str(tmp_path / "run")]) == 2
    assert "no evaluation logged yet" in capsys.readouterr().err


def test_plot_needs_no_jax():
    import subprocess

    script = ("import sys\nfrom mamba_rl.cli import main\nmain(['plot', '/nonexistent/run'])\n"
              "print('LOADED', 'jax' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert "LOADED False" in result.stdout, result.stdout + result.stderr


# ----------------------------------------------------------------------------- a policy's meta-episode

class ConstantPolicy:
    """Quacks like `Policy`: the same action at every step; keeps every observation it was given."""

    def __init__(self, config, action):
        self.config, self.action, self.seen = config, np.asarray(action, np.float32), []

    def reset(self, num_envs: int) -> None:
        pass

    def act(self, obs, is_first):
        self.seen.append(np.array(obs, copy=True))
        return np.repeat(self.action[None], len(is_first), axis=0)


def test_a_policy_meta_episode_on_prn_sees_what_training_sees(tmp_path):
    """Positions, rewards and the observations given to the policy match the training env's meta-episode."""
    config = make_config("mamba", "PRN", {"env_kwargs": {"sub_episode_length": 12, "num_sub_episodes": 2}})
    policy = ConstantPolicy(config, [0.0, 1.0])  # straight up: 0.1 per step
    episode = policy_meta_episode(policy, task_seed=HELD_OUT_SEED)
    assert episode["kind"] == "2d" and episode["positions"].shape == (24, 2)
    up = np.stack([np.zeros(12), 0.1 * np.arange(1, 13)], -1)
    np.testing.assert_allclose(episode["positions"], np.concatenate([up, up]), atol=1e-6)
    np.testing.assert_allclose(episode["start_positions"], np.zeros((2, 2)))
    assert episode["sub_episode"].tolist() == [0] * 12 + [1] * 12

    env = make_env(config, 1, HELD_OUT_SEED)  # the same task and actions through the training env
    reference = ConstantPolicy(config, [0.0, 1.0])
    result = run_meta_episodes(env, env.sample_tasks(1, HELD_OUT_SEED), lambda c, o, f: (reference.act(o, f), c), None)
    np.testing.assert_allclose(episode["sub_episode_returns"], result.sub_returns[0], atol=1e-5)
    np.testing.assert_allclose(np.concatenate(policy.seen), np.concatenate(reference.seen[:24]), atol=1e-6)

    drawn = draw_policy_meta_episode(policy, tmp_path, name="prn")
    assert drawn["picture"] == tmp_path / "prn.png" and drawn["picture"].is_file() and drawn["gif"] is None


SCRIPTED_AND_TRAINED = ["PRN", "PRN-Wind", "EscapeRoom", "Rooms-3", "mamba_rl/Rooms2-v0"]


def tasks_equal(a, b) -> bool:
    import jax

    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    return tree_a == tree_b and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(leaves_a, leaves_b))


@pytest.mark.parametrize("env_id", SCRIPTED_AND_TRAINED)
def test_scripted_and_trained_pictures_draw_the_same_task_by_default(env_id):
    """`envs --show ID` and `eval RUN --show` of a run on ID picture the same goal / door / layout."""
    from mamba_rl.viz.trajectories import scripted_meta_episode

    config = make_config("mamba", env_id, {})
    env = make_env(config, 1, 0)
    action = np.array(0) if env.discrete else np.zeros(env.action_dim)  # stand still: only the task matters here
    env.close()
    trained = policy_meta_episode(ConstantPolicy(config, action))
    scripted = scripted_meta_episode(env_id)
    assert tasks_equal(scripted["task"], trained["task"]), (scripted["task"], trained["task"])
    other = scripted_meta_episode(env_id, seed=1)["task"]
    assert not tasks_equal(other, trained["task"])  # the tasks differ by seed: the match above is not by chance


def test_scripted_and_trained_pictures_default_to_one_task_seed(tmp_path):
    import inspect

    from mamba_rl.viz.policy_pictures import held_out_task
    from mamba_rl.viz.trajectories import PICTURE_TASK_SEED, draw_scripted_meta_episode, scripted_meta_episode

    assert PICTURE_TASK_SEED == HELD_OUT_SEED  # the task set `mamba-rl eval` scores runs on
    for function in (draw_policy_meta_episode, policy_meta_episode, held_out_task, scripted_meta_episode):
        parameters = inspect.signature(function).parameters
        seed = parameters["task_seed"] if "task_seed" in parameters else parameters["seed"]
        assert seed.default == PICTURE_TASK_SEED, function.__name__
    assert draw_scripted_meta_episode("PRN", None, tmp_path / "prn.png")["seed"] == PICTURE_TASK_SEED


def test_reacher_scripted_and_trained_pictures_draw_the_same_task():
    pytest.importorskip("dm_control")
    from mamba_rl.envs.families.reacher.picture import scripted_reacher_meta_episode
    from mamba_rl.viz.trajectories import PICTURE_TASK_SEED

    config = make_config("mamba", "Reacher-2", {"env_kwargs": {"sub_episode_length": 3, "num_sub_episodes": 2}})
    trained = policy_meta_episode(ConstantPolicy(config, np.zeros(2)))
    assert trained["env_id"] == "Reacher-2" and len(trained["paths"]) == 2
    scripted = scripted_reacher_meta_episode("mamba_rl/Reacher2-v0", PICTURE_TASK_SEED)  # what draw(seed=None) runs
    np.testing.assert_array_equal(np.asarray(scripted["task"]), np.asarray(trained["task"]))


def test_a_trained_2d_picture_names_the_goal_labels_its_axes_and_is_titled_by_alias():
    from mamba_rl.viz.trajectories import meta_episode_figure

    config = make_config("mamba", "mamba_rl/Rooms3-v0", {"env_kwargs": {"sub_episode_length": 6}})
    episode = policy_meta_episode(ConstantPolicy(config, np.array(2)))  # action 2: right, along the corridor
    figure = meta_episode_figure(episode, who="trained policy")
    texts = [text.get_text() for legend in figure.legends for text in legend.get_texts()]
    assert any("goal" in text for text in texts) and any("start" in text for text in texts), texts
    axes = figure.axes[0]
    assert axes.get_xlabel().strip() and axes.get_ylabel().strip()
    assert axes.get_title().startswith("Rooms-3, trained policy:")


def test_write_gif_strides_and_scales_the_frames(tmp_path):
    frames = np.zeros((10, 8, 8, 3), np.uint8)
    frames[:, :, :, 0] = np.arange(10)[:, None, None] * 20  # each frame its own red
    path = write_gif(frames, tmp_path / "view.gif", max_frames=5, scale=3)
    image = Image.open(path)
    assert image.size == (24, 24) and image.n_frames == 5
    reds = []
    for index in range(image.n_frames):
        image.seek(index)
        reds.append(int(np.asarray(image.convert("RGB"))[0, 0, 0]))
    assert reds == [0, 40, 80, 120, 160]  # every 2nd frame


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["Reacher-1", "VisualReacher", "HumanoidDir", "PandaReacher"])
def test_an_untrained_agent_is_drawn_on_every_physics_family(tmp_path, env_id):
    from mamba_rl.evaluate import Policy
    from mamba_rl.run_setup import build_agent

    tiny = {"deter": 16, "hidden": 8, "stoch": 2, "classes": 2, "units": 8, "encoder_units": 8, "encoder_layers": 1,
            "cnn_depth": 2, "bins": 15, "env_kwargs": {"sub_episode_length": 4, "num_sub_episodes": 2}}
    config = make_config("mamba", env_id, tiny)
    agent = build_agent(config)
    policy = Policy(agent, agent.init_state())
    drawn = draw_policy_meta_episode(policy, tmp_path)
    assert drawn["picture"].is_file() and len(drawn["sub_episode_returns"]) == 2
    assert drawn["return"] == pytest.approx(sum(drawn["sub_episode_returns"]))
    image_env = env_id in ("VisualReacher", "PandaReacher")
    assert (drawn["gif"] is not None) == image_env
    if image_env:
        assert Image.open(drawn["gif"]).n_frames == 9  # the first observation and one per step


# ----------------------------------------------------------------------------- eval --show on a trained run

@pytest.mark.slow
def test_eval_show_draws_the_trained_run(tmp_path, capsys):
    from test_cli import TINY_SETTINGS, set_args

    run_dir = tmp_path / "run"
    assert main(["train", "--steps", "100", "--logdir", str(run_dir), "--no-progress"] + set_args(TINY_SETTINGS)) == 0
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "2", "--show", "--checkpoint", "latest"]) == 0
    out = capsys.readouterr().out
    assert "[latest," in out  # the table title: "RUN [latest, N env steps] on ..."
    assert f"picture written to {run_dir / 'pictures' / 'meta_episode_latest.png'}" in out
    assert (run_dir / "pictures" / "meta_episode_latest.png").is_file()


# ----------------------------------------------------------------------------- logging backends

def test_tensorboard_reads_the_run_events(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with RunLogger(tmp_path, use_tensorboard=True) as logger:
        logger.log(10, {"eval/return_mean": 2.5})
        logger.log(20, {"eval/return_mean": 4.0})
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert [(s.step, s.value) for s in events.Scalars("eval/return_mean")] == [(10, 2.5), (20, 4.0)]


class FakeWandb:
    """Records what RunLogger asks of the wandb module."""

    def __init__(self):
        self.inits, self.logged, self.finished = [], [], 0

    def init(self, **kwargs):
        self.inits.append(kwargs)
        return SimpleNamespace(log=lambda values, step: self.logged.append((step, values)), finish=self._finish)

    def _finish(self):
        self.finished += 1


def test_wandb_gets_the_metrics_and_a_resumed_run_keeps_its_id(tmp_path, monkeypatch):
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    with RunLogger(tmp_path / "run", use_tensorboard=False, wandb_project="proj", run_config={"seed": 3}) as logger:
        logger.log(5, {"a": 1.0, "b": float("nan")})
    assert fake.logged == [(5, {"a": 1.0})] and fake.finished == 1  # NaN is not sent
    first = fake.inits[0]
    assert first["project"] == "proj" and first["name"] == "run" and first["config"] == {"seed": 3}
    assert (tmp_path / "run" / WANDB_ID_FILE).read_text().strip() == first["id"]
    RunLogger(tmp_path / "run", use_tensorboard=False, wandb_project="proj").close()
    assert fake.inits[1]["id"] == first["id"] and fake.inits[1]["resume"] == "allow"


def test_wandb_missing_names_the_pip_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'mamba-rl\[wandb\]'"):
        RunLogger(tmp_path, use_tensorboard=False, wandb_project="proj")
    monkeypatch.setattr("mamba_rl.logger.wandb_available", lambda: False)
    assert main(["train", "--wandb", "proj", "--logdir", str(tmp_path / "run")]) == 2
    assert "pip install 'mamba-rl[wandb]'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_plot_of_a_sweep_directory_plots_its_runs_by_preset_and_seed(tmp_path):
    from mamba_rl.plot import runs_in

    for preset in ("mamba", "rl2"):
        write_metrics(tmp_path / "sweep" / "PRN" / preset / "seed_0", [(1000, 3.0), (2000, 9.0)])
    runs = runs_in(tmp_path / "sweep")
    assert run_labels(runs) == ["mamba/seed_0", "rl2/seed_0"]
    path, skipped = plot_runs([tmp_path / "sweep"])
    assert path == tmp_path / "sweep" / "PRN" / "learning_curves.png" and path.is_file() and skipped == []
