"""Network building blocks: dense and conv layers with LayerNorm + SiLU, MLPs, and the observation encoders /
decoders (vector: symlog MLPs; image envs: a DreamerV3-style conv encoder / transposed-conv decoder beside them).

Initialisation (`init_scheme`): 'reference' is the MAMBA reference's (`tools.py: weight_init` and
`uniform_weight_init`): hidden and latent-statistics linears truncated-normal with variance 1 / fan_avg, output
layers uniform with variance outscale / fan_avg (0 for the reward and value heads), convolutions normal with
std sqrt(1 / fan_avg) / 0.8796 (its truncation bounds are absolute +-2, so in effect untruncated), the image
decoder's last transposed conv PyTorch's default (uniform +-1 / sqrt(k * k * out_channels), bias too), biases 0.
'lecun' is Flax's LeCun-normal fan-in everywhere with zero reward / value outputs (the earlier behaviour, kept
for ablations).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.dreamer.dists import symlog


_TRUNCATED_STD_CORRECTION = 0.87962566103423978  # std of a unit normal truncated to +-2


def hidden_init(scheme: str):
    """Kernels of hidden linears and of the RSSM's latent-statistics layers."""
    if scheme == "lecun":
        return nnx.initializers.lecun_normal()
    return nnx.initializers.variance_scaling(1.0, "fan_avg", "truncated_normal")


def output_init(scheme: str, outscale: float = 1.0):
    """Kernels of output layers (decoders, reward / continue / value heads, actor); outscale 0 gives zeros."""
    if outscale == 0.0:
        return nnx.initializers.zeros_init()
    if scheme == "lecun":
        return nnx.initializers.lecun_normal()
    return nnx.initializers.variance_scaling(outscale, "fan_avg", "uniform")


def conv_init(scheme: str):
    if scheme == "lecun":
        return nnx.initializers.lecun_normal()
    return nnx.initializers.variance_scaling(1.0 / _TRUNCATED_STD_CORRECTION**2, "fan_avg", "normal")


def torch_default_deconv_init(kernel_size: int, out_channels: int):
    """(kernel init, bias init) of a PyTorch ConvTranspose2d left at its default: U(+-1 / sqrt(k * k * out))."""
    bound = 1.0 / math.sqrt(kernel_size * kernel_size * out_channels)
    uniform = lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound, bound)  # noqa: E731
    return uniform, uniform


class ConcatLinear(nnx.Module):
    """One linear layer (no bias) over concatenated inputs [x_1, ..., x_k], as the reference's RSSM layers.

    The kernel is one [sum(in_i), out] matrix, initialised as a whole (its fan-in is the concatenation's).
    `part(i, x_i)` projects one input alone, so that inputs that do not depend on the recurrent state can be
    projected for a whole sequence in one matmul before the scan; `__call__(*xs)` sums the parts.
    """

    def __init__(self, in_parts: tuple[int, ...], out_features: int, *, init: str = "reference",
                 dtype=jnp.float32, rngs: nnx.Rngs):
        self.in_parts, self.dtype = tuple(int(n) for n in in_parts), dtype
        if init == "lecun":  # the earlier layout: one LeCun fan-in matrix per input part
            kernel = jnp.concatenate([hidden_init(init)(rngs.params(), (n, out_features)) for n in self.in_parts])
        else:
            kernel = hidden_init(init)(rngs.params(), (sum(self.in_parts), out_features))
        self.kernel = nnx.Param(kernel)  # [sum(in_i), out]

    def part(self, i: int, x: jax.Array) -> jax.Array:
        start = sum(self.in_parts[:i])
        kernel = self.kernel[...][start:start + self.in_parts[i]]
        return jnp.dot(x.astype(self.dtype), kernel.astype(self.dtype))

    def __call__(self, *xs: jax.Array) -> jax.Array:
        return sum(self.part(i, x) for i, x in enumerate(xs))


def norm(features: int, *, rngs: nnx.Rngs) -> nnx.LayerNorm:
    """LayerNorm (epsilon 1e-3), always computed in float32 whatever the matmul dtype."""
    return nnx.LayerNorm(features, epsilon=1e-3, dtype=jnp.float32, rngs=rngs)


