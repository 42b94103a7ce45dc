"""Humanoid-Dir's record (envs/family.py)."""

from mamba_rl.envs.families.humanoid_dir.env import (
    DESCRIPTION,
    NUM_SUB_EPISODES,
    SUB_EPISODE_LENGTH,
    humanoid_action_space,
    humanoid_observation_space,
    mujoco_available,
)
from mamba_rl.envs.family import EnvId, FamilySpec

_PICTURE = "mamba_rl.envs.families.humanoid_dir.picture"

SPEC = FamilySpec(
    name="HumanoidDir",
    title="Humanoid-Dir",
    description=DESCRIPTION,
    ids=(EnvId("mamba_rl/HumanoidDir-v0", "HumanoidDir",
               listing=dict(observation_space=str(humanoid_observation_space()),
                            action_space=str(humanoid_action_space()), T=SUB_EPISODE_LENGTH, K=NUM_SUB_EPISODES)),),
    entry_point="mamba_rl.envs.families.humanoid_dir.env:HumanoidDir",
    # The reference gives no Humanoid-Dir train ratio; Reacher's is used (docs/mamba.md, deviations). The world-model
    # horizon grows from 50 over 7.5M real env steps (the reference's 15e6 of its doubled counter).
    training_defaults=dict(train_ratio=0.03, encoder_layers=2, wm_horizon_steps=7_500_000,
                           model_lr=2e-4, actor_lr=6e-5, critic_lr=6e-5),
    picture=f"{_PICTURE}:draw",
    trained_position=f"{_PICTURE}:centre_of_mass",
    trained_picture=f"{_PICTURE}:draw_trained",
    trained_render=True,  # the picture's inset
    extra="mujoco",
    extra_available=mujoco_available,
    order=80,
)
