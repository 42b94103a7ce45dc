"""Training runs: one loop (`loop.RunLoop`) that owns the run directory and drives a learner (`learner.py` says
what a learner provides): MAMBA / Dreamer (`dreamer.py`), several Dreamer seeds at once (`seeds.py`), or a
model-free baseline (`mamba_rl.baselines.learner`). `agents.py` says which learner each `config.agent` uses."""
