"""A small gated PixelCNN (van den Oord et al. 2016) over one-channel bucketed images.

p(x) = prod_i p(x_i | x_<i) in raster order (row by row, left to right), each factor a
softmax over `num_buckets` intensity levels. Gated layers keep two stacks:
  * vertical: a (k//2 + 1) x k convolution whose output at row i sees rows <= i; it reaches
    the horizontal stack only shifted down one row, so pixel (i, j) gets rows < i from it;
  * horizontal: a 1 x (k//2 + 1) convolution over columns <= j of row i (columns < j in the
    first layer, by shifting its input right one column);
  * gate: tanh(a) * sigmoid(b) on each stack's 2C pre-activations; the horizontal stack gets
    the down-shifted vertical pre-activations through a 1 x 1 convolution, a 1 x 1 output
    convolution and (after the first layer) a residual connection.
Causality is by padding and shifting, not by weight masks, so pixel (i, j)'s logits depend
only on the pixels before it (tests/rewards checks the Jacobian). The head is ReLU ->
1 x 1 conv -> ReLU -> 1 x 1 conv to `num_buckets` logits.

Sizes default to the Focus on Impact DME model (42 x 42, 128 buckets, 16 planes, a 7 x 7
causal layer and 2 gated blocks of kernel 1, 16 output planes). Their code's causal layer
masks its 1 x 1 horizontal output convolution with a type-'A' mask, which for one channel
zeroes it (the first layer's horizontal stack then carries no image information); ours
has no such loss.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx


@dataclasses.dataclass(frozen=True)
class PixelCNNConfig:
  """Image side, buckets and layer sizes (module docstring)."""
  image_size: int = 42
  num_buckets: int = 128
  hidden: int = 16
  causal_kernel: int = 7
  gated_blocks: int = 2
  hidden_kernel: int = 1
  out_hidden: int = 16

  def __post_init__(self):
    if self.image_size < 2 or self.num_buckets < 2:
      raise ValueError(f"PixelCNNConfig.image_size and num_buckets must be >= 2; got "
                       f"{self.image_size}, {self.num_buckets}")
    for name in ("causal_kernel", "hidden_kernel"):
      k = getattr(self, name)
      if k < 1 or k % 2 == 0:
        raise ValueError(f"PixelCNNConfig.{name} must be a positive odd size; got {k}")
    if self.hidden < 1 or self.out_hidden < 1 or self.gated_blocks < 0:
      raise ValueError("PixelCNNConfig.hidden, out_hidden must be >= 1, gated_blocks >= 0")


def _conv(c_in: int, c_out: int, kernel: tuple[int, int], rngs: nnx.Rngs) -> nnx.Module:
  """A VALID convolution; a 1 x 1 one is an nnx.Linear on the channel axis (same
  parameters), so that under vmap with per-env weights it is a batched matmul rather than a
  grouped convolution (about 10x faster on CPU)."""
  if tuple(kernel) == (1, 1):
    return nnx.Linear(c_in, c_out, rngs=rngs)
  return nnx.Conv(c_in, c_out, kernel, padding="VALID", rngs=rngs)


def _shift_down(x: jax.Array) -> jax.Array:
  return jnp.pad(x, ((0, 0), (1, 0), (0, 0), (0, 0)))[:, :-1]


def _shift_right(x: jax.Array) -> jax.Array:
  return jnp.pad(x, ((0, 0), (0, 0), (1, 0), (0, 0)))[:, :, :-1]


class GatedLayer(nnx.Module):
  """One gated layer on [N, H, W, C] stacks (module docstring)."""

  def __init__(self, c_in: int, c: int, k: int, first: bool, *, rngs: nnx.Rngs):
    self.k, self.c, self.first = k, c, first
    self.v_conv = _conv(c_in, 2 * c, (k // 2 + 1, k), rngs)
    self.h_conv = _conv(c_in, 2 * c, (1, k // 2 + 1), rngs)
    self.v_to_h = _conv(2 * c, 2 * c, (1, 1), rngs)
    self.h_out = _conv(c, c, (1, 1), rngs)

  def __call__(self, v: jax.Array, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    r = self.k // 2
    v_pre = self.v_conv(jnp.pad(v, ((0, 0), (r, 0), (r, r), (0, 0))))      # rows <= i
    h_in = _shift_right(h) if self.first else h
    h_pre = self.h_conv(jnp.pad(h_in, ((0, 0), (0, 0), (r, 0), (0, 0))))   # cols <= j
    h_pre = h_pre + self.v_to_h(_shift_down(v_pre))                        # rows < i
    gate = lambda z: jnp.tanh(z[..., :self.c]) * jax.nn.sigmoid(z[..., self.c:])
    v_new = gate(v_pre)
    h_new = self.h_out(gate(h_pre))
    if not self.first:
      v_new, h_new = v_new + v, h_new + h
    return v_new, h_new


class GatedPixelCNN(nnx.Module):
  """x [..., S, S] int32 buckets -> logits [..., S, S, num_buckets] (module docstring)."""

  def __init__(self, cfg: PixelCNNConfig, *, rngs: nnx.Rngs):
    self.num_buckets = cfg.num_buckets
    layers = [GatedLayer(1, cfg.hidden, cfg.causal_kernel, True, rngs=rngs)]
    layers += [GatedLayer(cfg.hidden, cfg.hidden, cfg.hidden_kernel, False, rngs=rngs)
               for _ in range(cfg.gated_blocks)]
    self.layers = nnx.List(layers)
    self.head1 = _conv(cfg.hidden, cfg.out_hidden, (1, 1), rngs)
    self.head2 = _conv(cfg.out_hidden, cfg.num_buckets, (1, 1), rngs)

  def __call__(self, buckets: jax.Array) -> jax.Array:
    lead, (hh, ww) = buckets.shape[:-2], buckets.shape[-2:]
    x = buckets.reshape((-1, hh, ww, 1)).astype(jnp.float32) / self.num_buckets
    return self.logits(x).reshape(lead + (hh, ww, self.num_buckets))

  def logits(self, x: jax.Array) -> jax.Array:
    """[N, S, S, 1] float32 input (bucket / num_buckets) -> [N, S, S, num_buckets] logits."""
    v = h = x
    for layer in self.layers:
      v, h = layer(v, h)
    return self.head2(jax.nn.relu(self.head1(jax.nn.relu(h))))

  def log_probs(self, buckets: jax.Array) -> jax.Array:
    """[..., S, S] float32 log p(x_i | x_<i) of each pixel's own bucket."""
    logp = jax.nn.log_softmax(self(buckets), axis=-1)
    return jnp.take_along_axis(logp, buckets[..., None].astype(jnp.int32), axis=-1)[..., 0]
