"""Reacher-N: a two-link arm finds N hidden goals in order (dm_control's MuJoCo reacher; the `mujoco` extra)."""
