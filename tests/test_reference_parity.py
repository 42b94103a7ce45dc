"""The world model matches the MAMBA reference where it was measured to differ: initialisation, the
local-reconstruction pairing, KL at every step, the imagination horizon's meaning.

The reference numbers come from running its own code under PyTorch (`calibration/reference_fixtures.py`),
stored in tests/data so that the suite needs neither PyTorch nor the reference.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mamba_rl.config import make_config
from mamba_rl.dreamer.actor_critic import Actor, actor_loss, Critic, ReturnNorm
from mamba_rl.dreamer.agent import (actor_kwargs, actor_loss_kwargs, critic_kwargs, world_model_kwargs,
                                   world_model_loss_kwargs)
from mamba_rl.dreamer.nets import MLP, ImageDecoder, ImageEncoder
from mamba_rl.dreamer.rssm import RSSM
from mamba_rl.dreamer.world_model import Batch, WorldModel, sample_indices, window_pairs, world_model_loss

DATA = Path(__file__).parent / "data"
WINDOW = json.loads((DATA / "reference_window_pairing.json").read_text())
INIT = json.loads((DATA / "reference_init_variance.json").read_text())


# ----------------------------------------------------------------------------- local-reconstruction pairing

@pytest.mark.parametrize("case", sorted(WINDOW["cases"]))
def test_reference_pairing_matches_the_reference_index_pattern(case):
    c = WINDOW["cases"][case]
    index = jnp.asarray(c["sequence_indices"], jnp.int32)  # [B, L]
    latent, embed_time, target_time, valid = map(np.asarray, window_pairs(index, c["T"], c["w"], "reference"))
    feat_time = np.take_along_axis(np.asarray(index), latent, axis=1)
    np.testing.assert_array_equal(feat_time, c["feat_time"])
    np.testing.assert_array_equal(embed_time, c["embed_time"])  # padding entries copy step 0, as the reference's
    np.testing.assert_array_equal(valid, np.asarray(c["target_mask"], bool))
    mask = np.asarray(c["target_mask"], bool)
    np.testing.assert_array_equal(target_time[mask], np.asarray(c["target_time"])[mask])


def test_reference_pairing_mostly_pairs_another_steps_latent():
    c = WINDOW["cases"]["b"]
    index = jnp.asarray(c["sequence_indices"], jnp.int32)
    latent, _, target_time, _ = map(np.asarray, window_pairs(index, c["T"], c["w"], "reference"))
    feat_time = np.take_along_axis(np.asarray(index), latent, axis=1)
    before_target = np.mean(feat_time == target_time - 1)
    assert before_target == pytest.approx(WINDOW["case_b_stats"]["frac_feat_is_step_before_target"])
    assert before_target < 0.02


def test_local_pairing_keeps_each_latent_with_its_own_window():
    index = jnp.asarray([[0, 5, 9]], jnp.int32)
    latent, embed_time, target_time, valid = map(np.asarray, window_pairs(index, 10, 3, "local"))
    np.testing.assert_array_equal(latent[0], [0, 0, 0, 1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(embed_time[0][valid[0]], [0, 1, 4, 5, 6, 8])  # steps i-1..i+1
    np.testing.assert_array_equal(target_time[0][valid[0]], [1, 2, 5, 6, 7, 9])  # each one's next step
    np.testing.assert_array_equal(valid[0], [False, True, True, True, True, True, True, False, False])


# ----------------------------------------------------------------------------- initialisation

def _reference_inputs():
    """The inputs of the fixture's protocol, drawn in the same order from the same generator."""
    rng = np.random.default_rng(INIT["input_seed"])
    n = INIT["n_samples"]
    classes = rng.integers(0, 16, size=(n, 16))
    z = np.eye(16)[classes].reshape(n, 256)
    a = rng.uniform(-1.0, 1.0, size=(n, 2))
    silu = lambda u: u / (1.0 + np.exp(-u))  # noqa: E731
    x = silu(rng.standard_normal((n, 64)))
    h = rng.uniform(-1.0, 1.0, size=(n, 512))
    e = silu(rng.standard_normal((n, 512)))
    return {"stoch": z, "action": a, "input": x, "deter": h, "embed": e}


def _shares(kernel: np.ndarray, parts: dict[str, np.ndarray]) -> dict[str, float]:
    """kernel [sum(in_i), out], parts in concatenation order -> variance share of each part's projection."""
    variances, start = {}, 0
    for name, x in parts.items():
        w = kernel[start:start + x.shape[1]].astype(np.float64)
        variances[name] = float(np.mean((x @ w) ** 2))
        start += x.shape[1]
    total = sum(variances.values())
    return {name: v / total for name, v in variances.items()}


