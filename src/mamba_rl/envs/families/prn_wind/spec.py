"""PRN-Wind's record (envs/family.py). Its pictures are PRN's."""

from mamba_rl.envs.families.prn import picture
from mamba_rl.envs.families.prn_wind.env import PointRobotWind
from mamba_rl.envs.families.prn_wind.policy import prn_wind_reference_policy, prn_wind_reference_policy_init
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture

SPEC = FamilySpec(
    name="PRN-Wind",
    title="PRN-Wind",
    description=PointRobotWind.description,
    ids=(EnvId("mamba_rl/PRN-Wind-v0", "PRN-Wind"),),
    make=PointRobotWind,
    # The reference's config for this env: no horizon schedule (its initial horizon is the whole meta-episode).
    training_defaults=dict(train_ratio=0.2, imag_horizon=10, encoder_layers=4, wm_horizon_steps=0),
    scripted=ScriptedPicture(prn_wind_reference_policy, prn_wind_reference_policy_init, picture.no_extra_kwargs,
                             picture.position, picture.draw_task, picture.figure_size),
    order=20,
)
