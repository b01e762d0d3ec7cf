"""Registration of egocentric local maps into the global map, ground-truth maps and targets.

Global-map convention:
  * The global map is M x M cells (M odd: 961 small, 2001 large, `global_map_config`) of
    `cell_size` metres with two channels, obstacle probability and explored probability.
  * Its frame is the agent frame at the start of the episode: omega_0 = (0, 0, 0) is the
    centre of cell (c, c), c = M // 2, x along the start heading, y to its left.
  * Axes follow the ground-truth occupancy grid: row i grows with y, column j with x; cell
    (i, j) has centre (x, y) = ((j - c) * cell_size, (i - c) * cell_size). Displayed with
    origin='lower' it shows the start heading pointing right.
  Local maps use the image-like egocentric convention of `projection` (agent at the centre
  cell looking up the rows), so the local -> global warp includes that axis change.

Storage (`GlobalMapConfig.storage`). Plain storages hold a [M, M, 2] array: "float32",
"bfloat16", or "uint8" (round(p * 255)). Packed storages hold a `PackedMap` whose `data` is
uint8 [M, ceil(M / k)] with k cells per byte, packed along the columns, LSB first; each
cell's code is (obstacle level << explored_bits) | explored level, a level being
round(p * (2^bits - 1)):
  "obst2_expl6"  2 + 6 bits, k = 1 (one byte a cell): the predicted map; 0.92 MB at M = 961;
  "obst4_expl4"  4 + 4 bits, k = 1: the same bytes, a coarser explored channel;
  "obst3_expl1"  3 + 1 bits, k = 2: a map whose explored channel is binary (fused depth
                 projections: the pose estimator's map); 0.46 MB at M = 961;
  "expl1"        0 + 1 bit, k = 8: explored only, obstacle decodes as 0 (the oracle map of
                 the area seen); 0.12 MB at M = 961.
Read a stored map through `decode_map` (any storage -> float32 [..., M, M, 2]); a PackedMap
cannot be indexed by channel, so code that slices raw channels fails loudly instead of
misreading bits. Single-channel 1-bit maps (the visited trail, the collision map) are
`BitMap`s (`bitmap_*`). `map_state_bytes` adds up what a navigator carries per env.

Fusion (OccAnt's "moving_average" registration, momentum beta = 0.9 in the authors' code),
per cell, with p the warped local map and m the stored map (both channels):
  * no evidence, max(p_obstacle, p_explored) <= explored_threshold (0.5): m is kept. Cells
    beyond the local map warp to (0, 0) and the mapper reports (0, 0) outside its region
    (`projection.anticipation_region`), so a cell the local map does not cover is untouched;
  * else, if m = (0, 0) (never written): m := p;
  * else: m := beta * m + (1 - beta) * p, both channels.
Evidence is either channel: a projected cell is (1, 1) or (0, 1) (obstacle points are
explored points), and a cell the mapper calls outside the apartment is (1, 0) ("not free, not
explored", `anticipation_target`). So later views lower the explored belief of a cell that
earlier views wrongly called explored (OccAnt's rule writes only where p_explored > 0.5, so
explored never falls below 0.5 there), and lower or raise its obstacle belief: a cell seen
free once and then occupied becomes occupied after 7 views (1 - 0.9^7 > 0.5).
Integer storages round the blend to their levels, and where the rounded blend does not move
although the new value's level is >= 2 levels away (>= 1 for channels of 1 bit), move the
stored level one step towards it. Plain rounding of a 0.1 step would freeze a 4-bit cell
up to 2.5 levels away from what every later view says (a cell seen free, then at 0.6
occupied ever after, would stay at 4/15 for ever); stepping on every 1-level difference
instead makes soft, noisy views (a mapper's 0.4 .. 0.6) random-walk the stored value across
0.5 (a simulated 4-bit cell under Gaussian views near 0.5 disagrees with the float average
at 9.9 % of steps with a 1-level trigger, 8.2 % with plain rounding, 6.6 % with 2 levels).
Only a W x W window around the agent, large enough to hold the rotated local map
(`window_size`), is read and written (`lax.dynamic_slice` / `dynamic_update_slice`); the
rest of the map is untouched. A non-finite pose writes nothing (rule, not NaN).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxplore import geometry
from jaxplore.mapping.projection import (CameraConfig, LocalMapConfig,
                                         anticipation_region_from_projection,
                                         local_cell_centres, project_depth)

Storage = Literal["uint8", "bfloat16", "float32", "obst2_expl6", "obst4_expl4", "obst3_expl1",
                  "expl1"]
# Packed storages: (obstacle bits, explored bits) per cell (module docstring).
PACKED_LAYOUTS: dict[str, tuple[int, int]] = {
    "obst2_expl6": (2, 6), "obst4_expl4": (4, 4), "obst3_expl1": (3, 1), "expl1": (0, 1)}
_STORAGES = ("uint8", "bfloat16", "float32") + tuple(PACKED_LAYOUTS)

# The scene contract's occupancy codes (jaxplore.scenes.types); repeated here so that mapping
# does not import the scene package.
OCC_OUTSIDE, OCC_FREE, OCC_OBSTACLE = 0, 1, 2

# The paper's global map sizes per scene family (Gibson-like small, MP3D-like large).
MAP_SIZE: dict[str, int] = {"small": 961, "large": 2001}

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
  explored_threshold: float = 0.5    # evidence (max of p's channels) above which a cell is written
  storage: Storage = "uint8"

  def __post_init__(self):
    if self.size % 2 != 1:
      raise ValueError(f"GlobalMapConfig.size must be odd (omega_0 is the centre cell); "
                       f"got {self.size}")
    if self.storage not in _STORAGES:
      raise ValueError(f"GlobalMapConfig.storage must be one of {_STORAGES}; got "
                       f"{self.storage!r}")
    if not 0.0 <= self.momentum < 1.0:
      raise ValueError(f"GlobalMapConfig.momentum must be in [0, 1); got {self.momentum}")

  @property
  def centre(self) -> int:
    return self.size // 2

  @property
  def dtype(self):
    """dtype of the stored array (of PackedMap.data for packed storages)."""
    return {"bfloat16": jnp.bfloat16, "float32": jnp.float32}.get(self.storage, jnp.uint8)

  @property
  def half_extent(self) -> float:
    """Metres from the map centre (omega_0) to the map's edge along x or y."""
    return (self.centre + 0.5) * self.cell_size


