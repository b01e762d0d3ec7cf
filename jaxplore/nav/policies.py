"""The navigator's two learned policies (Flax NNX), their input builders and policy adapters.

Global policy (the paper's L142; NAV.md "Navigator"): every 25 env steps it picks a long-term
goal, a cell of a G x G grid laid over the *pooled full map* (G = 240).
  input  `global_policy_input`: [G, G, 8] uint8, channels
           0-3: obstacle, explored, current position, visited trail of the whole global map,
                adaptive-max-pooled from M x M to G x G;
           4-7: the same four channels, cropped G x G around the agent at full resolution.
  net    `GlobalPolicy`: a small fully convolutional encoder-decoder (U-Net-like) giving
         [G, G] logits (no G²-wide dense layer), plus a scalar value from the bottleneck.
  output logits [..., G * G] over goals a = row * G + col of the pooled grid (row-major, as
         the authors' code: x = a mod G, y = a div G); `goal_cell` maps a to the global-map
         cell at the centre of its pooling bin.

Local policy (L146-151): every env step it picks forward / turn left / turn right.
  input  `local_policy_input`: {'view': [S, S, 4] uint8 RGB-D (S = 64 by default: the 128²
         sensor area-averaged 2x2; depth quantised over [0, max_depth]), 'goal': [2] float32
         (distance m, angle rad, the local goal relative to the *estimated* pose), 'time':
         [] int32 step within the 25-step global window}.
  net    `LocalPolicy`: a 3-layer CNN on the view (Nature-DQN shaped) and the authors' goal
         encoding: embeddings of the log-bucketed distance, of the angle in 72 bins (5 deg)
         and of the time in 30 bins; an MLP core; 3 logits and a value.
  No recurrent core (the authors' code has a GRU of 256). Why: the local goal is re-planned
  every step from the map, so goal, view and time-in-window are close to a Markov state for a
  policy whose job is to walk 0.5-1.25 m to a visible point; a GRU would also make the PPO
  update sequence-shaped (whole windows per minibatch, or stale hidden states) and cost a
  256-wide recurrent matmul per env step. If it is added later, its hidden state belongs to
  `PolicyState` and is reset where the rollout's `done` is set.

Adapters (`make_policy_fn`): the rollout's policy contract
  policy_fn(policy_state, observation, key) -> (action, policy_state)
for ONE env (vmap it; it also works on a batch with leading axes and one key). action is []
int32 (a goal index for the global policy, 0/1/2 for the local one; `jaxplore.sim.env`'s
FORWARD / TURN_LEFT / TURN_RIGHT codes must equal the logits' order, which
`LOCAL_ACTIONS` records). The returned `PolicyState` holds what PPO needs from that decision:
`logp` (log-probability of the action under the sampling policy) and `value` (the critic's
value of the observation). The trainer stores (observation, action, logp, value) per decision.

Cost per call (XLA's FLOP count of the lowered forward, batch 1; `test_flops_per_call` pins
them; the input builders are excluded):
  GlobalPolicy, G = 240, default widths: 1.64e8 FLOPs, 36k parameters; it runs once per
    25 env steps, so 6.6e6 FLOPs per env frame.
  LocalPolicy, S = 64: 7.1e6 FLOPs, 286k parameters, every env step.
  Training at 20,000 env frames/s: 1.4e7 forward FLOPs per frame in the rollout, and a PPO
  update of 4 epochs (forward + backward ~ 3x forward) 12x that again: ~3.6 TFLOP/s in all,
  about 5 % of an H100's fp32 (non-tensor-core) peak and < 1 % of its dense bf16 peak, so the
  policies are not what bounds the frame rate; memory traffic is (the global update reads
  G² * 8 bytes = 0.46 MB of observation per sample per epoch).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from jaxplore.mapping import registration

# Logit order of the local policy: the env's action codes (jaxplore.sim.env FORWARD = 0,
# TURN_LEFT = 1, TURN_RIGHT = 2).
LOCAL_ACTIONS = ("forward", "turn_left", "turn_right")


# ------------------------------------------------------------------------------------------
# Global policy: input.


def _to_uint8(x: jax.Array) -> jax.Array:
  """A stored map channel (uint8 = p * 255, or float / bf16 probabilities) -> uint8."""
  if x.dtype == jnp.uint8:
    return x
  return jnp.round(jnp.clip(jnp.nan_to_num(x.astype(jnp.float32)), 0.0, 1.0) * 255.0
                   ).astype(jnp.uint8)


def pool_bins(size: int, grid: int) -> tuple[np.ndarray, np.ndarray]:
  """Adaptive pooling bins of `size` cells into `grid`: (start [grid], end [grid]) int.

  Bin i covers cells [floor(i * size / grid), ceil((i + 1) * size / grid)), PyTorch's
  `adaptive_max_pool2d` rule: the bins cover every cell, and neighbours share one cell where
  the boundary i * size / grid is not an integer.
  """
  i = np.arange(grid)
  start = (i * size) // grid
  end = -((-(i + 1) * size) // grid)
  return start, end


def adaptive_max_pool(x: jax.Array, grid: int) -> jax.Array:
  """[M, M, C] -> [grid, grid, C] max over each `pool_bins` bin (rows, then columns).

  Values must be >= 0 (map channels): cells outside a bin are masked with 0. The largest bin
  has k = ceil(M / grid) (+1) cells; a static loop over the k offsets keeps the intermediate
  at [grid, M, C] instead of [grid, k, M, C].
  """
  m = x.shape[0]
  start, end = pool_bins(m, grid)
  k = int((end - start).max())
  zero = jnp.zeros((), x.dtype)
  rows = None
  for r in range(k):
    idx = np.minimum(start + r, m - 1)
    valid = jnp.asarray((start + r) < end)[:, None, None]
    part = jnp.where(valid, jnp.take(x, idx, axis=0), zero)
    rows = part if rows is None else jnp.maximum(rows, part)
  out = None
  for r in range(k):
    idx = np.minimum(start + r, m - 1)
    valid = jnp.asarray((start + r) < end)[None, :, None]
    part = jnp.where(valid, jnp.take(rows, idx, axis=1), zero)
    out = part if out is None else jnp.maximum(out, part)
  return out


def global_policy_input(global_map: jax.Array, visited: jax.Array, pose_cell: jax.Array,
                        grid: int) -> jax.Array:
  """The global policy's observation for ONE agent.

  Args:
    global_map: [M, M, 2] stored global map (channel 0 obstacle, 1 explored), uint8
      (p * 255) or float probabilities, or a `registration.PackedMap` (decoded here; a
      4-bit level l reads as round(l / 15 * 255)) (`mapping.registration` conventions).
    visited: [M, M] bool, cells the agent's (estimated) position has occupied.
    pose_cell: [2] int32 (row, col) of the agent in the global map
      (`mapping.registration.agent_cell`); clipped into the map.
    grid: G, the policy's grid (static), 1 <= G <= M.

  Returns:
    [G, G, 8] uint8 in 0..255 (probabilities x 255; position and visited 0 or 255):
    channels 0-3 obstacle, explored, position, visited max-pooled with `pool_bins` over the
    whole map; 4-7 the same four cropped G x G around the agent (crop rows
    pose_row - G // 2 ... pose_row - G // 2 + G - 1, likewise columns; zero outside the map).
    uint8 keeps the PPO buffer at G² * 8 bytes per decision (0.46 MB at G = 240).
  """
  if isinstance(global_map, registration.PackedMap):
    global_map = registration.decode_map(global_map)
  m = global_map.shape[0]
  if global_map.ndim != 3 or global_map.shape[1] != m or global_map.shape[2] != 2:
    raise ValueError(f"global_policy_input: global_map must be [M, M, 2]; got "
                     f"{tuple(global_map.shape)}")
  if tuple(visited.shape) != (m, m):
    raise ValueError(f"global_policy_input: visited must be [M, M] = {(m, m)}; got "
                     f"{tuple(visited.shape)}")
  if not 1 <= grid <= m:
    raise ValueError(f"global_policy_input: grid G={grid} must lie in 1..M={m} (the global "
                     "map's size): a larger G has no pooled cells to index")
  maps = _to_uint8(global_map)
  trail = jnp.where(visited, jnp.uint8(255), jnp.uint8(0))[..., None]
  cell = jnp.clip(jnp.asarray(pose_cell, jnp.int32), 0, m - 1)

  # Pooled: the position channel is analytic (the bins holding the agent's row / column).
  start, end = pool_bins(m, grid)
  in_row = (jnp.asarray(start) <= cell[0]) & (cell[0] < jnp.asarray(end))
  in_col = (jnp.asarray(start) <= cell[1]) & (cell[1] < jnp.asarray(end))
  pooled_pos = jnp.where(in_row[:, None] & in_col[None, :], jnp.uint8(255), jnp.uint8(0))
  pooled = jnp.concatenate([adaptive_max_pool(maps, grid), pooled_pos[..., None],
                            adaptive_max_pool(trail, grid)], axis=-1)

  # Cropped: gather G rows / columns around the agent, zero outside the map.
  offsets = jnp.arange(grid) - grid // 2
  rows, cols = cell[0] + offsets, cell[1] + offsets
  inside = (((rows >= 0) & (rows < m))[:, None] & ((cols >= 0) & (cols < m))[None, :])

  def crop(x):
    x = jnp.take(jnp.take(x, jnp.clip(rows, 0, m - 1), axis=0), jnp.clip(cols, 0, m - 1),
                 axis=1)
    return jnp.where(inside[..., None], x, jnp.uint8(0))

  crop_pos = jnp.zeros((grid, grid, 1), jnp.uint8).at[grid // 2, grid // 2, 0].set(255)
  cropped = jnp.concatenate([crop(maps), crop_pos, crop(trail)], axis=-1)
  return jnp.concatenate([pooled, cropped], axis=-1)


def goal_cell(action: jax.Array, map_size: int, grid: int) -> jax.Array:
  """Global-map (row, col) int32 [..., 2] of goal index `action` [...] of the G x G grid.

  Goal a is pooled cell (a // G, a % G); its map cell is the centre of that pooling bin,
  floor((i + 0.5) * M / G) (the authors' "scaled by M / G"), inside 0..M-1.
  """
  a = jnp.asarray(action, jnp.int32)
  ij = jnp.stack([a // grid, a % grid], axis=-1)
  cell = jnp.floor((ij.astype(jnp.float32) + 0.5) * (map_size / grid)).astype(jnp.int32)
  return jnp.clip(cell, 0, map_size - 1)


# ------------------------------------------------------------------------------------------
# Global policy: network.


@dataclasses.dataclass(frozen=True)
class GlobalPolicyConfig:
  """Sizes of `GlobalPolicy`.

  Attributes:
    grid: G, the goal grid and input size (240 in the paper); a multiple of
      2 ** len(features).
    features: encoder widths, one stride-2 3x3 conv level each (G -> G/2 -> ...).
    decoder: decoder widths at resolutions G, G/2, ..., G / 2^(L-1) (L = len(features)).
    value_hidden: width of the value MLP.
    compute_dtype: "float32" or "bfloat16" activations (parameters stay float32; logits
      and value are returned in float32).
  """
  grid: int = 240
  features: tuple[int, ...] = (16, 32, 32)
  decoder: tuple[int, ...] = (8, 16, 16)
  value_hidden: int = 64
  compute_dtype: str = "float32"

  def __post_init__(self):
    levels = len(self.features)
    if levels < 1 or len(self.decoder) != levels:
      raise ValueError(f"GlobalPolicyConfig: features and decoder must be non-empty and of "
                       f"equal length; got {self.features} and {self.decoder}")
    if self.grid < 2 ** levels or self.grid % (2 ** levels):
      raise ValueError(f"GlobalPolicyConfig.grid={self.grid} must be a positive multiple of "
                       f"2 ** len(features) = {2 ** levels} (one halving per level)")
    if min(self.features + self.decoder) < 1 or self.value_hidden < 1:
      raise ValueError("GlobalPolicyConfig: widths must be >= 1")
    _check_dtype("GlobalPolicyConfig", self.compute_dtype)


def _check_dtype(owner: str, name: str):
  if name not in ("float32", "bfloat16"):
    raise ValueError(f"{owner}.compute_dtype must be 'float32' or 'bfloat16'; got {name!r}")


def _init(gain: float):
  """Truncated-normal kernels of std gain / sqrt(fan_in): He init for ReLU layers (gain
  sqrt 2), 1 for the value head, 0.01 for policy heads (near-uniform first actions, as the
  orthogonal(0.01) heads of PPO codes; plain variance scaling avoids a QR per init)."""
  return nnx.initializers.variance_scaling(gain * gain, "fan_in", "truncated_normal")


class GlobalPolicy(nnx.Module):
  """[..., G, G, 8] observation (uint8 0..255, or float in [0, 1]) -> (logits [..., G*G],
  value [...]) (module docstring).

  Encoder: L stride-2 3x3 convs (widths cfg.features), a 3x3 conv at the bottleneck and a
  global-context vector (mean over the bottleneck -> linear, added back everywhere) so every
  goal logit sees the whole map. Decoder: per level a 2x2 stride-2 transposed conv, plus a 1x1
  projection of the encoder's skip at that resolution (the input at full resolution), and a
  3x3 conv at the coarse levels (G/4 and below; 3x3 convs at G and G/2 would double the cost).
  Head: a 1x1 conv to one logit per cell, initialised at scale 0.01 so the first goals are
  near-uniform. Value: [mean, max] of the bottleneck -> MLP -> scalar.
  """

  def __init__(self, cfg: GlobalPolicyConfig = GlobalPolicyConfig(), *, rngs: nnx.Rngs):
    self.cfg = cfg
    dt = jnp.dtype(cfg.compute_dtype)
    gain = math.sqrt(2.0)
    widths = (8,) + tuple(cfg.features)
    self.down = nnx.List([
        nnx.Conv(widths[i], widths[i + 1], (3, 3), strides=2, kernel_init=_init(gain),
                 dtype=dt, rngs=rngs) for i in range(len(cfg.features))])
    c = widths[-1]
    self.mid = nnx.Conv(c, c, (3, 3), kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.context = nnx.Linear(c, c, kernel_init=_init(1.0), dtype=dt, rngs=rngs)
    levels = len(cfg.features)
    # Decoder level i (output resolution G / 2^i), run from i = L-1 down to 0.
    up, skip, refine = [], [], []
    for i in range(levels):
      below = c if i == levels - 1 else cfg.decoder[i + 1]
      # A 2x2 stride-2 transposed conv gives each output one tap of its 4: fan-in is a
      # quarter of the kernel's, hence twice the gain.
      up.append(nnx.ConvTranspose(below, cfg.decoder[i], (2, 2), strides=(2, 2),
                                  kernel_init=_init(2 * gain), dtype=dt, rngs=rngs))
      skip.append(nnx.Conv(widths[i], cfg.decoder[i], (1, 1), kernel_init=_init(gain),
                           dtype=dt, rngs=rngs))
      refine.append(nnx.Conv(cfg.decoder[i], cfg.decoder[i], (3, 3),
                             kernel_init=_init(gain), dtype=dt, rngs=rngs) if i >= 2 else None)
    self.up, self.skip = nnx.List(up), nnx.List(skip)
    self.refine = nnx.List([r for r in refine if r is not None])
    self.head = nnx.Conv(cfg.decoder[0], 1, (1, 1), kernel_init=_init(0.01), dtype=dt, rngs=rngs)
    self.value1 = nnx.Linear(2 * c, cfg.value_hidden, kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.value2 = nnx.Linear(cfg.value_hidden, 1, kernel_init=_init(1.0), dtype=dt, rngs=rngs)

  def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    g = self.cfg.grid
    if tuple(obs.shape[-3:]) != (g, g, 8):
      raise ValueError(f"GlobalPolicy: observation must be [..., {g}, {g}, 8]; got "
                       f"{tuple(obs.shape)}")
    dt = jnp.dtype(self.cfg.compute_dtype)
    x = obs.astype(dt) / 255.0 if obs.dtype == jnp.uint8 else obs.astype(dt)
    skips = [x]
    h = x
    for conv in self.down:
      h = jax.nn.relu(conv(h))
      skips.append(h)
    h = jax.nn.relu(self.mid(h))
    h = jax.nn.relu(h + self.context(h.mean(axis=(-3, -2)))[..., None, None, :])
    pooled = jnp.concatenate([h.mean(axis=(-3, -2)), h.max(axis=(-3, -2))], axis=-1)
    value = self.value2(jax.nn.relu(self.value1(pooled)))[..., 0].astype(jnp.float32)
    levels = len(self.cfg.features)
    for i in reversed(range(levels)):
      h = jax.nn.relu(self.up[i](h) + self.skip[i](skips[i]))
      if i >= 2:
        h = jax.nn.relu(self.refine[i - 2](h))
    logits = self.head(h)[..., 0].astype(jnp.float32)
    return logits.reshape(logits.shape[:-2] + (g * g,)), value


# ------------------------------------------------------------------------------------------
# Local policy.


@dataclasses.dataclass(frozen=True)
class LocalPolicyConfig:
  """Sizes and encodings of `LocalPolicy` and `local_policy_input`.

  Attributes:
    view_size: S, the side of the downsampled RGB-D view (64; 128 = the sensor itself).
    max_depth: metres mapped to 255 in the view's depth channel (the sensor's range).
    distance_bins: log-spaced buckets of the goal distance between min_distance and
      max_distance (bucket 0 below, the last above).
    min_distance, max_distance: metres.
    angle_bins: bins of the goal angle over [-pi, pi) (72: 5 degrees, the authors').
    time_bins: bins of the step within the global window (30, the authors'; steps beyond
      are put in the last bin).
    embed_dim: width of each embedding.
    hidden: width of the visual feature and of the core MLP.
    compute_dtype: "float32" or "bfloat16" activations (as GlobalPolicyConfig's).
  """
  view_size: int = 64
  max_depth: float = 10.0
  distance_bins: int = 20
  min_distance: float = 0.05
  max_distance: float = 5.0
  angle_bins: int = 72
  time_bins: int = 30
  embed_dim: int = 32
  hidden: int = 256
  compute_dtype: str = "float32"

  def __post_init__(self):
    if self.view_size < 36:
      raise ValueError(f"LocalPolicyConfig.view_size={self.view_size} must be >= 36 (the CNN's "
                       "8/4, 4/2, 3/1 convs need it)")
    if not 0.0 < self.min_distance < self.max_distance:
      raise ValueError(f"LocalPolicyConfig: need 0 < min_distance < max_distance; got "
                       f"{self.min_distance}, {self.max_distance}")
    if min(self.distance_bins, self.angle_bins, self.time_bins) < 2:
      raise ValueError("LocalPolicyConfig: distance_bins, angle_bins, time_bins must be >= 2")
    if self.max_depth <= 0:
      raise ValueError(f"LocalPolicyConfig.max_depth={self.max_depth} must be > 0")
    _check_dtype("LocalPolicyConfig", self.compute_dtype)


def _downsample(x: jax.Array, size: int) -> jax.Array:
  """[H, W, C] float -> [size, size, C]: area mean when H and W are multiples, else resize."""
  h, w = x.shape[:2]
  if h % size == 0 and w % size == 0:
    return x.reshape(size, h // size, size, w // size, -1).mean(axis=(1, 3))
  return jax.image.resize(x, (size, size, x.shape[-1]), "linear", antialias=True)


def local_policy_input(rgb: jax.Array, depth: jax.Array, goal: jax.Array, time: jax.Array,
                       cfg: LocalPolicyConfig = LocalPolicyConfig()) -> dict[str, jax.Array]:
  """The local policy's observation for ONE agent.

  Args:
    rgb: [H, W, 3] uint8; depth: [H, W] float32 z-depth, metres (0 = no return).
    goal: [2] float32 (distance m, angle rad) of the local goal relative to the estimated
      pose (angle 0 = straight ahead, positive to the left).
    time: [] int32 steps since the current global goal was set.

  Returns:
    {'view': [S, S, 4] uint8 (RGB, then depth * 255 / max_depth with no-return read as
    max_depth, far being what a missing return mostly means; one level = 3.9 cm at 10 m),
    'goal': [2] float32, 'time': [] int32}; 16 KB per decision at S = 64.
  """
  if rgb.ndim != 3 or rgb.shape[-1] != 3 or tuple(depth.shape) != tuple(rgb.shape[:2]):
    raise ValueError(f"local_policy_input: rgb must be [H, W, 3] and depth [H, W]; got "
                     f"{tuple(rgb.shape)} and {tuple(depth.shape)}")
  d = jnp.where(depth > 0, jnp.minimum(depth, cfg.max_depth), cfg.max_depth)
  x = jnp.concatenate([rgb.astype(jnp.float32), (d * (255.0 / cfg.max_depth))[..., None]],
                      axis=-1)
  view = jnp.round(jnp.clip(_downsample(x, cfg.view_size), 0.0, 255.0)).astype(jnp.uint8)
  return dict(view=view, goal=jnp.asarray(goal, jnp.float32), time=jnp.asarray(time, jnp.int32))


def goal_buckets(goal: jax.Array, time: jax.Array, cfg: LocalPolicyConfig
                 ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(distance bucket, angle bin, time bin), int32 [...] each, of goal [..., 2], time [...].

  distance: searchsorted over log-spaced edges geomspace(min, max, distance_bins - 1),
  so bucket 0 is < min_distance and distance_bins - 1 is >= max_distance; angle: wrapped
  to [-pi, pi), floor((angle + pi) / (2 pi / angle_bins)); time: clipped to 0..time_bins-1.
  """
  edges = jnp.asarray(np.geomspace(cfg.min_distance, cfg.max_distance, cfg.distance_bins - 1),
                      jnp.float32)
  dist = jnp.searchsorted(edges, goal[..., 0], side="right").astype(jnp.int32)
  angle = jnp.mod(goal[..., 1] + math.pi, 2 * math.pi)
  abin = jnp.floor(angle / (2 * math.pi / cfg.angle_bins)).astype(jnp.int32)
  abin = jnp.clip(abin, 0, cfg.angle_bins - 1)
  tbin = jnp.clip(time.astype(jnp.int32), 0, cfg.time_bins - 1)
  return dist, abin, tbin


class LocalPolicy(nnx.Module):
  """{'view': [..., S, S, 4] uint8, 'goal': [..., 2], 'time': [...]} -> (logits [..., 3],
  value [...]) (module docstring).

  View CNN: 8x8/4 (32), 4x4/2 (64), 3x3/1 (32) VALID convs, ReLU, flatten, linear to
  cfg.hidden. Goal: three embeddings (`goal_buckets`), concatenated with the visual feature,
  one ReLU linear layer of cfg.hidden; heads: 3 logits (init scale 0.01), 1 value.
  """

  def __init__(self, cfg: LocalPolicyConfig = LocalPolicyConfig(), *, rngs: nnx.Rngs):
    self.cfg = cfg
    dt = jnp.dtype(cfg.compute_dtype)
    gain = math.sqrt(2.0)
    self.conv1 = nnx.Conv(4, 32, (8, 8), strides=4, padding="VALID",
                          kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.conv2 = nnx.Conv(32, 64, (4, 4), strides=2, padding="VALID",
                          kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.conv3 = nnx.Conv(64, 32, (3, 3), strides=1, padding="VALID",
                          kernel_init=_init(gain), dtype=dt, rngs=rngs)
    s = (cfg.view_size - 8) // 4 + 1
    s = (s - 4) // 2 + 1
    s = s - 2
    self.visual = nnx.Linear(s * s * 32, cfg.hidden, kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.distance = nnx.Embed(cfg.distance_bins, cfg.embed_dim, dtype=dt, rngs=rngs)
    self.angle = nnx.Embed(cfg.angle_bins, cfg.embed_dim, dtype=dt, rngs=rngs)
    self.time = nnx.Embed(cfg.time_bins, cfg.embed_dim, dtype=dt, rngs=rngs)
    self.core = nnx.Linear(cfg.hidden + 3 * cfg.embed_dim, cfg.hidden,
                           kernel_init=_init(gain), dtype=dt, rngs=rngs)
    self.policy = nnx.Linear(cfg.hidden, len(LOCAL_ACTIONS), kernel_init=_init(0.01),
                             dtype=dt, rngs=rngs)
    self.value = nnx.Linear(cfg.hidden, 1, kernel_init=_init(1.0), dtype=dt, rngs=rngs)

  def __call__(self, obs: dict[str, jax.Array]) -> tuple[jax.Array, jax.Array]:
    view = obs["view"]
    size = self.cfg.view_size
    if tuple(view.shape[-3:]) != (size, size, 4):
      raise ValueError(f"LocalPolicy: obs['view'] must be [..., {size}, {size}, 4]; got "
                       f"{tuple(view.shape)}")
    dt = jnp.dtype(self.cfg.compute_dtype)
    x = view.astype(dt) / 255.0 if view.dtype == jnp.uint8 else view.astype(dt)
    h = jax.nn.relu(self.conv1(x))
    h = jax.nn.relu(self.conv2(h))
    h = jax.nn.relu(self.conv3(h))
    h = jax.nn.relu(self.visual(h.reshape(h.shape[:-3] + (-1,))))
    dist, angle, time = goal_buckets(obs["goal"], obs["time"], self.cfg)
    h = jnp.concatenate([h, self.distance(dist), self.angle(angle), self.time(time)], axis=-1)
    h = jax.nn.relu(self.core(h))
    return (self.policy(h).astype(jnp.float32),
            self.value(h)[..., 0].astype(jnp.float32))


def init_policy(make: Callable[[nnx.Rngs], nnx.Module], key: jax.Array
                ) -> tuple[nnx.GraphDef, nnx.State]:
  """(graphdef, params) of `make(rngs)`, e.g. `lambda r: GlobalPolicy(cfg, rngs=r)`.

  Shapes first (`nnx.eval_shape`: the graphdef without running an initialiser), then the
  parameters from ONE jitted init (eager initialisation compiles every op separately).
  key: a PRNG key (any impl: an "rbg" key compiles the init several times faster on CPU).
  """
  graphdef, _ = nnx.split(nnx.eval_shape(lambda: make(nnx.Rngs(0))))
  params = jax.jit(lambda k: nnx.split(make(nnx.Rngs(k)))[1])(key)
  return graphdef, params


# ------------------------------------------------------------------------------------------
# Adapters to the rollout's policy contract.


@struct.dataclass
class PolicyState:
  """What a learned policy's last decision leaves for PPO (one env; [B] under vmap).

  Attributes:
    logp: [] float32 log-probability of the last action under the policy that sampled it
      (for a deterministic policy, of the argmax under the softmax).
    value: [] float32 the critic's value of the observation the action was taken from.
  """
  logp: jax.Array
  value: jax.Array


def init_policy_state() -> PolicyState:
  """Zeros: the state before the first decision (read by nobody)."""
  return PolicyState(logp=jnp.float32(0.0), value=jnp.float32(0.0))


PolicyFn = Callable[[PolicyState, Any, jax.Array], tuple[jax.Array, PolicyState]]


def make_policy_fn(graphdef: nnx.GraphDef, params: nnx.State, *,
                   deterministic: bool = False) -> PolicyFn:
  """policy_fn(policy_state, observation, key) -> (action [] int32, PolicyState).

  Build it inside the jitted iteration from the current params (they are closed over as
  traced values, so vmapping policy_fn over envs shares them). The observation is what
  `global_policy_input` / `local_policy_input` return (for a GlobalPolicy / LocalPolicy
  graphdef). Sampling draws from the softmax of the logits with `key`; deterministic=True
  takes the argmax (key unused). The incoming policy_state is not read (the policies are
  feed-forward); the returned one carries logp and value of this decision.
  """
  def policy_fn(policy_state: PolicyState, observation: Any, key: jax.Array):
    del policy_state
    model = nnx.merge(graphdef, params)
    logits, value = model(observation)
    logits = logits.astype(jnp.float32)
    if deterministic:
      action = jnp.argmax(logits, axis=-1)
    else:
      action = jax.random.categorical(key, logits, axis=-1)
    action = action.astype(jnp.int32)
    logp = jnp.take_along_axis(jax.nn.log_softmax(logits, axis=-1), action[..., None],
                               axis=-1)[..., 0]
    return action, PolicyState(logp=logp, value=value.astype(jnp.float32))

  return policy_fn
