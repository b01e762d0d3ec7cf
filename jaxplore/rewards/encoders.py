"""Observation encoders phi for the curiosity and impact rewards, and their input.

Input (both rewards): the RGB-D view resized to S x S (S = 64 by default, from the env's
128 x 128), as uint8 [S, S, 4]: RGB, and depth / max_depth in [0, 1] times 255 (depth 0, no
return, stays 0). uint8 so a rollout can store it compactly for curiosity's update
(16 KB per frame at S = 64).

phi: `num_convs` 3x3 stride-2 convolutions of `channels` filters with ELU (the encoder of
Pathak et al.'s ICM, which uses 4 x 32 on 42 x 42 grey frames), flattened: 4 x 32 on 64 x 64
gives a 4 x 4 x 32 = 512-dim feature, the authors' feature size (512).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.mapping.mapper import init_functional


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
  """phi's input and size (module docstring)."""
  input_size: int = 64        # S, pixels per side
  max_depth: float = 10.0     # metres mapped to 255 (the camera's range)
  channels: int = 32
  num_convs: int = 4

  def __post_init__(self):
    if not 4 <= self.input_size <= 512:
      raise ValueError(f"EncoderConfig.input_size must be in [4, 512] pixels; got "
                       f"{self.input_size}")
    if not self.max_depth > 0:
      raise ValueError(f"EncoderConfig.max_depth must be > 0 metres; got {self.max_depth}")
    if self.channels < 1 or self.num_convs < 1:
      raise ValueError(f"EncoderConfig.channels and num_convs must be >= 1; got "
                       f"{self.channels}, {self.num_convs}")

  @property
  def feature_size(self) -> int:
    s = self.input_size
    for _ in range(self.num_convs):
      s = -(-s // 2)  # SAME padding, stride 2
    return s * s * self.channels


def resize(image: jax.Array, size: int) -> jax.Array:
  """[H, W, C] float -> [size, size, C] float32, antialiased bilinear (area-like on shrink)."""
  image = image.astype(jnp.float32)
  if image.shape[0] == size and image.shape[1] == size:
    return image
  return jax.image.resize(image, (size, size, image.shape[-1]), method="linear",
                          antialias=True)


def preprocess(rgb: jax.Array, depth: jax.Array, cfg: EncoderConfig) -> jax.Array:
  """RGB-D view -> phi's uint8 [S, S, 4] input.

  Args:
    rgb: [H, W, 3] uint8. depth: [H, W] float32 metres (non-finite -> 0, "no return").
    cfg: encoder config (S, max_depth).

  Returns:
    [S, S, 4] uint8: RGB resized; depth / max_depth clipped to [0, 1], x 255, resized.
  """
  if rgb.ndim != 3 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:2]:
    raise ValueError(f"preprocess: rgb must be [H, W, 3] and depth [H, W]; got "
                     f"{tuple(rgb.shape)} and {tuple(depth.shape)}")
  d = jnp.clip(jnp.nan_to_num(depth.astype(jnp.float32), nan=0.0, posinf=0.0, neginf=0.0)
               / cfg.max_depth, 0.0, 1.0) * 255.0
  x = jnp.concatenate([rgb.astype(jnp.float32), d[..., None]], axis=-1)
  return jnp.round(jnp.clip(resize(x, cfg.input_size), 0.0, 255.0)).astype(jnp.uint8)


class Encoder(nnx.Module):
  """phi: uint8 [..., S, S, 4] -> float32 [..., feature_size] (module docstring)."""

  def __init__(self, cfg: EncoderConfig, *, rngs: nnx.Rngs):
    convs = []
    c_in = 4
    for _ in range(cfg.num_convs):
      convs.append(nnx.Conv(c_in, cfg.channels, (3, 3), strides=(2, 2), padding="SAME",
                            rngs=rngs))
      c_in = cfg.channels
    self.convs = nnx.List(convs)

  def __call__(self, x: jax.Array) -> jax.Array:
    lead = x.shape[:-3]
    h = x.reshape((-1,) + x.shape[-3:]).astype(jnp.float32) / 255.0
    for conv in self.convs:
      h = jax.nn.elu(conv(h))
    return h.reshape(lead + (-1,))


def feature_distance(a: jax.Array, b: jax.Array, kind: str) -> jax.Array:
  """[] float32 distance of two [D] features: "l2" = ||a - b||_2 (the paper's impact) or
  "mean_abs" = mean |a - b| (the authors' code: mean(sqrt(mse(a, b, 'none'))))."""
  d = a.astype(jnp.float32) - b.astype(jnp.float32)
  if kind == "l2":
    # sqrt(sum d²) with a zero-safe gradient path (d = 0 gives 0, never NaN).
    sq = jnp.sum(d * d)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
  if kind == "mean_abs":
    return jnp.mean(jnp.abs(d))
  raise ValueError(f"feature distance must be 'l2' or 'mean_abs'; got {kind!r}")


def init_encoder(key: jax.Array, cfg: EncoderConfig) -> tuple[nnx.GraphDef, nnx.State]:
  """(graphdef, nnx.Param state) of a freshly initialised Encoder (drawn under jit)."""
  return init_functional(lambda rngs: Encoder(cfg, rngs=rngs), key)
