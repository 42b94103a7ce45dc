"""Image environments end to end: the MetaEpisode dict observation, vector envs, the conv encoder / decoder, replay,
a tiny training run and a loaded policy, on a small pixel task defined here."""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mamba_rl.config import make_config
from mamba_rl.dreamer.nets import ImageDecoder, ImageEncoder, image_stages
from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY
from mamba_rl.envs.registry import make_vector
from mamba_rl.load import load_policy
from mamba_rl.run_setup import make_env
from mamba_rl.replay import MetaEpisodeReplay
from mamba_rl.runs.dreamer import replay_bytes_per_step, replay_memory_note
from mamba_rl.runs.loop import train

SIZE = 16


class PixelDot(gymnasium.Env):
    """A dot on a 16 x 16 picture moves with the action; a hidden goal cell pays 1 while the dot is on it."""

    observation_space = gymnasium.spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    sub_episode_length = 6
    num_sub_episodes = 2

    def __init__(self):
        self.goal = np.array([3, 3])
        self.position = np.array([SIZE // 2, SIZE // 2])

    def sample_task(self, rng):
        return rng.integers(0, SIZE, size=2)

    def set_task(self, task):
        self.goal = np.asarray(task)

    def _image(self):
        image = np.zeros((SIZE, SIZE, 3), np.uint8)
        image[self.position[0], self.position[1]] = (255, 200, 100)
        return image

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = np.array([SIZE // 2, SIZE // 2])
        return self._image(), {}

    def step(self, action):
        move = np.round(np.clip(action, -1, 1) * 2).astype(int)
        self.position = np.clip(self.position + move, 0, SIZE - 1)
        reward = float(np.array_equal(self.position, self.goal))
        return self._image(), reward, False, False, {}


gymnasium.register("test_pixels/PixelDot-v0", entry_point=PixelDot, disable_env_checker=True)


def test_meta_episode_gives_image_and_features():
    env = MetaEpisode(PixelDot())
    assert isinstance(env.observation_space, gymnasium.spaces.Dict)
    assert env.observation_space[IMAGE_KEY].shape == (SIZE, SIZE, 3)
    assert env.observation_space[VECTOR_KEY].shape == (2,)  # last reward, t / H
    obs, _ = env.reset(seed=0, options={"task": np.array([8, 9])})
    assert obs[IMAGE_KEY].dtype == np.uint8 and obs[IMAGE_KEY][8, 8].tolist() == [255, 200, 100]
    np.testing.assert_allclose(obs[VECTOR_KEY], [0.0, 0.0])
    obs, reward, _, _, _ = env.step(np.array([0.0, 0.5], np.float32))  # to (8, 9): the goal
    assert reward == 1.0
    np.testing.assert_allclose(obs[VECTOR_KEY], [1.0, 1 / 12])
    assert obs[IMAGE_KEY][8, 9].tolist() == [255, 200, 100] and obs[IMAGE_KEY][8, 8].sum() == 0
    assert env.observation_space.contains(obs)


def test_vector_env_batches_the_dict():
    vector = make_vector("test_pixels/PixelDot-v0", num_envs=3, seed=0)
    assert vector.image_shape == (SIZE, SIZE, 3) and vector.obs_dim == 2
    obs = vector.reset()
    assert obs[IMAGE_KEY].shape == (3, SIZE, SIZE, 3) and obs[VECTOR_KEY].shape == (3, 2)
    for _ in range(12):
        step = vector.step(np.ones((3, 2), np.float32))
    assert step.is_last.all() and step.obs[IMAGE_KEY].dtype == np.uint8
    assert step.obs[VECTOR_KEY][:, 1] == pytest.approx(1.0)
    step = vector.step(np.zeros((3, 2), np.float32))  # auto-reset
    assert step.is_first.all() and (step.obs[IMAGE_KEY][:, SIZE // 2, SIZE // 2] == [255, 200, 100]).all()


def test_vector_env_without_features_still_has_a_vector():
    vector = make_vector("test_pixels/PixelDot-v0", num_envs=1, seed=0, reward_in_obs=False, time_in_obs=False)
    assert vector.obs_dim == 0 and vector.reset()[VECTOR_KEY].shape == (1, 0)


@pytest.mark.slow
@pytest.mark.parametrize("shape, stages, grid", [((64, 64, 3), 4, 4), ((16, 16, 3), 2, 4), ((8, 8, 1), 1, 4)])
def test_conv_encoder_and_decoder_shapes(shape, stages, grid):
    assert image_stages(shape) == stages
    encoder = ImageEncoder(shape, depth=4, rngs=nnx.Rngs(0))
    assert encoder.embed_dim == grid * grid * 4 * 2 ** (stages - 1)
    images = jnp.zeros((2, 5, *shape), jnp.uint8)
    assert encoder(images).shape == (2, 5, encoder.embed_dim)
    decoder = ImageDecoder(10, shape, depth=4, rngs=nnx.Rngs(0))
    assert decoder(jnp.zeros((2, 5, 10))).shape == (2, 5, *shape)
    assert decoder.loss(jnp.zeros((2, 5, 10)), images).shape == (2, 5)


@pytest.mark.slow
def test_conv_chunks_give_the_same_values_and_gradients():
    """conv_chunk only changes how many frames the convs take at a time (and what the backward pass keeps): the
    embeddings, the decoder's losses and every gradient match the all-at-once networks, a short last chunk too."""
    images = jnp.asarray(np.random.default_rng(0).integers(0, 256, (3, 7, 16, 16, 3)), jnp.uint8)  # 21 frames
    feat = jnp.asarray(np.random.default_rng(1).normal(size=(3, 7, 10)), jnp.float32)
    results = []
    for chunk in (0, 4):
        encoder = ImageEncoder((16, 16, 3), depth=4, chunk=chunk, rngs=nnx.Rngs(0))
        decoder = ImageDecoder(10, (16, 16, 3), depth=4, chunk=chunk, rngs=nnx.Rngs(1))

        def objective(encoder, decoder):
            embed, losses = encoder(images), decoder.loss(feat, images)  # [3, 7, E], [3, 7]
            return jnp.sum(embed * jnp.arange(embed.shape[-1])) * 1e-3 + jnp.sum(losses * jnp.arange(7)), (embed,
                                                                                                            losses)

        (_, outputs), grads = nnx.value_and_grad(objective, argnums=(0, 1), has_aux=True)(encoder, decoder)
        results.append(jax.tree_util.tree_leaves((outputs, nnx.state(grads[0]), nnx.state(grads[1]))))
    assert len(results[0]) == len(results[1]) > 4
    for whole, chunked in zip(*results):
        np.testing.assert_allclose(chunked, whole, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(whole))))


def test_image_size_not_divisible_is_refused():
    with pytest.raises(ValueError, match="not divisible"):
        image_stages((84, 84, 3))


def test_image_decoder_learns_to_reconstruct():
    """A few Adam steps on one image make the decoder's loss drop: its output really targets pixels / 255 - 0.5."""
    import optax

    decoder = ImageDecoder(4, (16, 16, 3), depth=4, rngs=nnx.Rngs(0))
    graph, params = nnx.split(decoder)
    image = jnp.asarray(np.random.default_rng(0).integers(0, 256, (1, 16, 16, 3)), jnp.uint8)
    feat = jnp.ones((1, 4))
    loss = lambda p: nnx.merge(graph, p).loss(feat, image).mean()  # noqa: E731
    tx = optax.adam(1e-2)
    opt = tx.init(params)
    first = float(loss(params))

    @jax.jit
    def step(params, opt):
        updates, opt = tx.update(jax.grad(loss)(params), opt, params)
        return optax.apply_updates(params, updates), opt

    for _ in range(120):
        params, opt = step(params, opt)
    assert float(loss(params)) < 0.3 * first


def test_replay_keeps_images_as_uint8(tmp_path):
    replay = MetaEpisodeReplay(tmp_path / "replay")
    episode = {"obs": np.zeros((4, 2), np.float32), "image": np.full((4, SIZE, SIZE, 3), 7, np.uint8),
               "action": np.zeros((4, 2), np.float32), "reward": np.zeros(4, np.float32),
               "is_first": np.array([1, 0, 0, 0], bool), "is_last": np.array([0, 0, 0, 1], bool),
               "is_terminal": np.zeros(4, bool)}
    replay.add(episode)
    loaded = MetaEpisodeReplay.load(tmp_path / "replay")
    sample = loaded.sample_full(np.random.default_rng(0), 2, 4)
    assert sample["image"].dtype == np.uint8 and sample["image"].shape == (2, 4, SIZE, SIZE, 3)
    assert (sample["image"] == 7).all()
    stored = next((tmp_path / "replay").glob("*.npz"))
    assert stored.stat().st_size < 4 * SIZE * SIZE * 3  # smaller than the raw images alone: written compressed


@pytest.mark.slow
def test_tiny_training_run_on_an_image_env(tmp_path):
    tiny = {"deter": 32, "hidden": 16, "stoch": 4, "classes": 4, "units": 16, "encoder_units": 16, "cnn_depth": 4,
            "encoder_layers": 1, "batch_size": 2, "imag_starts": 4, "wm_indices": 4, "num_envs": 2,
            "prefill_episodes": 2, "pretrain_updates": 2, "train_ratio": 0.5, "eval_tasks": 3, "eval_every": 10_000,
            "tensorboard": False, "imag_horizon": 3}
    config = make_config("mamba", "test_pixels/PixelDot-v0", {"steps": 36, **tiny})
    summary = train(config, tmp_path / "run", progress=False)
    assert summary["episodes"] == 3
    stored = sorted((tmp_path / "run" / "replay").glob("*.npz"))
    with np.load(stored[0]) as episode:
        assert episode["image"].dtype == np.uint8 and episode["image"].shape == (13, SIZE, SIZE, 3)
        assert episode["obs"].shape == (13, 2)
    # the replay's memory is what replay_bytes_per_step says per stored step (the bound replay_capacity sets)
    replay = MetaEpisodeReplay.load(tmp_path / "run" / "replay", config.replay_capacity)
    env = make_env(config, 1, 0)
    per_step = replay_bytes_per_step(env)
    assert per_step == SIZE * SIZE * 3 + 4 * (2 + 2 + 1) + 3
    assert replay.nbytes == replay.num_steps * per_step
    assert replay_memory_note(env, 1000) is None
    assert "replay_capacity" in replay_memory_note(env, 10**7) and "0.8 kB = 7.9 GB" in replay_memory_note(env, 10**7)
    policy = load_policy(tmp_path / "run", "latest")
    assert policy.agent.image_shape == (SIZE, SIZE, 3)
    obs = {VECTOR_KEY: np.zeros((2, 2), np.float32), IMAGE_KEY: np.zeros((2, SIZE, SIZE, 3), np.uint8)}
    actions = policy.act(obs, np.ones(2, bool))
    assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1.0)
    with pytest.raises(ValueError, match="image env"):
        policy.act(np.zeros((2, 2), np.float32), np.ones(2, bool))
    with pytest.raises(ValueError, match="images of shape"):
        policy.act({VECTOR_KEY: obs[VECTOR_KEY], IMAGE_KEY: np.zeros((2, 8, 8, 3), np.uint8)}, np.ones(2, bool))
