"""Rooms-N's record (envs/family.py): Rooms-1 .. Rooms-8 (``Rooms(num_rooms=...)`` builds any other N)."""

from mamba_rl.envs.families.rooms import picture
from mamba_rl.envs.families.rooms.env import Rooms
from mamba_rl.envs.families.rooms.policy import rooms_reference_policy, rooms_reference_policy_init
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture

SPEC = FamilySpec(
    name="Rooms",
    title="Rooms-N",
    description="a row of N rooms; find the goal hidden in a corner of each, in order",
    ids=tuple(EnvId(f"mamba_rl/Rooms{n}-v0", f"Rooms-{n}", kwargs={"num_rooms": n}) for n in range(1, 9)),
    make=Rooms,
    # The reference's config for this env; the world-model horizon grows from 50 over its `reach_wm_horizon_limit`
    # 5e6, which counts its doubled step counter: 2.5M real env steps.
    training_defaults=dict(train_ratio=0.1, imag_horizon=2, encoder_layers=4, wm_horizon_steps=2_500_000),
    scripted=ScriptedPicture(rooms_reference_policy, rooms_reference_policy_init, picture.policy_kwargs,
                             picture.position, picture.draw_task, picture.figure_size, picture.PATH_SPREAD),
    order=40,
)
