"""Panda Reacher's record (envs/family.py)."""

from mamba_rl.envs.families.panda_reacher.env import (
    DESCRIPTION,
    NUM_SUB_EPISODES,
    SUB_EPISODE_LENGTH,
    panda_action_space,
    panda_observation_space,
    pybullet_available,
)
from mamba_rl.envs.family import EnvId, FamilySpec

_PICTURE = "mamba_rl.envs.families.panda_reacher.picture"

SPEC = FamilySpec(
    name="PandaReacher",
    title="Panda Reacher",
    description=DESCRIPTION,
    ids=(EnvId("mamba_rl/PandaReacher-v0", "PandaReacher",
               listing=dict(observation_space=str(panda_observation_space()), action_space=str(panda_action_space()),
                            T=SUB_EPISODE_LENGTH, K=NUM_SUB_EPISODES)),),
    entry_point="mamba_rl.envs.families.panda_reacher.env:PandaReacher",
    # The reference's panda config: the world-model horizon grows from 50 over 2.5M real env steps; the physics
    # learning rates.
    training_defaults=dict(train_ratio=0.06, encoder_layers=2, wm_horizon_steps=2_500_000,
                           model_lr=2e-4, actor_lr=6e-5, critic_lr=6e-5),
    picture=f"{_PICTURE}:draw",
    trained_position=f"{_PICTURE}:end_effector",
    trained_picture=f"{_PICTURE}:draw_trained",
    extra="panda",
    extra_available=pybullet_available,
    order=60,
)
