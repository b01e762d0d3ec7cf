"""Registration of egocentric local maps into the global map, and ground-truth maps.

Global-map convention:
  * The global map is [M, M, 2] (M odd: 961 small, 2001 large), cells of `cell_size` metres,
    channel 0 obstacle probability, channel 1 explored probability, stored compactly
    (`storage`: uint8 = round(p * 255), or bfloat16, or float32 for tests).
  * Its frame is the agent frame at the start of the episode: omega_0 = (0, 0, 0) is the
    centre of cell (c, c), c = M // 2, x along the start heading, y to its left.
  * Axes follow the ground-truth occupancy grid: row i grows with y, column j with x; cell
    (i, j) has centre (x, y) = ((j - c) * cell_size, (i - c) * cell_size). Displayed with
    origin='lower' it shows the start heading pointing right.
  Local maps use the image-like egocentric convention of `projection` (agent at the centre
  cell looking up the rows), so the local -> global warp includes that axis change.

Fusion (OccAnt's "moving_average" registration, momentum beta = 0.9 in the authors' code).
With p the warped local map and m the stored map, per cell and for both channels:
  * p_explored <= explored_threshold (0.5): m is kept (unseen or outside the local map;
    bilinear warping leaves cells beyond the local map at 0, so they never write);
  * else, if m_explored == 0 (never written): m := p;
  * else: m := beta * m + (1 - beta) * p.
Only a W x W window around the agent, large enough to hold the rotated local map
(`window_size`), is read and written (`lax.dynamic_slice` / `dynamic_update_slice`); the
rest of the map is untouched. A non-finite pose writes nothing (rule, not NaN).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore import geometry
from jaxplore.mapping.projection import LocalMapConfig, local_cell_centres

Storage = Literal["uint8", "bfloat16", "float32"]

# The scene contract's occupancy codes (jaxplore.scenes.types); repeated here so that mapping
# does not import the scene package.
OCC_OUTSIDE, OCC_FREE, OCC_OBSTACLE = 0, 1, 2

# Sampling coordinates within this many cells of an integer are snapped to it, so that
# rotations by multiples of 90° and whole-cell translations copy cells exactly instead of
# smearing float32 round-off (cos(pi/2) = -4e-8) into 1e-6 blends. 1e-4 cell = 5 microns.
_SNAP = 1e-4


@dataclasses.dataclass(frozen=True)
class GlobalMapConfig:
  """Global map size, storage and fusion rule (module docstring)."""
  size: int = 961                    # M, odd (961 small apartments, 2001 large)
  cell_size: float = 0.05            # metres per cell, equal to the local map's
  momentum: float = 0.9              # beta of the moving average
  explored_threshold: float = 0.5    # warped explored prob above which a cell is written
  storage: Storage = "uint8"

  def __post_init__(self):
    if self.size % 2 != 1:
      raise ValueError(f"GlobalMapConfig.size must be odd (omega_0 is the centre cell); "
                       f"got {self.size}")
    if self.storage not in ("uint8", "bfloat16", "float32"):
      raise ValueError(f"GlobalMapConfig.storage must be uint8, bfloat16 or float32; got "
                       f"{self.storage!r}")
    if not 0.0 <= self.momentum < 1.0:
      raise ValueError(f"GlobalMapConfig.momentum must be in [0, 1); got {self.momentum}")

  @property
  def centre(self) -> int:
    return self.size // 2

  @property
  def dtype(self):
    return {"uint8": jnp.uint8, "bfloat16": jnp.bfloat16, "float32": jnp.float32}[self.storage]


# ------------------------------------------------------------------------------------------
# Storage.


def init_global_map(cfg: GlobalMapConfig = GlobalMapConfig()) -> jax.Array:
  """An empty global map: [M, M, 2] zeros in the storage dtype (unknown everywhere)."""
  return jnp.zeros((cfg.size, cfg.size, 2), cfg.dtype)


def encode_map(p: jax.Array, storage: Storage) -> jax.Array:
  """Probabilities (float, clipped to [0, 1]; NaN -> 0) -> stored dtype."""
  p = jnp.clip(jnp.nan_to_num(p.astype(jnp.float32), nan=0.0), 0.0, 1.0)
  if storage == "uint8":
    return jnp.round(p * 255.0).astype(jnp.uint8)
  return p.astype(jnp.bfloat16 if storage == "bfloat16" else jnp.float32)


def decode_map(m: jax.Array) -> jax.Array:
  """Stored map (uint8 / bf16 / f32) -> float32 probabilities in [0, 1]."""
  if m.dtype == jnp.uint8:
    return m.astype(jnp.float32) / 255.0
  return m.astype(jnp.float32)


def global_map_bytes(cfg: GlobalMapConfig = GlobalMapConfig()) -> int:
  """Bytes one env's global map occupies (M * M * 2 * itemsize); 1.85 MB for 961² uint8."""
  return cfg.size * cfg.size * 2 * int(np.dtype(cfg.dtype).itemsize)


