"""The neural mapper: RGB-D observation -> egocentric local map logits (occupancy anticipation).

Architecture (the paper's Navigator/Mapper, laid out as OccAnt's RGB-D model):
  * depth -> `projection.project_depth` (geometric L x L x 2 ego map, no parameters) -> UNet
    encoder E_d. OccAnt encodes the *projected* depth rather than the depth image: the
    projection puts depth evidence in map coordinates already, so the network only has to
    complete it (anticipate), not learn the camera geometry.
  * RGB -> ResNet-18 (written here; no pretrained weights exist offline) -> 1x1 conv ->
    bilinear resize to the padded map grid P x P -> UNet encoder E_r.
  * fusion CNN: at every UNet level, concat(E_r, E_d) -> two 3x3 convs.
  * UNet decoder with skip connections from the fused levels -> 1x1 conv -> 2 logits,
    cropped from P x P back to L x L (P = L rounded up to a multiple of 2^(levels-1), so
    padding is exact and no resampling blurs the geometric evidence).
GroupNorm everywhere (no batch statistics), so parameters are the only state: the model is
used functionally (`nnx.split` once, `nnx.merge` inside jit) and is safe under `jax.vmap`.

Output: logits [B, L, L, 2] in the `projection` local-map convention (agent at the centre
cell looking up the rows); sigmoid gives (obstacle, explored) probabilities. The mapper is
trained on the anticipation region R only (`projection.anticipation_region`, computed from
the same depth projection, so it is known at deployment; `registration.anticipation_target`)
and, with `MapperConfig.mask_output` (default), outputs UNKNOWN_LOGIT on both channels
outside R: probabilities (0, 0), "no information", which registration never writes.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from jaxplore.mapping.projection import (CameraConfig, LocalMapConfig,
                                         anticipation_region_from_projection, project_depth)

# Logit the mapper reports outside its region: sigmoid = 2e-9, 0 in every map storage.
UNKNOWN_LOGIT = -20.0


@dataclasses.dataclass(frozen=True)
class MapperConfig:
  """Mapper sizes. `width` scales every channel count (0.125 gives a CPU-test model)."""
  width: float = 1.0
  resnet_channels: tuple[int, ...] = (64, 128, 256, 512)   # ResNet-18 stages, 2 blocks each
  unet_channels: tuple[int, ...] = (32, 64, 128, 256, 256)  # per level; len = levels
  camera: CameraConfig = CameraConfig()
  local: LocalMapConfig = LocalMapConfig()
  dtype: str = "float32"   # compute dtype ("bfloat16" on GPU); parameters stay float32
  # Outside the anticipation region R the output is UNKNOWN_LOGIT (module docstring); the
  # loss never sees those cells, so what the network would say there is untrained.
  mask_output: bool = True

  def channels(self, n: int) -> int:
    return max(4, int(round(n * self.width)))

  @property
  def padded_size(self) -> int:
    """P: the local map size rounded up to a multiple of 2^(levels-1)."""
    k = 2 ** (len(self.unet_channels) - 1)
    return int(math.ceil(self.local.size / k)) * k


def _groups(c: int) -> int:
  return math.gcd(c, 8)


class ConvNormAct(nnx.Module):
  """Conv (no bias) -> GroupNorm -> optional ReLU, channels-last [B, H, W, C]."""

  def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, act: bool = True, *,
               dtype, rngs: nnx.Rngs):
    self.conv = nnx.Conv(cin, cout, (kernel, kernel), strides=(stride, stride),
                         padding="SAME", use_bias=False, dtype=dtype, rngs=rngs)
    self.norm = nnx.GroupNorm(cout, num_groups=_groups(cout), dtype=dtype, rngs=rngs)
    self.act = act

  def __call__(self, x: jax.Array) -> jax.Array:
    x = self.norm(self.conv(x))
    return nnx.relu(x) if self.act else x


class BasicBlock(nnx.Module):
  """ResNet basic block (He et al. 2016): two 3x3 convs and an identity/projection skip."""

  def __init__(self, cin: int, cout: int, stride: int, *, dtype, rngs: nnx.Rngs):
    self.a = ConvNormAct(cin, cout, 3, stride, dtype=dtype, rngs=rngs)
    self.b = ConvNormAct(cout, cout, 3, 1, act=False, dtype=dtype, rngs=rngs)
    self.proj = (ConvNormAct(cin, cout, 1, stride, act=False, dtype=dtype, rngs=rngs)
                 if stride != 1 or cin != cout else None)

  def __call__(self, x: jax.Array) -> jax.Array:
    skip = x if self.proj is None else self.proj(x)
    return nnx.relu(self.b(self.a(x)) + skip)


class ResNet18(nnx.Module):
  """ResNet-18 trunk: 7x7/2 stem, 3x3/2 max-pool, 4 stages x 2 basic blocks (strides 1,2,2,2).

  [B, H, W, 3] float -> [B, H/32, W/32, channels[-1]] (ceil division, SAME padding).
  """

  def __init__(self, channels: Sequence[int], *, dtype, rngs: nnx.Rngs):
    self.stem = ConvNormAct(3, channels[0], 7, 2, dtype=dtype, rngs=rngs)
    blocks = []
    cin = channels[0]
    for i, c in enumerate(channels):
      blocks.append(BasicBlock(cin, c, 1 if i == 0 else 2, dtype=dtype, rngs=rngs))
      blocks.append(BasicBlock(c, c, 1, dtype=dtype, rngs=rngs))
      cin = c
    self.blocks = nnx.List(blocks)

  def __call__(self, x: jax.Array) -> jax.Array:
    x = self.stem(x)
    x = nnx.max_pool(x, (3, 3), strides=(2, 2), padding="SAME")
    for block in self.blocks:
      x = block(x)
    return x


class DoubleConv(nnx.Module):
  """Two 3x3 ConvNormAct: the UNet level block (Ronneberger et al. 2015)."""

  def __init__(self, cin: int, cout: int, *, dtype, rngs: nnx.Rngs):
    self.a = ConvNormAct(cin, cout, 3, dtype=dtype, rngs=rngs)
    self.b = ConvNormAct(cout, cout, 3, dtype=dtype, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.b(self.a(x))


class UNetEncoder(nnx.Module):
  """[B, P, P, cin] -> list of level features [B, P/2^k, P/2^k, channels[k]], k = 0..n-1."""

  def __init__(self, cin: int, channels: Sequence[int], *, dtype, rngs: nnx.Rngs):
    levels = []
    for c in channels:
      levels.append(DoubleConv(cin, c, dtype=dtype, rngs=rngs))
      cin = c
    self.levels = nnx.List(levels)

  def __call__(self, x: jax.Array) -> list[jax.Array]:
    feats = []
    for k, level in enumerate(self.levels):
      if k > 0:
        x = nnx.max_pool(x, (2, 2), strides=(2, 2))
      x = level(x)
      feats.append(x)
    return feats


class UNetDecoder(nnx.Module):
  """Fused level features (fine -> coarse) -> [B, P, P, cout] logits."""

  def __init__(self, channels: Sequence[int], cout: int, *, dtype, rngs: nnx.Rngs):
    ups = []
    for k in range(len(channels) - 2, -1, -1):
      ups.append(DoubleConv(channels[k + 1] + channels[k], channels[k], dtype=dtype,
                            rngs=rngs))
    self.ups = nnx.List(ups)
    self.head = nnx.Conv(channels[0], cout, (1, 1), dtype=dtype, rngs=rngs)

  def __call__(self, feats: Sequence[jax.Array]) -> jax.Array:
    x = feats[-1]
    for up, skip in zip(self.ups, feats[-2::-1]):
      x = jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)  # nearest 2x upsampling
      x = up(jnp.concatenate([x, skip], axis=-1))
    return self.head(x)


class Mapper(nnx.Module):
  """RGB-D -> local map logits (module docstring). Inputs may be one agent or a batch."""

  def __init__(self, cfg: MapperConfig, *, rngs: nnx.Rngs):
    self.cfg = cfg
    dtype = jnp.dtype(cfg.dtype)
    rc = [cfg.channels(c) for c in cfg.resnet_channels]
    uc = [cfg.channels(c) for c in cfg.unet_channels]
    self.resnet = ResNet18(rc, dtype=dtype, rngs=rngs)
    self.rgb_proj = ConvNormAct(rc[-1], uc[0], 1, dtype=dtype, rngs=rngs)
    self.rgb_enc = UNetEncoder(uc[0], uc, dtype=dtype, rngs=rngs)
    self.depth_enc = UNetEncoder(2, uc, dtype=dtype, rngs=rngs)
    self.fuse = nnx.List([DoubleConv(2 * c, c, dtype=dtype, rngs=rngs) for c in uc])
    self.dec = UNetDecoder(uc, 2, dtype=dtype, rngs=rngs)

  def __call__(self, rgb: jax.Array, depth: jax.Array) -> jax.Array:
    """Predicts local map logits.

    Args:
      rgb: [B, H, W, 3] uint8 (or [H, W, 3]); depth: [B, H, W] float32 z-depth metres, 0 =
        no return (or [H, W]).

    Returns:
      [B, L, L, 2] float32 logits (obstacle, explored); [L, L, 2] for unbatched inputs;
      UNKNOWN_LOGIT outside the anticipation region with cfg.mask_output.
    """
    cfg = self.cfg
    single = rgb.ndim == 3
    if single:
      rgb, depth = rgb[None], depth[None]
    ego = jax.vmap(project_depth, in_axes=(0, None, None))(depth, cfg.camera, cfg.local)
    L, P = cfg.local.size, cfg.padded_size
    lo = (P - L) // 2
    ego = jnp.pad(ego, ((0, 0), (lo, P - L - lo), (lo, P - L - lo), (0, 0)))
    x = rgb.astype(jnp.float32) / 255.0 - 0.5
    f = self.rgb_proj(self.resnet(x))
    f = jax.image.resize(f, (f.shape[0], P, P, f.shape[-1]), "bilinear")
    fr = self.rgb_enc(f)
    fd = self.depth_enc(ego)
    fused = [fuse(jnp.concatenate([a, b], axis=-1)) for fuse, a, b in zip(self.fuse, fr, fd)]
    logits = self.dec(fused)[:, lo:lo + L, lo:lo + L].astype(jnp.float32)
    if cfg.mask_output:
      region = anticipation_region_from_projection(ego[:, lo:lo + L, lo:lo + L, 1],
                                                   cfg.camera, cfg.local)
      logits = jnp.where(region[..., None], logits, UNKNOWN_LOGIT)
    return logits[0] if single else logits


def mapper_loss(logits: jax.Array, target: jax.Array, mask: jax.Array,
                occupied_weight: float = 1.0) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Per-cell binary cross-entropy on the anticipation region (Occupancy Anticipation).

  Target and mask (`registration.anticipation_target`, true occupancy at the TRUE pose):
  the mask is the anticipation region R (FOV wedge within reach, walls ignored, plus the
  depth projection, dilated, in front of the agent); in R the target is (1, 1) on obstacle
  cells, (0, 1) on free cells and (1, 0) outside the apartment ("not free, not explored").
  Both channels' BCE are averaged over the cells with mask = 1 only (sum / count over the
  batch and cells together; an all-zero mask gives 0): cells outside R have no target.
  `occupied_weight` multiplies the obstacle BCE of the apartment's obstacle cells (target
  (1, 1); the count in the denominator stays the cell count): obstacles are ~10 % of the
  cells inside an apartment, and with weight 1 a small mapper learns to call almost nothing
  occupied (benchmarks/README.md, "why the CPU mapper loses IoU on small"). Cells outside
  the apartment keep weight 1.

  Args:
    logits: [B, L, L, 2] float32 mapper output.
    target: [B, L, L, 2] float32 in {0, 1} (soft targets in [0, 1] work too).
    mask: [B, L, L] float32 in {0, 1}.
    occupied_weight: weight (> 0) of apartment obstacle cells in the obstacle BCE.

  Returns:
    loss: [] float32 = obstacle BCE + explored BCE.
    aux: {'occ_bce', 'exp_bce'} [] float32.
  """
  bce = optax.sigmoid_binary_cross_entropy(logits, target)
  mask = mask.astype(jnp.float32)
  count = jnp.maximum(jnp.sum(mask), 1.0)
  wall = target[..., 0] * target[..., 1]
  cell_weight = mask * (1.0 + (occupied_weight - 1.0) * wall)
  occ = jnp.sum(bce[..., 0] * cell_weight) / count
  exp = jnp.sum(bce[..., 1] * mask) / count
  return occ + exp, {"occ_bce": occ, "exp_bce": exp}


