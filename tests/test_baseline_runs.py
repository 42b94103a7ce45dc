"""The model-free baselines as presets: config, run directory, eval, resume, sweep estimate, seeds."""

import json
import shutil

import jax
import numpy as np
import pytest

from mamba_rl import cli
from mamba_rl.baselines.run import BaselinePolicy, baseline_config, build_baseline
from mamba_rl.config import ConfigError, make_config, parse_overrides
from mamba_rl.logger import read_metrics
from mamba_rl.runs.agents import agent_of

TINY = ["--set", "baseline.num_tasks=8", "--set", "baseline.num_minibatches=4", "--set", "eval_tasks=10",
        "--set", "eval_every=2400", "--set", "checkpoint_every=2400", "--set", "log_every=1"]


def test_presets_set_the_agent_and_their_hyperparameters():
    assert make_config("rl2", "PRN").agent == "rl2"
    assert make_config("varibad-local", "PRN").baseline == {"decode_window": 10}
    rl2 = baseline_config(make_config("rl2", "PRN", parse_overrides(["baseline.lr=3e-4", "baseline.num_tasks=64"])))
    assert (rl2.ppo.lr, rl2.num_tasks, rl2.ppo.gamma) == (3e-4, 64, 0.99)  # the point-robot gamma on PRN
    rooms = baseline_config(make_config("varibad", "Rooms-3", {"baseline": {"policy_units": [16, 16]}}))
    assert rooms.ppo.gamma == 0.95 and rooms.belief.kl_weight == 0.01  # the grid-world family defaults
    assert rooms.policy_units == (16, 16)  # a JSON list becomes the tuple the config holds


@pytest.mark.parametrize("preset", ["rl2", "varibad", "hyperx"])
def test_every_hyperparameter_has_one_name(preset):
    from mamba_rl.baselines.run import describe_baseline

    lines = describe_baseline(make_config(preset, "Rooms-3")).splitlines()  # raises on a name used twice
    names = [line.split("=")[0].strip() for line in lines]
    assert len(names) == len(set(names)) > 15 and "lr" in names
    assert any("(default" in line for line in lines)  # the Rooms family values are marked


def test_bad_baseline_settings_are_refused_by_name():
    with pytest.raises(ConfigError, match=r"baseline.learning_rate is not a rl2 hyperparameter; known: .*\blr\b"):
        baseline_config(make_config("rl2", "PRN", {"baseline": {"learning_rate": 1e-3}}))
    with pytest.raises(ConfigError, match="agent=dreamer"):
        agent_of("dreamer").check_fields(make_config("mamba", "PRN", {"baseline": {"lr": 1e-3}}))
    with pytest.raises(ConfigError, match=r"deter is not read by agent=rl2 \(preset 'rl2'\): it reads the run "):
        agent_of("rl2").check_fields(make_config("rl2", "PRN", {"deter": 64}), given=["deter"])
    agent_of("rl2").check_fields(make_config("rl2", "PRN"), given=["eval_tasks", "baseline.lr", "env_kwargs.x"])
    with pytest.raises(ConfigError, match="num_minibatches"):
        build_baseline(make_config("rl2", "PRN", {"baseline": {"num_tasks": 10}}))
    with pytest.raises(ConfigError, match="image observations; the model-free baselines' policies read vectors"):
        build_baseline(make_config("rl2", "VisualReacher"))
    with pytest.raises(ConfigError, match="rollout_steps=7: an env without a functional form is collected in whole"):
        build_baseline(make_config("rl2", "Reacher-1", {"baseline": {"rollout_steps": 7}}))