def _rssm_shares(init: str, seeds=range(5)) -> dict[str, dict[str, float]]:
    inputs = _reference_inputs()
    layers = {"_inp_layers[0]": ("img_in", ("stoch", "action")), "_cell._layer": ("gru", ("input", "deter")),
              "_obs_out_layers[0]": ("post_in", ("deter", "embed"))}
    out = {name: {} for name in layers}
    for seed in seeds:
        rssm = RSSM(512, 2, deter=512, hidden=64, stoch=16, classes=16, unimix=0.01, init=init, rngs=nnx.Rngs(seed))
        for name, (attr, parts) in layers.items():
            kernel = np.asarray(getattr(rssm, attr).kernel[...])
            for part, share in _shares(kernel, {p: inputs[p] for p in parts}).items():
                out[name].setdefault(part, []).append(share)
    return {name: {part: float(np.mean(v)) for part, v in parts.items()} for name, parts in out.items()}


@pytest.mark.slow
def test_rssm_input_variance_shares_at_init_match_the_reference():
    ours = _rssm_shares("reference")
    for layer, parts in ours.items():
        for part, share in parts.items():
            assert share == pytest.approx(INIT["shares"][layer]["mean"][part], abs=0.012), (layer, part)


def test_the_earlier_lecun_init_lets_the_action_swamp_the_latent():
    """The measurement that motivated the change: with one LeCun matrix per input part the 2-d action carries
    most of the img_in variance (the reference: ~4%) -- and shows the parity test above can fail."""
    old = _rssm_shares("lecun", seeds=range(2))
    assert old["_inp_layers[0]"]["action"] > 0.5
    assert old["_cell._layer"]["input"] > 0.3


def _linear_kernels(module) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """(path, kernel, bias) of every linear / conv kernel of a module, in graph (attribute-name) order."""
    found = []
    for path, node in nnx.iter_graph(module):
        if isinstance(node, (nnx.Linear, nnx.Conv, nnx.ConvTranspose)):
            bias = None if node.bias is None else np.asarray(node.bias[...])
            found.append(("/".join(map(str, path)), np.asarray(node.kernel[...]), bias))
    return found


def _reference_modules():
    rngs = nnx.Rngs(0)
    return {
        "reward": MLP(768, 2, 128, 255, outscale=0.0, rngs=rngs),
        "cont": MLP(768, 2, 128, 1, rngs=rngs),
        "encoder_mlp": MLP(4, 4, 512, rngs=rngs),
        "decoder_mlp": MLP(768, 4, 512, 4, rngs=rngs),
        "actor": MLP(768, 2, 128, 4, rngs=rngs),
        "conv_encoder": ImageEncoder((64, 64, 3), 32, rngs=rngs),
        "conv_decoder": ImageDecoder(768, (64, 64, 3), 32, rngs=rngs),
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(INIT["modules"]))
def test_head_and_conv_weight_statistics_match_the_reference(name):
    ours = _linear_kernels(_reference_modules()[name])
    ours.sort(key=lambda layer: not layer[0].startswith("linear"))  # the image decoder's first layer goes first
    reference = INIT["modules"][name]
    assert len(ours) == len(reference), [path for path, _, _ in ours]
    for (path, kernel, bias), ref in zip(ours, reference):
        size = kernel.size
        tolerance = 0.06 if size > 4000 else 0.25  # the sampling error of a std over `size` weights
        if ref["weight_std"] == 0.0:
            assert np.all(kernel == 0.0), path
        else:
            assert np.std(kernel) == pytest.approx(ref["weight_std"], rel=tolerance), (path, ref["name"])
            bound = ref["expected_bound"]
            if ref["inferred_init"] != "weight_init" or "conv" not in ref["type"].lower():
                assert np.abs(kernel).max() <= bound * 1.0001, (path, ref["name"])
        assert (bias is not None) == ref["has_bias"], (path, ref["name"])
        if bias is not None and ref["inferred_init"] != "torch_default":
            assert np.all(bias == 0.0), path


# ----------------------------------------------------------------------------- KL at every step

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=2, batch_size=2, bins=31, head_layers=1, reconstruction_window=0)


def _batch(obs: np.ndarray) -> Batch:
    b, t, _ = obs.shape
    is_first = np.zeros((b, t), bool)
    is_first[:, 0] = True
    return Batch(obs=jnp.asarray(obs), action=jnp.zeros((b, t, 2)), reward=jnp.zeros((b, t)),
                 is_first=jnp.asarray(is_first), is_terminal=jnp.zeros((b, t), bool), mask=jnp.ones((b, t)))


