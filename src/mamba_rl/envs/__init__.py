"""Meta-RL task families, the meta-episode wrapper and the environment registry."""
