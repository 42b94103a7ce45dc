"""Pictures of meta-episodes: the scripted reference policies run on one task, drawn as in the paper's Figure 1.

``scripted_meta_episode(env_id, seed)`` runs a family's scripted policy through one meta-episode and returns
its trajectory; ``plot_meta_episode(episode, path)`` draws the task and the trajectory (one colour per
sub-episode) to a PNG (``meta_episode_figure(episode)``: the matplotlib Figure, unsaved). ``mamba-rl envs --show
ID`` does both from the command line.
"""

from mamba_rl.viz.trajectories import meta_episode_figure, plot_meta_episode, scripted_env_ids, scripted_meta_episode

__all__ = ["meta_episode_figure", "plot_meta_episode", "scripted_env_ids", "scripted_meta_episode"]