def test_the_step_wise_policy_scores_what_the_jitted_evaluation_scores():
    """The pictures act step by step (sub-episode starts, previous actions and the time rebuilt on the host);
    with a goal radius that rewards every step differently, any mistake there changes the return."""
    from mamba_rl.viz.policy_pictures import policy_meta_episode

    config = make_config("rl2", "PRN", {"baseline": {"num_tasks": 8, "num_minibatches": 4},
                                        "env_kwargs": {"goal_radius": 2.0, "sub_episode_length": 20}})
    agent = build_baseline(config)
    params = agent.init(jax.random.PRNGKey(3)).params
    leaves, tree = jax.tree_util.tree_flatten(params)  # random weights of scale ~0.5: a policy that moves
    keys = jax.random.split(jax.random.PRNGKey(4), len(leaves))
    params = tree.unflatten([0.5 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])
    policy = BaselinePolicy(config, agent, params)
    for task_seed in (5, 6):
        stepped = policy_meta_episode(policy, task_seed)["sub_episode_returns"]
        jitted = policy.held_out_evaluation(1, task_seed).sub_returns[0]
        assert np.abs(stepped).min() > 0.1
        np.testing.assert_allclose(stepped, jitted, rtol=1e-4, atol=1e-4)


def interrupt_after_the_first_iteration(run) -> None:
    """From a thread: SIGINT to this process once the run has logged its first training iteration."""
    import os
    import signal
    import threading
    import time

    def wait_and_interrupt():
        deadline = time.monotonic() + 120
        metrics = run / "metrics.jsonl"
        while time.monotonic() < deadline and not (
                metrics.exists() and '"train/episode_return"' in metrics.read_text()):
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=wait_and_interrupt, daemon=True).start()


@pytest.mark.slow
def test_rl2_run_directory_ctrl_c_exact_resume_and_eval(tmp_path, capsys):
    from mamba_rl.checkpoint import Checkpointer

    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    assert cli.main(["train", "--env", "PRN", "--preset", "rl2", "--steps", "9600", "--logdir", str(straight),
                     "--no-progress", *TINY]) == 0
    interrupt_after_the_first_iteration(stopped)
    assert cli.main(["train", "--env", "PRN", "--preset", "rl2", "--steps", "9600", "--logdir", str(stopped),
                     "--no-progress", *TINY]) == 130  # Ctrl-C: `latest` saved after the iterations under way
    assert "resume with:" in capsys.readouterr().err
    with Checkpointer(stopped / "checkpoints") as checkpointer:
        saved = checkpointer.latest_step("latest")
    assert saved in (2400, 4800, 7200) and not list((stopped / "checkpoints").rglob("*tmp*"))
    with open(stopped / "metrics.jsonl", "a") as file:  # a row logged after the checkpoint by a run then killed
        file.write(json.dumps({"step": saved + 2400, "train/policy_loss": 123.0}) + "\n")
    assert cli.main(["train", "--logdir", str(stopped), "--resume", "--no-progress"]) == 0
    for run in (straight, stopped):
        files = {p.name for p in run.iterdir()}
        assert {"config.json", "metrics.jsonl", "eval_final.json", "tb", "checkpoints"} <= files
    rows = read_metrics(straight)
    train_rows = [r for r in rows if "train/episode_return" in r]
    assert [r["step"] for r in train_rows] == [2400, 4800, 7200, 9600]  # one row per iteration (8 tasks x 300)
    assert [r["step"] for r in rows if "eval/return_mean" in r] == [0, 2400, 4800, 7200, 9600]
    # the whole state (rollout envs, hidden states, normaliser, RNG) is in the checkpoint: the resumed run's
    # iterations after it are the uninterrupted run's
    assert [r["step"] for r in read_metrics(stopped)] == [r["step"] for r in rows]  # the stray row is gone
    resumed = {r["step"]: r for r in read_metrics(stopped) if "train/episode_return" in r}
    for row in train_rows:
        if row["step"] > saved:
            assert row["train/policy_loss"] == resumed[row["step"]]["train/policy_loss"]
    final = [json.loads((run / "eval_final.json").read_text()) for run in (straight, stopped)]
    assert final[0]["return_mean"] == final[1]["return_mean"] and final[0]["env_steps"] == 9600
    capsys.readouterr()
    assert cli.main(["eval", str(straight), "--checkpoint", "latest", "--episodes", "10"]) == 0
    written = json.loads((straight / "eval_latest.json").read_text())
    assert written["return_mean"] == pytest.approx(final[0]["return_mean"])  # the same 10 held-out tasks
    assert written["task_set_hash"] == final[0]["task_set_hash"]


