"""Reacher-N's record (envs/family.py): Reacher-1 .. Reacher-4 (``ReacherN(num_goals=...)`` builds any other N)."""

from mamba_rl.envs.families.reacher.env import (
    NUM_SUB_EPISODES,
    default_sub_episode_length,
    dm_control_available,
    reacher_action_space,
    reacher_observation_space,
)
from mamba_rl.envs.family import EnvId, FamilySpec

_PICTURE = "mamba_rl.envs.families.reacher.picture"


def _reacher_id(num_goals: int) -> EnvId:
    return EnvId(f"mamba_rl/Reacher{num_goals}-v0", f"Reacher-{num_goals}", kwargs={"num_goals": num_goals},
                 description=f"two-link arm finds {num_goals} hidden goal(s) in order (dm_control reacher)",
                 listing=dict(observation_space=str(reacher_observation_space()),
                              action_space=str(reacher_action_space()),
                              T=default_sub_episode_length(num_goals), K=NUM_SUB_EPISODES))


SPEC = FamilySpec(
    name="Reacher",
    title="Reacher-N",
    description="two-link arm finds N hidden goals in order (dm_control reacher)",
    ids=tuple(_reacher_id(n) for n in range(1, 5)),
    entry_point="mamba_rl.envs.families.reacher.env:ReacherN",
    # The reference's reacher config: the world-model horizon grows from 50 over 2.5M real env steps (its
    # `reach_wm_horizon_limit` 5e6 counts its doubled step counter); the physics learning rates.
    training_defaults=dict(train_ratio=0.03, encoder_layers=2, wm_horizon_steps=2_500_000,
                           model_lr=2e-4, actor_lr=6e-5, critic_lr=6e-5),
    picture=f"{_PICTURE}:draw",
    trained_position=f"{_PICTURE}:fingertip",
    trained_picture=f"{_PICTURE}:draw_trained",
    extra="mujoco",
    extra_available=dm_control_available,
    order=50,
)