class NormDense(nnx.Module):
    """Linear (no bias) -> LayerNorm -> SiLU, the DreamerV3 hidden layer.

    ``dtype`` is the matmul (compute) dtype of every layer here: float32, or bfloat16 as DreamerV3's default;
    parameters, LayerNorm and everything after the heads stay float32.
    """

    def __init__(self, in_features: int, out_features: int, *, init: str = "reference", dtype=jnp.float32,
                 rngs: nnx.Rngs):
        self.linear = nnx.Linear(in_features, out_features, use_bias=False, kernel_init=hidden_init(init),
                                 dtype=dtype, rngs=rngs)
        self.norm = norm(out_features, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jax.nn.silu(self.norm(self.linear(x)))


class MLP(nnx.Module):
    """`layers` NormDense layers of `units`, then an optional linear output layer (with bias).

    outscale: the output layer's initial variance scale; 0 (the reward and value heads) starts them predicting 0.
    """

    def __init__(self, in_features: int, layers: int, units: int, out_features: int | None = None,
                 *, outscale: float = 1.0, init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        sizes = [in_features] + [units] * layers
        self.hidden = nnx.List([NormDense(a, b, init=init, dtype=dtype, rngs=rngs)
                                for a, b in zip(sizes[:-1], sizes[1:])])
        self.out = (None if out_features is None
                    else nnx.Linear(sizes[-1], out_features, kernel_init=output_init(init, outscale), dtype=dtype,
                                    rngs=rngs))

    def __call__(self, x: jax.Array) -> jax.Array:
        for layer in self.hidden:
            x = layer(x)
        return x if self.out is None else self.out(x).astype(jnp.float32)


class VectorEncoder(nnx.Module):
    """symlog(obs) -> MLP embedding."""

    def __init__(self, obs_dim: int, layers: int, units: int, *, init: str = "reference", dtype=jnp.float32,
                 rngs: nnx.Rngs):
        self.mlp = MLP(obs_dim, layers, units, init=init, dtype=dtype, rngs=rngs)
        self.embed_dim = units

    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.mlp(symlog(obs))


class VectorDecoder(nnx.Module):
    """Latent features -> reconstruction of symlog(obs); trained with a squared error in symlog space."""

    def __init__(self, feat_dim: int, obs_dim: int, layers: int, units: int, *, init: str = "reference",
                 dtype=jnp.float32, rngs: nnx.Rngs):
        self.mlp = MLP(feat_dim, layers, units, obs_dim, init=init, dtype=dtype, rngs=rngs)

    def __call__(self, feat: jax.Array) -> jax.Array:
        return self.mlp(feat)

    def loss(self, feat: jax.Array, obs: jax.Array) -> jax.Array:
        """[..., F], [..., D] -> [...]: squared error summed over observation dimensions."""
        return jnp.sum((self(feat) - symlog(obs)) ** 2, -1)


def image_stages(image_shape: tuple[int, int, int]) -> int:
    """Stride-2 stages from (H, W) down to a 4 x 4-ish grid; H and W must be divisible by 2**stages."""
    height, width, _ = image_shape
    stages = max(1, int(math.floor(math.log2(min(height, width) / 4))))
    if height % 2**stages or width % 2**stages:
        raise ValueError(f"image observations of {height}x{width} are not divisible by {2**stages} (the conv "
                         f"encoder halves them {stages} times); render at e.g. 64x64")
    return stages


def map_frames(fn, frames, chunk: int):
    """fn over the leading axis of `frames` (an array or a tuple of arrays [N, ...]), `chunk` frames at a time with
    each chunk recomputed in the backward pass (jax.checkpoint), or all at once when chunk is 0 or >= N. The same
    values; the activations held for the backward pass are a chunk's instead of N frames'."""
    count = jax.tree_util.tree_leaves(frames)[0].shape[0]
    if not chunk or count <= chunk:
        return fn(frames)
    chunks = -(-count // chunk)
    pad = chunks * chunk - count  # zero frames that fill the last chunk, dropped after

    def split(x):  # [N, ...] -> [chunks, chunk, ...]
        return jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1)).reshape(chunks, chunk, *x.shape[1:])

    # a loop (not unrolled chunks, which XLA schedules side by side): one chunk's activations live at a time
    out = jax.lax.map(jax.checkpoint(fn), jax.tree_util.tree_map(split, frames))
    return jax.tree_util.tree_map(lambda y: y.reshape(chunks * chunk, *y.shape[2:])[:count], out)


class NormConv(nnx.Module):
    """Conv 4x4 stride 2 (or its transpose) -> LayerNorm over channels -> SiLU, the DreamerV3 conv layer."""

    def __init__(self, in_channels: int, out_channels: int, transpose: bool = False, *, init: str = "reference",
                 dtype=jnp.float32, rngs: nnx.Rngs):
        conv = nnx.ConvTranspose if transpose else nnx.Conv
        self.conv = conv(in_channels, out_channels, kernel_size=(4, 4), strides=(2, 2), padding="SAME",
                         use_bias=False, kernel_init=conv_init(init), dtype=dtype, rngs=rngs)
        self.norm = norm(out_channels, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jax.nn.silu(self.norm(self.conv(x)))


class ImageEncoder(nnx.Module):
    """uint8 images [..., H, W, C] -> (pixels / 255 - 0.5) -> stride-2 convs (depth, 2 depth, ...) -> flat embedding."""

    def __init__(self, image_shape: tuple[int, int, int], depth: int, *, chunk: int = 0, init: str = "reference",
                 dtype=jnp.float32, rngs: nnx.Rngs):
        height, width, channels = image_shape
        stages = image_stages(image_shape)
        sizes = [channels] + [depth * 2**i for i in range(stages)]
        self.convs = nnx.List([NormConv(a, b, init=init, dtype=dtype, rngs=rngs)
                               for a, b in zip(sizes[:-1], sizes[1:])])
        self.image_shape = tuple(image_shape)
        self.embed_dim = (height // 2**stages) * (width // 2**stages) * sizes[-1]
        self.chunk = chunk  # frames per chunk (0: all at once), see `map_frames`

    def __call__(self, image: jax.Array) -> jax.Array:
        lead = image.shape[:-3]
        embed = map_frames(self._embed, image.reshape(-1, *self.image_shape), self.chunk)  # [N, E]
        return embed.reshape(*lead, self.embed_dim)

    def _embed(self, image: jax.Array) -> jax.Array:
        x = image.astype(jnp.float32) / 255.0 - 0.5  # [N, H, W, C]
        for conv in self.convs:
            x = conv(x)
        return x.reshape(x.shape[0], self.embed_dim)


class ImageDecoder(nnx.Module):
    """Latent features -> linear to the smallest grid -> transposed stride-2 convs -> pixels / 255 - 0.5."""

    def __init__(self, feat_dim: int, image_shape: tuple[int, int, int], depth: int, *, chunk: int = 0,
                 init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        height, width, channels = image_shape
        stages = image_stages(image_shape)
        self.grid = (height // 2**stages, width // 2**stages, depth * 2 ** (stages - 1))  # (h, w, channels)
        self.linear = nnx.Linear(feat_dim, math.prod(self.grid), kernel_init=hidden_init(init), dtype=dtype,
                                 rngs=rngs)
        sizes = [depth * 2**i for i in reversed(range(stages))]  # 8d, 4d, 2d, d for 4 stages
        self.deconvs = nnx.List([NormConv(a, b, transpose=True, init=init, dtype=dtype, rngs=rngs)
                                 for a, b in zip(sizes[:-1], sizes[1:])])
        last_init = ({} if init == "lecun" else
                     dict(zip(("kernel_init", "bias_init"), torch_default_deconv_init(4, channels))))
        self.out = nnx.ConvTranspose(sizes[-1], channels, kernel_size=(4, 4), strides=(2, 2), padding="SAME",
                                     dtype=dtype, rngs=rngs, **last_init)
        self.image_shape = tuple(image_shape)
        self.chunk = chunk  # frames per chunk in `loss` (0: all at once), see `map_frames`

    def __call__(self, feat: jax.Array) -> jax.Array:
        lead = feat.shape[:-1]
        x = self.linear(feat.reshape(-1, feat.shape[-1])).reshape(-1, *self.grid)
        for deconv in self.deconvs:
            x = deconv(x)
        return self.out(x).astype(jnp.float32).reshape(*lead, *self.image_shape)  # predicts pixels / 255 - 0.5

    def loss(self, feat: jax.Array, image: jax.Array) -> jax.Array:
        """[..., F], uint8 [..., H, W, C] -> [...]: squared error summed over pixels and channels."""
        lead = feat.shape[:-1]

        def frame_losses(pair):
            feat, image = pair
            target = image.astype(jnp.float32) / 255.0 - 0.5
            return jnp.sum((self(feat) - target) ** 2, (-3, -2, -1))

        pairs = (feat.reshape(-1, feat.shape[-1]), image.reshape(-1, *self.image_shape))
        return map_frames(frame_losses, pairs, self.chunk).reshape(lead)


class ImageVectorEncoder(nnx.Module):
    """An image env's observation {"vector": [..., D], "image": uint8 [..., H, W, C]} -> concatenated embeddings."""

    def __init__(self, image_shape: tuple[int, int, int], vector_dim: int, depth: int, layers: int, units: int,
                 *, chunk: int = 0, init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        self.image = ImageEncoder(image_shape, depth, chunk=chunk, init=init, dtype=dtype, rngs=rngs)
        self.vector = (VectorEncoder(vector_dim, layers, units, init=init, dtype=dtype, rngs=rngs)
                       if vector_dim else None)
        self.embed_dim = self.image.embed_dim + (units if vector_dim else 0)

    def __call__(self, obs: dict) -> jax.Array:
        embed = self.image(obs["image"])
        return embed if self.vector is None else jnp.concatenate([embed, self.vector(obs["vector"])], -1)


class ImageVectorDecoder(nnx.Module):
    """Latent features -> both parts of an image env's observation; the loss sums the two squared errors."""

    def __init__(self, feat_dim: int, image_shape: tuple[int, int, int], vector_dim: int, depth: int, layers: int,
                 units: int, *, chunk: int = 0, init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        self.image = ImageDecoder(feat_dim, image_shape, depth, chunk=chunk, init=init, dtype=dtype, rngs=rngs)
        self.vector = (VectorDecoder(feat_dim, vector_dim, layers, units, init=init, dtype=dtype, rngs=rngs)
                       if vector_dim else None)

    def loss(self, feat: jax.Array, obs: dict) -> jax.Array:
        loss = self.image.loss(feat, obs["image"])
        return loss if self.vector is None else loss + self.vector.loss(feat, obs["vector"])