def test_max_hours_ends_a_run_with_its_final_evaluation_and_a_resume_may_raise_it(tmp_path, capsys):
    from mamba_rl.sweep import plan_sweep, train_one

    # the wall-clock budget (the loop's, so any agent's): spent after the first iteration, then the final evaluation
    run = tmp_path / "PRN" / "rl2" / "seed_0"  # where a sweep of PRN x rl2 puts seed 0
    assert cli.main(["train", "--env", "PRN", "--preset", "rl2", "--steps", "9600", "--logdir", str(run),
                     "--no-progress", "--set", "max_hours=1e-9", *TINY]) == 0
    assert "wall-clock budget of 1e-09 h reached at env step 2,400 of 9,600" in capsys.readouterr().out
    final = json.loads((run / "eval_final.json").read_text())
    assert final["stopped_by"] == "max_hours" and final["env_steps"] == 2400
    # a sweep with the same budget counts it done; one that raises max_hours resumes it
    overrides = {"max_hours": 1e-9, "baseline": {"num_tasks": 8, "num_minibatches": 4}, "eval_tasks": 10,
                 "eval_every": 2400, "checkpoint_every": 2400, "log_every": 1}
    [same] = plan_sweep(["PRN"], ["rl2"], [0], 9600, tmp_path, overrides)
    [raised] = plan_sweep(["PRN"], ["rl2"], [0], 9600, tmp_path, {**overrides, "max_hours": 1.0})
    assert (same.status, raised.status) == ("done", "extended")
    # the sweep gives the extended run its raised max_hours, so that it trains on to its step budget
    by_cli = tmp_path / "by_cli"
    shutil.copytree(run, by_cli)
    outcome = train_one(*raised.job())
    assert outcome["status"] == "done", outcome
    final = json.loads((run / "eval_final.json").read_text())
    assert final["env_steps"] == 9600 and "stopped_by" not in final
    assert json.loads((run / "config.json").read_text())["max_hours"] == 1.0
    # --resume may change max_hours, as it may change --steps; the run then goes on to its step budget
    assert cli.main(["train", "--logdir", str(by_cli), "--resume", "--no-progress", "--set", "max_hours=0"]) == 0
    final = json.loads((by_cli / "eval_final.json").read_text())
    assert final["env_steps"] == 9600 and "stopped_by" not in final
    assert json.loads((by_cli / "config.json").read_text())["max_hours"] == 0


def test_sweep_estimates_a_baseline_from_its_iteration_time():
    from mamba_rl.sweep import PlannedRun, Timing, estimate_run_s

    config = make_config("rl2", "PRN", {"steps": 1_000_000, "eval_every": 500_000})
    timing = Timing(update_s=2.0, compile_s=30.0, step_call_s=0.0, sequence_length=0, num_sub_episodes=3,
                    meta_episode_length=300, iteration_steps=76_800, eval_s=1.0)
    run = PlannedRun(env_id="PRN", preset="rl2", seed=0, config=config, run_dir=None)
    run.status, run.env_steps, run.target_steps = "new", 0, 1_000_000
    assert estimate_run_s(run, timing) == pytest.approx(30.0 + 14 * 2.0 + 3 * 1.0)  # ceil(1M / 76.8k) iterations