def global_map_config(family: str, **overrides) -> GlobalMapConfig:
  """The global map of a scene family: M = MAP_SIZE[family] (961 small, 2001 large).

  Args:
    family: 'small' or 'large'.
    **overrides: other GlobalMapConfig fields (storage, momentum, ...; size too, to
      override the family's).

  Raises:
    ValueError: an unknown family (names the valid ones) or an invalid field.
  """
  if family not in MAP_SIZE:
    raise ValueError(f"unknown scene family {family!r} for the global map size; choose one "
                     f"of {sorted(MAP_SIZE)}")
  return GlobalMapConfig(**{"size": MAP_SIZE[family], **overrides})


# ------------------------------------------------------------------------------------------
# Storage.


@struct.dataclass
class PackedMap:
  """A global map in a packed storage (module docstring).

  Attributes:
    data: [..., M, ceil(M / k)] uint8 packed cells (k cells per byte).
    storage: the packed storage's name (static).
    size: M (static).
  """
  data: jax.Array
  storage: str = struct.field(pytree_node=False)
  size: int = struct.field(pytree_node=False)


@struct.dataclass
class BitMap:
  """A single-channel 1-bit map (visited trail, collision map): [..., M, ceil(M / 8)] uint8.

  Cell (i, j) is bit j % 8 (LSB first) of byte data[..., i, j // 8].
  """
  data: jax.Array
  size: int = struct.field(pytree_node=False)


StoredMap = Any   # jax.Array [M, M, 2] (plain storages) or PackedMap


def _layout(storage: str) -> tuple[int, int, int]:
  """(obstacle bits, explored bits, cells per byte) of a packed storage."""
  ob, eb = PACKED_LAYOUTS[storage]
  return ob, eb, 8 // (ob + eb)