def init_mapper(key: jax.Array, cfg: MapperConfig) -> tuple[nnx.GraphDef, nnx.State]:
  """Builds the Mapper under jit (one compiled init instead of hundreds of eager ops).

  Returns the static graph definition and the nnx.Param state; use them functionally:
  `nnx.merge(graphdef, params)(rgb, depth)` inside a jitted function.
  """
  return init_functional(lambda rngs: Mapper(cfg, rngs=rngs), key)


def init_functional(build, key: jax.Array) -> tuple[nnx.GraphDef, nnx.State]:
  """(graphdef, params) of the module `build(rngs)`, its parameters drawn under jit.

  The draws use an RBG key made from `key`'s bits: XLA compiles RngBitGenerator once, where
  threefry is compiled per parameter shape (35 s vs 4 s for a tiny mapper on 2 CPU cores).
  Same key, same backend -> same parameters.
  """
  graphdef = nnx.graphdef(nnx.eval_shape(lambda: build(nnx.Rngs(0))))

  @jax.jit
  def init(key):
    bits = jax.random.bits(key, (4,), jnp.uint32)  # typed or raw uint32[2] keys alike
    rbg = jax.random.wrap_key_data(bits, impl="rbg")
    return nnx.split(build(nnx.Rngs(rbg)), nnx.Param)[1]

  return graphdef, init(key)
