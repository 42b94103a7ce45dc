"""Panda Reacher: panda-gym's Panda arm finds a hidden goal from images (the `panda` extra)."""