def test_sweep_budgets_per_preset(tmp_path):
    from mamba_rl.sweep import plan_sweep, preset_budgets

    runs = plan_sweep(["PRN"], ["mamba", "rl2"], [0], [(None, 1000), ("rl2", 5000)], tmp_path)
    assert {(r.preset, r.config.steps, r.target_steps) for r in runs} == {("mamba", 1000, 1000), ("rl2", 5000, 5000)}
    with pytest.raises(ConfigError, match="no step budget for mamba"):
        preset_budgets([("rl2", 5000)], ["mamba", "rl2"])
    with pytest.raises(ConfigError, match="hyperx is not one of the swept presets"):
        preset_budgets([(None, 10), ("hyperx", 5000)], ["mamba", "rl2"])
    with pytest.raises(ConfigError, match="more than once"):
        preset_budgets([(None, 10), (None, 20)], ["mamba"])


@pytest.mark.slow
def test_a_baseline_sweep_is_evaluated_and_reported(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "--env", "PRN", "--preset", "rl2", "varibad-local", "--seeds", "1", "--steps", "4800",
                     "--out", str(out), "--no-progress", *TINY]) == 0
    assert cli.main(["evaluate-sweep", str(out), "--episodes", "10"]) == 0
    assert cli.main(["report", str(out)]) == 0
    index = json.loads((out / "sweep_eval.json").read_text())
    assert sorted(r["preset"] for r in index["runs"]) == ["rl2", "varibad-local"]
    report = (out / "report.md").read_text()
    assert "| PRN |" in report and "paper: RL2" in report and "paper: VariBAD-Local" in report


@pytest.mark.slow
def test_hyperx_preset_trains_resumes_and_anneals_over_the_budget(tmp_path, capsys):
    """(varibad-local is trained by the sweep test, varibad in test_baselines_varibad.py)"""
    preset = "hyperx"
    run = tmp_path / preset
    small = ["--set", "baseline.buffer_size=64", "--set", "baseline.batch_tasks=4"]
    assert cli.main(["train", "--env", "PRN", "--preset", preset, "--steps", "2400", "--logdir", str(run),
                     "--no-progress", *TINY, *small]) == 0
    assert cli.main(["train", "--logdir", str(run), "--resume", "--steps", "4800", "--no-progress"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["agent"] == "hyperx" and config["steps"] == 4800
    rows = read_metrics(run)
    assert [r["step"] for r in rows if "train/episode_return" in r] == [2400, 4800]
    train_rows = [r for r in rows if "train/episode_return" in r]
    assert all(np.isfinite(v) for r in train_rows for k, v in r.items() if k.startswith("train/"))
    # the bonuses anneal over the run's budget: 2,400 steps, then 4,800 once resumed
    assert [r["train/bonus_weight"] for r in train_rows] == [1.0, 0.5]
    assert all(r["train/rnd_bonus"] > 0 and r["train/vae_bonus"] > 0 and r["train/rnd_loss"] > 0 for r in train_rows)
    final = json.loads((run / "eval_final.json").read_text())
    assert final["env_steps"] == 4800 and final["episodes"] == 10


def test_a_baseline_budget_between_iterations_says_where_it_ends(tmp_path):
    from types import SimpleNamespace

    from mamba_rl.baselines.learner import run_learner

    config = make_config("rl2", "PRN", {"steps": 2000, "baseline": {"num_tasks": 8, "num_minibatches": 4}})
    learner = run_learner(config, tmp_path, resuming=False)
    messages = []
    try:
        learner.start(SimpleNamespace(message=messages.append), lambda: None)
        assert learner.planned_steps == 2400  # whole iterations of 8 tasks x 300 steps
    finally:
        learner.close()
    assert messages == ["--steps 2,000 = 1 iteration of 2,400 env steps: runs 2,400"]


def test_train_with_a_baseline_preset_refuses_fields_it_does_not_read(tmp_path, capsys):
    assert cli.main(["train", "--preset", "rl2", "--set", "deter=64", "--logdir", str(tmp_path / "a")]) == 2
    assert "deter is not read by agent=rl2" in capsys.readouterr().err
    assert cli.main(["train", "--preset", "rl2", "--set", "lr=1e-3", "--logdir", str(tmp_path / "b")]) == 2
    assert "--set baseline.lr=..." in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