# ------------------------------------------------------------------------------------------
# Sampling.


def _snap(q: jax.Array) -> jax.Array:
  r = jnp.round(q)
  return jnp.where(jnp.abs(q - r) < _SNAP, r, q)


def sample_local_map(local: jax.Array, forward: jax.Array, left: jax.Array,
                     cfg: LocalMapConfig) -> jax.Array:
  """Bilinearly samples a local map at agent-frame points, zero outside the map.

  Cell (r, c)'s value sits at its centre (forward, left) = ((a - r), (a - c)) * cell_size;
  between centres values are blended bilinearly; beyond the outer centres the map fades to
  0 within one cell (as grid_sample with zero padding and align_corners=True).

  Args:
    local: [L, L, C] float local map.
    forward, left: [...] float32 agent-frame coordinates, metres (same shape).
    cfg: local map geometry.

  Returns:
    [..., C] float32 samples.
  """
  L = cfg.size
  a = cfg.centre
  r = _snap(a - forward / cfg.cell_size)
  c = _snap(a - left / cfg.cell_size)
  r0 = jnp.floor(r)
  c0 = jnp.floor(c)
  fr = (r - r0)[..., None]
  fc = (c - c0)[..., None]
  # One cell of zero padding; indices clipped into it keep far-away samples at exactly 0
  # (and keep NaN coordinates from indexing garbage: clip maps them into the pad).
  padded = jnp.pad(local.astype(jnp.float32), ((1, 1), (1, 1), (0, 0)))
  r0 = jnp.nan_to_num(r0, nan=-1.0)
  c0 = jnp.nan_to_num(c0, nan=-1.0)

  def at(ri, ci):
    ri = jnp.clip(ri, -1, L).astype(jnp.int32) + 1
    ci = jnp.clip(ci, -1, L).astype(jnp.int32) + 1
    return padded[ri, ci]

  fr = jnp.nan_to_num(fr)
  fc = jnp.nan_to_num(fc)
  return ((1 - fr) * (1 - fc) * at(r0, c0) + (1 - fr) * fc * at(r0, c0 + 1)
          + fr * (1 - fc) * at(r0 + 1, c0) + fr * fc * at(r0 + 1, c0 + 1))


def warp_local_to_frame(prev_local: jax.Array, delta: jax.Array,
                        cfg: LocalMapConfig) -> jax.Array:
  """Rototranslates l_{t-1} into the agent frame at t (the pose estimator's input).

  Args:
    prev_local: [L, L, C] local map in the agent frame at t-1.
    delta: [3] float32 pose at t in the frame at t-1 (forward m, left m, turn rad).
    cfg: local map geometry.

  Returns:
    [L, L, C] float32: what l_{t-1} says about each cell of the local map at t (0 where
    l_{t-1} has no cell).
  """
  fwd, lft = local_cell_centres(cfg)
  pts = jnp.stack([fwd, lft], axis=-1)
  p_prev = delta[:2] + geometry.rotate(pts, delta[2])
  return sample_local_map(prev_local, p_prev[..., 0], p_prev[..., 1], cfg)


# ------------------------------------------------------------------------------------------
# Registration into the global map.


def window_size(local_cfg: LocalMapConfig) -> int:
  """Side W of the global window written per step: holds the local map at any yaw.

  The farthest local-cell corner is (a + 0.5) * sqrt(2) cells from the agent; add one cell
  of bilinear support and half a cell for the agent's sub-cell offset. 147 for L = 101.
  """
  half = math.ceil((local_cfg.centre + 0.5) * math.sqrt(2.0) + 1.5)
  return 2 * half + 1


def agent_cell(pose: jax.Array, cfg: GlobalMapConfig) -> jax.Array:
  """Global (row, col) int32 [2] of the cell containing the map-frame pose (unclipped)."""
  col = jnp.floor(pose[0] / cfg.cell_size + 0.5).astype(jnp.int32) + cfg.centre
  row = jnp.floor(pose[1] / cfg.cell_size + 0.5).astype(jnp.int32) + cfg.centre
  return jnp.stack([row, col])


def window_start(pose: jax.Array, local_cfg: LocalMapConfig,
                 global_cfg: GlobalMapConfig) -> jax.Array:
  """Top-left (row, col) int32 [2] of the W x W window around the agent, inside the map."""
  w = window_size(local_cfg)
  start = agent_cell(pose, global_cfg) - w // 2
  return jnp.clip(start, 0, global_cfg.size - w)


