"""Escape Room's record (envs/family.py)."""

from mamba_rl.envs.families.escape_room import picture
from mamba_rl.envs.families.escape_room.env import EscapeRoom
from mamba_rl.envs.families.escape_room.policy import escape_room_reference_policy, escape_room_reference_policy_init
from mamba_rl.envs.families.prn.picture import no_extra_kwargs, position
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture

SPEC = FamilySpec(
    name="EscapeRoom",
    title="Escape Room",
    description=EscapeRoom.description,
    ids=(EnvId("mamba_rl/EscapeRoom-v0", "EscapeRoom"),),
    make=EscapeRoom,
    # The reference's config for this env: no horizon schedule (its initial horizon is the whole meta-episode).
    training_defaults=dict(train_ratio=0.2, imag_horizon=10, encoder_layers=4, wm_horizon_steps=0),
    scripted=ScriptedPicture(escape_room_reference_policy, escape_room_reference_policy_init, no_extra_kwargs,
                             position, picture.draw_task, picture.figure_size),
    order=30,
)
