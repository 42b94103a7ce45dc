"""PRN's record (envs/family.py)."""

from mamba_rl.envs.families.prn import picture
from mamba_rl.envs.families.prn.env import PointRobotNavigation
from mamba_rl.envs.families.prn.policy import prn_reference_policy, prn_reference_policy_init
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture

SPEC = FamilySpec(
    name="PRN",
    title="PRN",
    description=PointRobotNavigation.description,
    ids=(EnvId("mamba_rl/PRN-v0", "PRN"),),
    make=PointRobotNavigation,
    # The reference's PRN config (docs/mamba.md, "From the reference code"): no horizon schedule (its initial world-model
    # horizon is the whole meta-episode).
    training_defaults=dict(train_ratio=0.01, imag_horizon=2, encoder_layers=4, wm_horizon_steps=0),
    scripted=ScriptedPicture(prn_reference_policy, prn_reference_policy_init, picture.no_extra_kwargs,
                             picture.position, picture.draw_task, picture.figure_size),
    order=10,
)
