"""The DreamerV3 world-model agent; MAMBA and the Dreamer baselines are presets of it."""
