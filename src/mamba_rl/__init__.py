"""mamba-rl: model-based meta-reinforcement learning (MAMBA) in JAX."""

__version__ = "0.1.0"