@pytest.mark.slow
@pytest.mark.parametrize("kl_steps", ["all", "indices"])
def test_kl_over_every_step_sees_observations_the_loss_indices_miss(kl_steps):
    """Perturb an observation after every loss index: only `kl_steps='all'` makes the loss depend on it."""
    config = make_config("mamba", "PRN", {**TINY, "kl_steps": kl_steps, "free_bits": 0.0})
    model = WorldModel(4, 2, **world_model_kwargs(config), rngs=nnx.Rngs(0))
    obs = np.random.default_rng(0).normal(size=(2, 16, 4)).astype(np.float32)
    batch = _batch(obs)
    key = next(k for k in map(jax.random.PRNGKey, range(100))
               if int(sample_indices(jax.random.split(k)[1], batch.mask, 2).max()) <= 12)  # the loss's own draw
    changed = batch._replace(obs=batch.obs.at[:, 14].add(3.0))
    base = float(world_model_loss(model, batch, key, **world_model_loss_kwargs(config))[0])
    moved = float(world_model_loss(model, changed, key, **world_model_loss_kwargs(config))[0])
    if kl_steps == "all":
        assert abs(moved - base) > 1e-4
    else:
        assert moved == pytest.approx(base, rel=1e-6)


# ----------------------------------------------------------------------------- imagination horizon

@pytest.mark.slow
@pytest.mark.parametrize("horizon", [2, 5])
def test_imagination_horizon_counts_states_including_the_start(horizon):
    config = make_config("mamba", "PRN", {**TINY, "imag_horizon": horizon})
    world_model = WorldModel(4, 2, **world_model_kwargs(config), rngs=nnx.Rngs(0))
    feat_dim = config.stoch * config.classes + config.deter
    actor = Actor(feat_dim, 2, False, **actor_kwargs(config), rngs=nnx.Rngs(1))
    critic = Critic(feat_dim, **critic_kwargs(config), rngs=nnx.Rngs(2))
    start = world_model.rssm.initial_state((3,))
    _, (traj, returns, _, _) = actor_loss(actor, world_model, critic, ReturnNorm(jnp.zeros(()), jnp.zeros(())),
                                          start, jnp.ones(3), jax.random.PRNGKey(0),
                                          **actor_loss_kwargs(config, discrete=False))
    assert traj.feat.shape[0] == horizon  # states 0..H-1
    assert returns.shape == (horizon - 1, 3) and traj.weight.shape == (horizon - 1, 3)  # losses at 0..H-2


# ----------------------------------------------------------------------------- the multi-heads learn

def _fit_world_model(reward_rule: str, updates: int = 250) -> float:
    """Train a tiny world model alone on sequences whose reward at step t is revealed by step t-1's observation
    ('previous') or by nothing ('random'); returns the multi-reward loss over the last 50 updates."""
    import optax

    config = make_config("mamba", "PRN", {**TINY, "reconstruction_window": 3, "wm_indices": 16, "units": 32})
    graph, params = nnx.split(WorldModel(3, 2, **world_model_kwargs(config), rngs=nnx.Rngs(0)))
    loss_kwargs = world_model_loss_kwargs(config)
    tx = optax.adam(3e-3)
    opt = tx.init(params)

    @jax.jit
    def update(params, opt, batch, key):
        loss_fn = lambda p: world_model_loss(nnx.merge(graph, p), batch, key, **loss_kwargs)  # noqa: E731
        (_, (_, metrics)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        step, opt = tx.update(grads, opt, params)
        return optax.apply_updates(params, step), opt, metrics["wm/multi_reward"]

    rng = np.random.default_rng(0)
    losses = []
    for i in range(updates):
        sign = rng.choice([-1.0, 1.0], size=(8, 32))
        obs = np.stack([sign, rng.normal(size=(8, 32)), np.zeros((8, 32))], -1).astype(np.float32)
        reward = np.zeros((8, 32), np.float32)
        if reward_rule == "previous":
            reward[:, 1:] = sign[:, :-1] > 0
        else:
            reward[:] = rng.random((8, 32)) > 0.5
        batch = _batch(obs)._replace(reward=jnp.asarray(reward))
        params, opt, loss = update(params, opt, batch, jax.random.PRNGKey(i))
        losses.append(float(loss))
    return float(np.mean(losses[-50:]))


@pytest.mark.slow
def test_multi_heads_fit_a_reward_that_only_the_previous_step_reveals():
    """The multi-reward head sees another step's latent (reference pairing) and the embedding of step t-1, so it
    can predict r_t = [o_{t-1} > 0] only through that embedding: it gets near the two-hot floor (~0.35), where a
    reward nothing reveals stays near the best constant (~0.55). Fails if the pairing or the heads are off."""
    assert _fit_world_model("previous") < 0.45
    assert _fit_world_model("random") > 0.48