def local_to_global_window(local: jax.Array, pose: jax.Array, local_cfg: LocalMapConfig,
                           global_cfg: GlobalMapConfig) -> tuple[jax.Array, jax.Array]:
  """Warps a local map into the global frame over the window around the agent.

  Inverse warp: every window cell centre is moved into the agent frame and the local map is
  sampled there bilinearly (`sample_local_map`), so rotation + sub-cell translation are one
  resampling and a 90° rotation is an exact permutation.

  Args:
    local: [L, L, C] float local map (probabilities).
    pose: [3] float32 agent pose (x m, y m, yaw rad) in the global-map frame.
    local_cfg, global_cfg: geometries (same cell_size expected).

  Returns:
    window: [W, W, C] float32 warped local map.
    start: [2] int32 (row, col) of window[0, 0] in the global map.
  """
  w = window_size(local_cfg)
  if global_cfg.size < w:
    raise ValueError(f"global map of {global_cfg.size} cells is smaller than the "
                     f"{w}-cell registration window of a {local_cfg.size}-cell local map")
  start = window_start(pose, local_cfg, global_cfg)
  idx = jnp.arange(w, dtype=jnp.int32)
  rows = (start[0] + idx - global_cfg.centre).astype(jnp.float32) * global_cfg.cell_size
  cols = (start[1] + idx - global_cfg.centre).astype(jnp.float32) * global_cfg.cell_size
  y, x = jnp.meshgrid(rows, cols, indexing="ij")
  rel = geometry.rotate(jnp.stack([x - pose[0], y - pose[1]], axis=-1), -pose[2])
  return sample_local_map(local, rel[..., 0], rel[..., 1], local_cfg), start


def global_to_local(global_map: jax.Array, pose: jax.Array, local_cfg: LocalMapConfig,
                    global_cfg: GlobalMapConfig) -> jax.Array:
  """The global map seen from `pose`: an egocentric [L, L, 2] map (inverse of the warp above).

  Every local cell centre is moved into the map frame with `pose` and the stored map is
  sampled there bilinearly, reading only the W x W window around the agent (zero outside
  it and outside the map). It is the pose estimator's reference with pose_reference =
  "global" (`navigator_maps`): l_{t-1} fused with everything registered before it.

  Args:
    global_map: [M, M, 2] stored global map (any storage dtype).
    pose: [3] float32 pose (x m, y m, yaw rad) in the global-map frame.
    local_cfg, global_cfg: geometries (same cell_size expected).

  Returns:
    [L, L, 2] float32 probabilities (obstacle, explored).
  """
  w = window_size(local_cfg)
  start = window_start(pose, local_cfg, global_cfg)
  window = decode_map(jax.lax.dynamic_slice(global_map, (start[0], start[1], 0), (w, w, 2)))
  fwd, lft = local_cell_centres(local_cfg)
  xy = pose[:2] + geometry.rotate(jnp.stack([fwd, lft], axis=-1), pose[2])
  col = _snap(xy[..., 0] / global_cfg.cell_size + global_cfg.centre - start[1])
  row = _snap(xy[..., 1] / global_cfg.cell_size + global_cfg.centre - start[0])
  r0, c0 = jnp.floor(row), jnp.floor(col)
  fr, fc = (row - r0)[..., None], (col - c0)[..., None]
  padded = jnp.pad(window, ((1, 1), (1, 1), (0, 0)))

  def at(ri, ci):
    ri = jnp.clip(ri, -1, w).astype(jnp.int32) + 1
    ci = jnp.clip(ci, -1, w).astype(jnp.int32) + 1
    return padded[ri, ci]

  return ((1 - fr) * (1 - fc) * at(r0, c0) + (1 - fr) * fc * at(r0, c0 + 1)
          + fr * (1 - fc) * at(r0 + 1, c0) + fr * fc * at(r0 + 1, c0 + 1))


def fuse(stored: jax.Array, new: jax.Array, cfg: GlobalMapConfig) -> jax.Array:
  """OccAnt moving-average fusion (module docstring) of float maps [..., 2] -> [..., 2]."""
  write = new[..., 1:2] > cfg.explored_threshold
  unfilled = stored[..., 1:2] == 0.0
  blended = cfg.momentum * stored + (1.0 - cfg.momentum) * new
  return jnp.where(write, jnp.where(unfilled, new, blended), stored)


