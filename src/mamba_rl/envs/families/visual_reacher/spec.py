"""The visual Reacher's record (envs/family.py). Its pictures are Reacher-N's."""

from mamba_rl.envs.families.reacher.env import dm_control_available, reacher_action_space
from mamba_rl.envs.families.visual_reacher.env import (
    DESCRIPTION,
    VISUAL_NUM_SUB_EPISODES,
    VISUAL_SUB_EPISODE_LENGTH,
    visual_observation_space,
)
from mamba_rl.envs.family import EnvId, FamilySpec

_PICTURE = "mamba_rl.envs.families.reacher.picture"

SPEC = FamilySpec(
    name="VisualReacher",
    title="Visual Reacher",
    description=DESCRIPTION,
    ids=(EnvId("mamba_rl/VisualReacher-v0", "VisualReacher",
               listing=dict(observation_space=str(visual_observation_space()), action_space=str(reacher_action_space()),
                            T=VISUAL_SUB_EPISODE_LENGTH, K=VISUAL_NUM_SUB_EPISODES)),),
    entry_point="mamba_rl.envs.families.visual_reacher.env:VisualReacher",
    # As Reacher-N (the reference's reacher config).
    training_defaults=dict(train_ratio=0.03, encoder_layers=2, wm_horizon_steps=2_500_000,
                           model_lr=2e-4, actor_lr=6e-5, critic_lr=6e-5),
    picture=f"{_PICTURE}:draw",
    trained_position=f"{_PICTURE}:fingertip",
    trained_picture=f"{_PICTURE}:draw_trained",
    extra="mujoco",
    extra_available=dm_control_available,
    order=70,
)
