"""Model-free meta-RL baselines: a shared recurrent PPO, RL2, VariBAD (and VariBAD-Local) and HyperX, collected
under jit on the functional (pure-JAX) environments and on the host through Gymnasium vector envs on the others.

* ``ppo``: GAE, the clipped PPO loss, reward normalisation and the minibatch update over whole meta-episodes.
* ``recurrent_policy``: the GRU actor-critic and its action distributions.
* ``rollout``: jitted collection over many parallel tasks (auto-reset into new tasks).
* ``host_path``: collection through a ``VectorMetaEnv`` (whole meta-episodes per iteration, the same arrays) for
  the envs without a functional form.
* ``rl2``: RL2 (hyperparameters, initialisation, one compiled loop of collection + PPO update).
* ``belief``: VariBAD's VAE (recurrent encoder, reward decoder, ELBO) and its buffer of meta-episodes; its
  ``decode_window`` makes VariBAD-Local (each belief decodes only the transitions around its own step).
* ``varibad``: VariBAD (a PPO policy on the VAE's belief, gradients stopped; the VAE trained beside it).
* ``hyperx``: HyperX (VariBAD plus annealed bonuses for hyper-state novelty, by RND, and for the VAE's error).
* ``held_out``: the deterministic policy on the project's fixed held-out tasks.
* ``trainer``: ``train_rl2`` / ``train_varibad`` / ``train_hyperx``, a thin training loop with logging and
  held-out evaluation.
* ``hyperparameters``: a config's hyperparameters by name through its nested groups (``lr`` is ``ppo.lr``).
* ``run``: the presets ``rl2`` / ``varibad`` / ``varibad-local`` / ``hyperx``: a run directory as MAMBA's.
"""

from mamba_rl.baselines.hyperx import HyperX, HyperXConfig
from mamba_rl.baselines.rl2 import RL2, RL2Config
from mamba_rl.baselines.trainer import TrainResult, train_agent, train_hyperx, train_rl2, train_varibad
from mamba_rl.baselines.varibad import VariBAD, VariBADConfig

__all__ = ["HyperX", "HyperXConfig", "RL2", "RL2Config", "TrainResult", "VariBAD", "VariBADConfig", "train_agent",
           "train_hyperx", "train_rl2", "train_varibad"]