def register_local_map(global_map: jax.Array, local: jax.Array, pose: jax.Array,
                       local_cfg: LocalMapConfig = LocalMapConfig(),
                       global_cfg: GlobalMapConfig = GlobalMapConfig()) -> jax.Array:
  """Fuses a local map, seen from `pose`, into the global map (one agent).

  Args:
    global_map: [M, M, 2] stored global map (dtype of global_cfg.storage).
    local: [L, L, 2] float local map probabilities (obstacle, explored), e.g. the mapper's
      sigmoid output or `project_depth`.
    pose: [3] float32 estimated pose in the global-map frame (metres, radians).

  Returns:
    [M, M, 2] updated stored map; cells outside the W x W window are bit-identical.
  """
  ok = jnp.all(jnp.isfinite(pose))
  pose = jnp.where(ok, pose, 0.0)
  window, start = local_to_global_window(local, pose, local_cfg, global_cfg)
  window = window * ok  # explored = 0 writes nothing
  w = window.shape[0]
  old = jax.lax.dynamic_slice(global_map, (start[0], start[1], 0), (w, w, 2))
  new = encode_map(fuse(decode_map(old), window, global_cfg), global_cfg.storage)
  return jax.lax.dynamic_update_slice(global_map, new, (start[0], start[1], 0))


# ------------------------------------------------------------------------------------------
# Ground truth from the scene's occupancy grid.


def _lookup_occupancy(occupancy: jax.Array, x: jax.Array, y: jax.Array,
                      gt_cell_size: float) -> jax.Array:
  """Nearest-cell lookup of world points (metres) in the GT grid; OCC_OUTSIDE off the grid."""
  g_rows, g_cols = occupancy.shape
  j = jnp.floor(x / gt_cell_size)
  i = jnp.floor(y / gt_cell_size)
  inside = (i >= 0) & (i < g_rows) & (j >= 0) & (j < g_cols)  # False for NaN too
  ii = jnp.clip(jnp.nan_to_num(i), 0, g_rows - 1).astype(jnp.int32)
  jj = jnp.clip(jnp.nan_to_num(j), 0, g_cols - 1).astype(jnp.int32)
  return jnp.where(inside, occupancy[ii, jj], jnp.uint8(OCC_OUTSIDE)).astype(jnp.uint8)


def crop_gt_local_map(occupancy: jax.Array, pose_world: jax.Array,
                      cfg: LocalMapConfig = LocalMapConfig(),
                      gt_cell_size: float = 0.05) -> tuple[jax.Array, jax.Array]:
  """The mapper's anticipation target: the true occupancy around the agent, egocentric.

  Each local cell centre is moved to the world with the TRUE pose and looks up the GT cell
  containing it (nearest, so labels are never blended). Cells off the GT grid are outside.

  Args:
    occupancy: [G, G] uint8 scene grid (0 outside, 1 free, 2 obstacle); cell [i, j] covers
      world x in [j, j+1) * gt_cell_size, y in [i, i+1) * gt_cell_size.
    pose_world: [3] float32 true agent pose (x m, y m, yaw rad) in the world.
    cfg: local map geometry.

  Returns:
    gt_local: [L, L, 2] float32 in {0, 1}: channel 0 = obstacle (code 2), channel 1 =
      inside the apartment (code 1 or 2; the whole-window "explorable" target).
    gt_mask: [L, L] float32 in {0, 1}: inside the apartment (where the obstacle label is
      defined; `mapper.mapper_loss` weights the obstacle BCE by it).
  """
  fwd, lft = local_cell_centres(cfg)
  world = pose_world[:2] + geometry.rotate(jnp.stack([fwd, lft], axis=-1), pose_world[2])
  occ = _lookup_occupancy(occupancy, world[..., 0], world[..., 1], gt_cell_size)
  inside = (occ != OCC_OUTSIDE).astype(jnp.float32)
  obstacle = (occ == OCC_OBSTACLE).astype(jnp.float32)
  return jnp.stack([obstacle, inside], axis=-1), inside


def gt_occupancy_to_global(occupancy: jax.Array, start_pose_world: jax.Array,
                           cfg: GlobalMapConfig = GlobalMapConfig(),
                           gt_cell_size: float = 0.05) -> jax.Array:
  """The scene grid resampled into the episode's global-map frame (for metrics, rewards).

  Args:
    occupancy: [G, G] uint8 scene grid (as in `crop_gt_local_map`).
    start_pose_world: [3] float32 the episode's true start pose in the world: the origin and
      x axis of the global-map frame.
    cfg: global map geometry.

  Returns:
    [M, M] uint8 occupancy codes (0 outside / off the scene grid, 1 free, 2 obstacle) with
    the global map's indexing: cell (i, j) centre at map (x, y) = ((j - c), (i - c)) * cell.
  """
  m = cfg.size
  coords = (jnp.arange(m, dtype=jnp.float32) - cfg.centre) * cfg.cell_size
  y, x = jnp.meshgrid(coords, coords, indexing="ij")
  world = start_pose_world[:2] + geometry.rotate(jnp.stack([x, y], axis=-1),
                                                 start_pose_world[2])
  return _lookup_occupancy(occupancy, world[..., 0], world[..., 1], gt_cell_size)
