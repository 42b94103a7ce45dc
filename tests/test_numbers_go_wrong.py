"""NaN or inf from the environment or in a baseline's losses stops the run, naming the step and what went wrong,
and leaves `best` and `latest` as they were (the run's losses are checked in test_train.py)."""

import numpy as np
import pytest

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.config import make_config
from mamba_rl.runs.learner import TrainingDiverged
from mamba_rl.runs.loop import RunLoop

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=8, batch_size=2, bins=31, head_layers=1, env_kwargs={"sub_episode_length": 10,
            "num_sub_episodes": 2}, num_envs=2, prefill_episodes=2, pretrain_updates=2, train_ratio=0.1, steps=400,
            eval_tasks=4, eval_every=100, checkpoint_every=100, log_every=100, tensorboard=False)


def saved_steps(run_dir) -> tuple:
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        return checkpointer.latest_step("latest"), checkpointer.latest_step("best")


@pytest.mark.slow
@pytest.mark.parametrize("part", ["reward", "observation"])
def test_a_non_finite_env_output_stops_the_run_and_keeps_its_checkpoints(tmp_path, part):
    trainer = RunLoop.new(make_config("mamba", "PRN", TINY), tmp_path / "run", progress=False)
    real_step = trainer.learner.env.step

    def poisoned(actions):
        step = real_step(actions)
        if trainer.env_steps < 150:
            return step
        if part == "reward":
            return step._replace(reward=np.where(np.arange(len(step.reward)) == 1, np.inf, step.reward))
        obs = np.array(step.obs)
        obs[1, 0] = np.nan
        return step._replace(obs=obs)

    trainer.learner.env.step = poisoned
    try:
        with pytest.raises(TrainingDiverged, match=rf"non-finite {part} at env step 15\d .*env 1.*env step 100\)"):
            trainer.train()
    finally:
        trainer.close()
    assert saved_steps(tmp_path / "run") == (100, 100)  # neither overwritten after the bad step


@pytest.mark.slow
def test_a_baseline_whose_losses_turn_non_finite_stops_without_saving(tmp_path):
    config = make_config("rl2", "PRN", {"steps": 9600, "eval_every": 2400, "checkpoint_every": 2400, "eval_tasks": 4,
                                        "tensorboard": False, "baseline": {"num_tasks": 8, "num_minibatches": 4}})
    trainer = RunLoop.new(config, tmp_path / "run", progress=False)
    real = trainer.learner.agent.train_iterations
    calls = []

    def diverging(state, num_iterations):
        state, metrics = real(state, num_iterations=num_iterations)
        calls.append(1)
        if len(calls) == 2:
            metrics = {**metrics, "policy_loss": metrics["policy_loss"] * np.nan}
        return state, metrics

    trainer.learner.agent.train_iterations = diverging
    try:
        with pytest.raises(TrainingDiverged, match=r"non-finite policy_loss in iterations 2\.\.2.*env step 2400\)"):
            trainer.train()
    finally:
        trainer.close()
    latest, best = saved_steps(tmp_path / "run")
    assert latest == 2400 and best in (0, 2400)  # what the first iteration's evaluation saved, nothing after
