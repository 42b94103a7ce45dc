"""Humanoid-Dir: Gymnasium's MuJoCo humanoid walks in a hidden direction (the `mujoco` extra)."""
