"""The visual Reacher: Reacher-1 seen through 64 x 64 RGB images (the `mujoco` extra)."""