def _levels(storage: str) -> np.ndarray | None:
  """[2] float32 top level per channel of an integer storage (0: channel absent); None for
  float storages."""
  if storage == "uint8":
    return np.array([255.0, 255.0], np.float32)
  if storage in PACKED_LAYOUTS:
    ob, eb = PACKED_LAYOUTS[storage]
    return np.array([2 ** ob - 1, 2 ** eb - 1], np.float32)
  return None


def _pack_codes(codes: jax.Array, bits: int) -> jax.Array:
  """[..., C] uint8 codes of `bits` bits -> [..., ceil(C / k)] uint8, k = 8 // bits cells a byte."""
  k = 8 // bits
  if k == 1:
    return codes.astype(jnp.uint8)
  c = codes.shape[-1]
  pad = (-c) % k
  codes = jnp.pad(codes.astype(jnp.uint32), [(0, 0)] * (codes.ndim - 1) + [(0, pad)])
  codes = codes.reshape(codes.shape[:-1] + ((c + pad) // k, k))
  shifts = jnp.arange(k, dtype=jnp.uint32) * bits
  # Fields do not overlap, so the sum is the bitwise or.
  return jnp.sum(codes << shifts, axis=-1).astype(jnp.uint8)


def _unpack_codes(data: jax.Array, bits: int) -> jax.Array:
  """Inverse of `_pack_codes`: [..., B] uint8 -> [..., B * k] uint8 codes (padding included)."""
  k = 8 // bits
  if k == 1:
    return data
  shifts = jnp.arange(k, dtype=jnp.uint8) * bits
  codes = (data[..., None] >> shifts) & jnp.uint8(2 ** bits - 1)
  return codes.reshape(data.shape[:-1] + (data.shape[-1] * k,))


def _codes_to_probs(codes: jax.Array, storage: str) -> jax.Array:
  ob, eb, _ = _layout(storage)
  n_o, n_e = 2 ** ob - 1, 2 ** eb - 1
  obst = (codes >> eb).astype(jnp.float32) / max(n_o, 1)
  expl = (codes & jnp.uint8(n_e)).astype(jnp.float32) / n_e
  return jnp.stack([obst, expl], axis=-1)


def _probs_to_codes(p: jax.Array, storage: str) -> jax.Array:
  ob, eb, _ = _layout(storage)
  q = jnp.round(p * jnp.asarray(_levels(storage))).astype(jnp.uint8)
  return (q[..., 0] << eb) | q[..., 1]


def _clean(p: jax.Array) -> jax.Array:
  return jnp.clip(jnp.nan_to_num(p.astype(jnp.float32), nan=0.0), 0.0, 1.0)


def map_shape(cfg: GlobalMapConfig) -> tuple[int, ...]:
  """Shape of one env's stored array ([M, M, 2], or PackedMap.data's [M, ceil(M / k)])."""
  if cfg.storage in PACKED_LAYOUTS:
    return (cfg.size, -(-cfg.size // _layout(cfg.storage)[2]))
  return (cfg.size, cfg.size, 2)


def init_global_map(cfg: GlobalMapConfig = GlobalMapConfig()) -> StoredMap:
  """An empty global map in cfg.storage (unknown everywhere: every cell decodes to (0, 0))."""
  data = jnp.zeros(map_shape(cfg), cfg.dtype)
  if cfg.storage in PACKED_LAYOUTS:
    return PackedMap(data=data, storage=cfg.storage, size=cfg.size)
  return data


def encode_map(p: jax.Array, storage: Storage) -> StoredMap:
  """Probabilities [..., R, C, 2] (float, clipped to [0, 1]; NaN -> 0) -> stored map.

  Plain storages keep the shape; packed storages return a PackedMap of C columns (R = C
  for a global map).
  """
  p = _clean(p)
  if storage == "uint8":
    return jnp.round(p * 255.0).astype(jnp.uint8)
  if storage in PACKED_LAYOUTS:
    if p.ndim < 3 or p.shape[-1] != 2:
      raise ValueError(f"encode_map to {storage!r} needs [..., R, C, 2] probabilities; got "
                       f"shape {p.shape}")
    ob, eb, _ = _layout(storage)
    data = _pack_codes(_probs_to_codes(p, storage), ob + eb)
    return PackedMap(data=data, storage=storage, size=p.shape[-2])
  if storage not in ("bfloat16", "float32"):
    raise ValueError(f"unknown storage {storage!r}; choose one of {_STORAGES}")
  return p.astype(jnp.bfloat16 if storage == "bfloat16" else jnp.float32)


def decode_map(m: StoredMap) -> jax.Array:
  """Stored map (any storage) -> float32 probabilities in [0, 1].

  Plain arrays keep their shape (uint8 is p * 255; one channel of them decodes too); a
  PackedMap decodes to [..., M, M, 2].
  """
  if isinstance(m, PackedMap):
    ob, eb, _ = _layout(m.storage)
    codes = _unpack_codes(m.data, ob + eb)[..., :m.size]
    return _codes_to_probs(codes, m.storage)
  if isinstance(m, BitMap):
    raise TypeError("decode_map got a BitMap (one channel, 1 bit): use bitmap_decode")
  if m.dtype == jnp.uint8:
    return m.astype(jnp.float32) / 255.0
  return m.astype(jnp.float32)


def global_map_bytes(cfg: GlobalMapConfig = GlobalMapConfig()) -> int:
  """Bytes one env's global map occupies: 1.85 MB for 961² uint8, 0.92 MB for obst4_expl4."""
  return int(np.prod(map_shape(cfg))) * int(np.dtype(cfg.dtype).itemsize)


def _window_columns(start_col: jax.Array, w: int, size: int, k: int
                    ) -> tuple[jax.Array, int, jax.Array]:
  """Byte span holding columns [start_col, start_col + w) of a k-cells-a-byte map.

  Returns (first byte, number of bytes nb (static), column offset of start_col in the
  unpacked span). The span has a fixed size, so the slice is static-shaped; it is moved
  left at the map's right edge (start_col + w <= size is the caller's guarantee).
  """
  row_bytes = -(-size // k)
  nb = min(-(-w // k) + 1, row_bytes)
  byte0 = jnp.minimum(start_col // k, row_bytes - nb)
  return byte0, nb, start_col - byte0 * k


def read_window(stored: StoredMap, start: jax.Array, w: int) -> jax.Array:
  """Float32 [w, w, 2] probabilities of the stored map's cells [start, start + w) (one env).

  start: [2] int32 (row, col), with start + w <= M (as `window_start` gives).
  """
  if isinstance(stored, PackedMap):
    ob, eb, k = _layout(stored.storage)
    byte0, nb, off = _window_columns(start[1], w, stored.size, k)
    raw = jax.lax.dynamic_slice(stored.data, (start[0], byte0), (w, nb))
    codes = jax.lax.dynamic_slice_in_dim(_unpack_codes(raw, ob + eb), off, w, axis=1)
    return _codes_to_probs(codes, stored.storage)
  return decode_map(jax.lax.dynamic_slice(stored, (start[0], start[1], 0), (w, w, 2)))


def write_window(stored: StoredMap, start: jax.Array, values: jax.Array,
                 storage: Storage) -> StoredMap:
  """Writes float probabilities [w, w, 2] (on the storage's levels) at cells [start, start + w)."""
  w = values.shape[0]
  if isinstance(stored, PackedMap):
    ob, eb, k = _layout(stored.storage)
    byte0, nb, off = _window_columns(start[1], w, stored.size, k)
    raw = jax.lax.dynamic_slice(stored.data, (start[0], byte0), (w, nb))
    codes = _unpack_codes(raw, ob + eb)
    codes = jax.lax.dynamic_update_slice_in_dim(
        codes, _probs_to_codes(_clean(values), stored.storage), off, axis=1)
    data = jax.lax.dynamic_update_slice(stored.data, _pack_codes(codes, ob + eb),
                                        (start[0], byte0))
    return PackedMap(data=data, storage=stored.storage, size=stored.size)
  return jax.lax.dynamic_update_slice(stored, encode_map(values, storage),
                                      (start[0], start[1], 0))


# 1-bit single-channel maps.


def bitmap_init(size: int) -> BitMap:
  """An all-False M x M bit map: uint8 [M, ceil(M / 8)]."""
  return BitMap(data=jnp.zeros((size, -(-size // 8)), jnp.uint8), size=size)


def bitmap_encode(b: jax.Array) -> BitMap:
  """bool [..., R, C] -> BitMap of C columns."""
  return BitMap(data=_pack_codes(b.astype(jnp.uint8), 1), size=b.shape[-1])


def bitmap_decode(bm: BitMap) -> jax.Array:
  """BitMap -> bool [..., M, M]."""
  return _unpack_codes(bm.data, 1)[..., :bm.size].astype(bool)


def bitmap_set(bm: BitMap, row: jax.Array, col: jax.Array, value: bool | jax.Array = True
               ) -> BitMap:
  """Sets cell (row, col) (int32 scalars) to `value`; a cell off the map changes nothing."""
  inside = (row >= 0) & (row < bm.size) & (col >= 0) & (col < bm.size)
  r = jnp.clip(row, 0, bm.size - 1)
  c = jnp.clip(col, 0, bm.size - 1)
  byte = bm.data[r, c // 8]
  bit = jnp.left_shift(jnp.uint8(1), (c % 8).astype(jnp.uint8))
  new = jnp.where(jnp.asarray(value), byte | bit, byte & ~bit)
  return BitMap(data=bm.data.at[r, c // 8].set(jnp.where(inside, new, byte)), size=bm.size)


def bitmap_read_window(bm: BitMap, start: jax.Array, w: int) -> jax.Array:
  """bool [w, w] of cells [start, start + w), start + w <= M (one env)."""
  byte0, nb, off = _window_columns(start[1], w, bm.size, 8)
  raw = jax.lax.dynamic_slice(bm.data, (start[0], byte0), (w, nb))
  return jax.lax.dynamic_slice_in_dim(_unpack_codes(raw, 1), off, w, axis=1).astype(bool)


def bitmap_write_window(bm: BitMap, start: jax.Array, values: jax.Array) -> BitMap:
  """Writes bool [w, w] at cells [start, start + w) (e.g. read, or with a stamp, write)."""
  w = values.shape[0]
  byte0, nb, off = _window_columns(start[1], w, bm.size, 8)
  raw = jax.lax.dynamic_slice(bm.data, (start[0], byte0), (w, nb))
  bits = jax.lax.dynamic_update_slice_in_dim(_unpack_codes(raw, 1),
                                             values.astype(jnp.uint8), off, axis=1)
  data = jax.lax.dynamic_update_slice(bm.data, _pack_codes(bits, 1), (start[0], byte0))
  return BitMap(data=data, size=bm.size)


def pytree_bytes(tree: Any) -> int:
  """Bytes of every array leaf of a pytree (arrays or jax.ShapeDtypeStruct, e.g. from
  `jax.eval_shape`); static fields (PackedMap.storage, .size) count nothing."""
  return int(sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize
                 for x in jax.tree.leaves(tree)))


def map_state_bytes(size: int, *, global_storage: Storage = "obst4_expl4",
                    pose_storage: Storage | None = "obst3_expl1",
                    oracle_storage: Storage | None = "expl1",
                    bitmaps: tuple[str, ...] = ("visited", "collision")) -> dict[str, int]:
  """Per-env bytes of the navigator's maps at M = size, and their total.

  Args:
    size: M.
    global_storage: the predicted 2-channel global map's storage.
    pose_storage: the pose estimator's map of depth projections (None: not carried, as with
      pose_input="local").
    oracle_storage: the oracle map of the area seen (None: not carried).
    bitmaps: names of the 1-bit maps carried (visited trail, collision map, ...).

  Returns:
    {'global', 'pose', 'oracle', <each bitmap name>, 'total'} in bytes. With the defaults:
    923,521 + 462,241 + 3 x 116,281 = 1,734,605 bytes at M = 961 (uint8 global, pose and
    oracle maps: 5,541,126); 4,004,001 + 2,003,001 + 3 x 502,251 = 7,513,755 bytes at
    M = 2001 (uint8: 24,024,006).
  """
  out = {"global": global_map_bytes(GlobalMapConfig(size=size, storage=global_storage))}
  for name, storage in (("pose", pose_storage), ("oracle", oracle_storage)):
    out[name] = 0 if storage is None else global_map_bytes(
        GlobalMapConfig(size=size, storage=storage))
  for name in bitmaps:
    out[name] = size * (-(-size // 8))
  out["total"] = sum(out.values())
  return out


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


def global_to_local(global_map: StoredMap, pose: jax.Array, local_cfg: LocalMapConfig,
                    global_cfg: GlobalMapConfig) -> jax.Array:
  """The global map seen from `pose`: an egocentric [L, L, 2] map (inverse of the warp above).

  Every local cell centre is moved into the map frame with `pose` and the stored map is
  sampled there bilinearly, reading only the W x W window around the agent (zero outside
  it and outside the map). It is the pose estimator's reference with pose_reference =
  "global" (`navigator_maps`): l_{t-1} fused with everything registered before it.

  Args:
    global_map: stored global map (any storage).
    pose: [3] float32 pose (x m, y m, yaw rad) in the global-map frame.
    local_cfg, global_cfg: geometries (same cell_size expected).

  Returns:
    [L, L, 2] float32 probabilities (obstacle, explored).
  """
  w = window_size(local_cfg)
  start = window_start(pose, local_cfg, global_cfg)
  window = read_window(global_map, start, w)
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


def _fuse(stored: jax.Array, new: jax.Array, cfg: GlobalMapConfig
          ) -> tuple[jax.Array, jax.Array]:
  """(fused [..., 2], blended [..., 1] bool: cells the moving average changed)."""
  write = jnp.max(new, axis=-1, keepdims=True) > cfg.explored_threshold
  unfilled = jnp.all(stored == 0.0, axis=-1, keepdims=True)
  blended = cfg.momentum * stored + (1.0 - cfg.momentum) * new
  return jnp.where(write, jnp.where(unfilled, new, blended), stored), write & ~unfilled


def fuse(stored: jax.Array, new: jax.Array, cfg: GlobalMapConfig) -> jax.Array:
  """Moving-average fusion (module docstring) of float maps [..., 2] -> [..., 2]."""
  return _fuse(stored, new, cfg)[0]


def fuse_stored(stored: jax.Array, new: jax.Array, cfg: GlobalMapConfig) -> jax.Array:
  """`fuse` on the storage's levels: float [..., 2] values that encode exactly.

  stored: [..., 2] decoded stored values (on the levels); new: [..., 2] float local map.
  For integer storages the blend is rounded to the levels and, where a blended level did
  not move although the new value's level is 2 or more levels away (1 for 1-bit
  channels), moved one level towards it (module docstring); float storages get `fuse`
  unchanged.
  """
  fused, blended = _fuse(stored, new, cfg)
  levels = _levels(cfg.storage)
  if levels is None:
    return fused
  n = jnp.asarray(levels)
  trigger = jnp.asarray(np.where(levels >= 3, 2.0, 1.0).astype(np.float32))
  q_old = jnp.round(stored * n)
  q_new = jnp.round(fused * n)
  q_new_target = jnp.round(_clean(new) * n)
  stuck = blended & (q_new == q_old) & (jnp.abs(q_new_target - q_old) >= trigger)
  q = jnp.where(stuck, q_old + jnp.sign(q_new_target - q_old), q_new)
  return q / jnp.maximum(n, 1.0)


def _check_storage(global_map: StoredMap, cfg: GlobalMapConfig) -> None:
  """Trace-time check that a stored map is of cfg's storage and size (fusion rounds to the
  storage's levels, so a map of another storage would be re-quantised every step)."""
  if isinstance(global_map, PackedMap):
    got, size = global_map.storage, global_map.size
  else:
    dtype = jnp.dtype(global_map.dtype)
    got = {jnp.dtype(jnp.uint8): "uint8", jnp.dtype(jnp.bfloat16): "bfloat16",
           jnp.dtype(jnp.float32): "float32"}.get(dtype, str(dtype))
    size = global_map.shape[-2]
  if got != cfg.storage or size != cfg.size:
    raise ValueError(f"global map of storage {got!r} and size {size} does not match "
                     f"GlobalMapConfig(storage={cfg.storage!r}, size={cfg.size}): build it "
                     "with init_global_map of the same config")


def register_local_map(global_map: StoredMap, local: jax.Array, pose: jax.Array,
                       local_cfg: LocalMapConfig = LocalMapConfig(),
                       global_cfg: GlobalMapConfig = GlobalMapConfig()) -> StoredMap:
  """Fuses a local map, seen from `pose`, into the global map (one agent).

  Args:
    global_map: stored global map of global_cfg.storage ([M, M, 2] array or PackedMap).
    local: [L, L, 2] float local map probabilities (obstacle, explored), e.g. the mapper's
      sigmoid output or `project_depth`; (0, 0) = no information (never written).
    pose: [3] float32 estimated pose in the global-map frame (metres, radians).

  Returns:
    The updated stored map; cells outside the W x W window are bit-identical.
  """
  _check_storage(global_map, global_cfg)
  ok = jnp.all(jnp.isfinite(pose))
  pose = jnp.where(ok, pose, 0.0)
  window, start = local_to_global_window(local, pose, local_cfg, global_cfg)
  window = window * ok  # (0, 0) writes nothing
  w = window.shape[0]
  old = read_window(global_map, start, w)
  return write_window(global_map, start, fuse_stored(old, window, global_cfg),
                      global_cfg.storage)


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


def _crop_codes(occupancy: jax.Array, pose_world: jax.Array, cfg: LocalMapConfig,
                gt_cell_size: float) -> jax.Array:
  """[L, L] uint8 GT codes at the local cell centres seen from the true pose (nearest)."""
  fwd, lft = local_cell_centres(cfg)
  world = pose_world[:2] + geometry.rotate(jnp.stack([fwd, lft], axis=-1), pose_world[2])
  return _lookup_occupancy(occupancy, world[..., 0], world[..., 1], gt_cell_size)


def crop_gt_local_map(occupancy: jax.Array, pose_world: jax.Array,
                      cfg: LocalMapConfig = LocalMapConfig(),
                      gt_cell_size: float = 0.05) -> tuple[jax.Array, jax.Array]:
  """The true occupancy over the whole local window, egocentric (for checks and metrics).

  Not the mapper's training target any more (that is `anticipation_target`): over the whole
  window, behind walls and behind the agent, it taught the mapper to call the space outside
  the apartment explored (jaxplore issue 16).

  Each local cell centre is moved to the world with the TRUE pose and looks up the GT cell
  containing it (nearest, so labels are never blended). Cells off the GT grid are outside.

  Args:
    occupancy: [G, G] uint8 scene grid (0 outside, 1 free, 2 obstacle); cell [i, j] covers
      world x in [j, j+1) * gt_cell_size, y in [i, i+1) * gt_cell_size.
    pose_world: [3] float32 true agent pose (x m, y m, yaw rad) in the world.
    cfg: local map geometry.

  Returns:
    gt_local: [L, L, 2] float32 in {0, 1}: channel 0 = obstacle (code 2), channel 1 =
      inside the apartment (code 1 or 2).
    gt_mask: [L, L] float32 in {0, 1}: inside the apartment.
  """
  occ = _crop_codes(occupancy, pose_world, cfg, gt_cell_size)
  inside = (occ != OCC_OUTSIDE).astype(jnp.float32)
  obstacle = (occ == OCC_OBSTACLE).astype(jnp.float32)
  return jnp.stack([obstacle, inside], axis=-1), inside


def anticipation_target(occupancy: jax.Array, pose_world: jax.Array, depth: jax.Array,
                        camera: CameraConfig = CameraConfig(),
                        local_cfg: LocalMapConfig = LocalMapConfig(),
                        gt_cell_size: float = 0.05) -> tuple[jax.Array, jax.Array]:
  """The mapper's training target (Occupancy Anticipation's), and where it is defined.

  mask = the anticipation region R of the depth at t (`projection.anticipation_region`):
  the camera's floor FOV wedge up to local_cfg.reach metres ahead, walls ignored, plus the
  depth projection's explored cells, dilated by local_cfg.target_dilation cells, not behind
  the agent. Inside R, from the true occupancy at the TRUE pose (nearest GT cell at each
  local cell centre, as `crop_gt_local_map`):
    GT obstacle (code 2):           target (obstacle 1, explored 1);
    GT free (code 1):               target (obstacle 0, explored 1);
    outside the apartment (code 0, or off the GT grid):
                                    target (obstacle 1, explored 0) - "not free, not
                                    explored": the mapper learns that the apartment ends
                                    at its walls, and what it calls beyond them never
                                    becomes free space in the global map.
  Outside R the target is (0, 0) and the mask 0: the loss ignores those cells
  (`mapper.mapper_loss`) and the mapper reports (0, 0), "no information", there.

  Args:
    occupancy: [G, G] uint8 scene grid (as `crop_gt_local_map`).
    pose_world: [3] float32 true pose (x m, y m, yaw rad) in the world.
    depth: [H, W] float32 z-depth at t, metres (0 = no return), the frame the mapper sees.
    camera, local_cfg: the camera and the local map geometry.

  Returns:
    target: [L, L, 2] float32 in {0, 1} (obstacle, explored).
    mask: [L, L] float32 in {0, 1}: R.
  """
  occ = _crop_codes(occupancy, pose_world, local_cfg, gt_cell_size)
  region = anticipation_region_from_projection(
      project_depth(depth, camera, local_cfg)[..., 1], camera, local_cfg)
  inside = occ != OCC_OUTSIDE
  target = jnp.stack([(occ == OCC_OBSTACLE) | ~inside, inside], axis=-1)
  target = (target & region[..., None]).astype(jnp.float32)
  return target, region.astype(jnp.float32)


def target_codes(target: jax.Array, mask: jax.Array) -> jax.Array:
  """GT occupancy codes [..., L, L] uint8 of a target: 2 obstacle, 1 free, 0 elsewhere.

  Cells outside the mask and cells the target calls outside the apartment are 0, so
  `metrics.map_quality(local, target_codes(target, mask))` scores a local map on the
  apartment cells of R and counts its free / occupied cells beyond the walls in R as
  outside area (use `valid=mask` to score only inside R).
  """
  inside = (mask > 0.5) & (target[..., 1] > 0.5)
  return jnp.where(inside, jnp.where(target[..., 0] > 0.5, OCC_OBSTACLE, OCC_FREE),
                   OCC_OUTSIDE).astype(jnp.uint8)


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


def footprint_reach(occupancy: np.ndarray, start_poses: np.ndarray,
                    gt_cell_size: float = 0.05) -> np.ndarray:
  """How far each start pose's global map must reach to hold the whole apartment (host).

  For each start pose, the largest |x| or |y|, in that pose's map frame, over the corners
  of every apartment cell (code != 0): the apartment fits a map of M cells from that start
  iff this is <= `GlobalMapConfig.half_extent`. Exact where each grid row's apartment cells
  are contiguous (a row's span [first, last] is used), an upper bound otherwise.

  Args:
    occupancy: [G, G] uint8 scene grid.
    start_poses: [S, 3] float32 world start poses (x m, y m, yaw rad).

  Returns:
    [S] float64 metres.
  """
  inside = np.asarray(occupancy) != OCC_OUTSIDE
  rows = np.flatnonzero(inside.any(axis=1))
  if rows.size == 0:
    return np.zeros(len(start_poses))
  first = inside[rows].argmax(axis=1)
  last = inside.shape[1] - 1 - inside[rows, ::-1].argmax(axis=1)
  x = np.stack([first, last + 1, first, last + 1], axis=1) * gt_cell_size     # [R, 4]
  y = np.stack([rows, rows, rows + 1, rows + 1], axis=1) * gt_cell_size
  poses = np.asarray(start_poses, np.float64)
  dx = x.reshape(1, -1) - poses[:, :1]
  dy = y.reshape(1, -1) - poses[:, 1:2]
  c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
  # The map frame's axes are the start heading (x) and its left (y).
  mx, my = c * dx + s * dy, -s * dx + c * dy
  return np.maximum(np.abs(mx), np.abs(my)).max(axis=1)
