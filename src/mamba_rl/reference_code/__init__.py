"""The paper's own PyTorch code (github zoharri/mamba), run from a checkout under its own interpreter.

`timing.py` runs under mamba-rl's interpreter: `mamba-rl bench --reference-dir`. `reference_checkout.py` and
`update_worker.py` also run under the reference's (torch, gym 0.23), where mamba_rl is not installed: their module
level is the standard library only, and they import each other by their bare names (a script's own folder, or the
PYTHONPATH that `reference_checkout.child_environment` sets, puts them on sys.path).
"""
