"""Anticipation reward: the correctly mapped area gained this step (Table 1's "Anticipation").

    r_t = Acc(m_t, m*) - Acc(m_{t-1}, m*)    (m²)

Acc is `mapping.metrics.map_quality(...)["acc_m2"]` (OccAnt's definition): with the
predicted map m ([M, M, 2]: obstacle, explored) and the GT m* (the scene's occupancy
resampled into the episode's map frame), over the cells inside the apartment,
    Acc = (|known & p_obs <= .5 & gt free| + |known & p_obs > .5 & gt obstacle|) * cell²,
known = p_explored > .5. Anticipated cells (the mapper's predictions beyond what the depth
saw) count as soon as they are right, which is the point of the reward.

Incremental form. Registration changes only the W x W window at `window_start`
(`registration.register_local_map`), so Acc_t - Acc_{t-1} equals the same difference over
that window, and a step costs O(W²) (W = 147 for L = 101) instead of O(M²) (M = 961 or
2001): the window of m_{t-1} and m_t is read (`registration.read_window`: any storage,
plain [M, M, 2] or packed), the GT is resampled on the window only
(`gt_window`, the window of `registration.gt_occupancy_to_global` cell for cell), and the
reward is (correct cells after - correct cells before) * cell². It equals the full-map Acc
difference whenever the map changed only inside the window, which registration guarantees.

Paper vs the authors' code, and the choice: the paper's Acc is the sum over cells and both
channels of 1[m_ij = m*_ij]; OccAnt's code (which the paper's tables report) counts the
correct free and occupied cells among the explored ones, masked to the GT layout, in cells,
scaled by 1e-4. We use the code's definition, in m² (cell² = 0.0025 m² per cell), as our
Acc metric does, so the reward sums to Table 1's Acc column. The GT comes from the scene
grid, not from a mesh (no Habitat).
State: Acc gained since reset (one float32), kept only for the metrics. State bytes: 4.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore import geometry
from jaxplore.mapping import metrics, registration
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.rewards import base
from jaxplore.scenes import types

NAME = "anticipation"
NEEDS = ("occupancy", "map_prev", "map", "window_start", "start_pose_world")


@dataclasses.dataclass(frozen=True)
class AnticipationConfig:
  """Global map geometry and the registration window W (cells) that bounds each change."""
  global_map: registration.GlobalMapConfig = registration.GlobalMapConfig()
  window: int = registration.window_size(LocalMapConfig())
  gt_cell_size: float = types.CELL_SIZE

  def __post_init__(self):
    if not 1 <= self.window <= self.global_map.size:
      raise ValueError(f"AnticipationConfig.window={self.window} must be in [1, "
                       f"global_map.size={self.global_map.size}] cells")
    if not self.gt_cell_size > 0:
      raise ValueError(f"AnticipationConfig.gt_cell_size must be > 0; got {self.gt_cell_size}")


@struct.dataclass
class AnticipationState:
  """acc_gain_m2: [] float32 sum of this episode's rewards (Acc_t - Acc_at_reset)."""
  acc_gain_m2: jax.Array


def gt_window(occupancy: jax.Array, start_pose_world: jax.Array, start: jax.Array, size: int,
              cfg: registration.GlobalMapConfig = registration.GlobalMapConfig(),
              gt_cell_size: float = types.CELL_SIZE) -> jax.Array:
  """The GT occupancy on one window of the global map (a window of gt_occupancy_to_global).

  Args:
    occupancy: [G, G] uint8 scene grid (0 outside, 1 free, 2 obstacle).
    start_pose_world: [3] float32 the episode's true start pose (map frame origin, x axis).
    start: [2] int32 (row, col) of the window's first cell in the global map; clipped into
      the map as `lax.dynamic_slice` clips, so window and slice always agree.
    size: W, cells (static).
    cfg: global map geometry. gt_cell_size: metres per scene-grid cell.

  Returns:
    [W, W] uint8 codes, equal to
    `gt_occupancy_to_global(occupancy, start_pose_world, cfg)[r:r + W, c:c + W]`.
  """
  start = jnp.clip(jnp.asarray(start, jnp.int32), 0, cfg.size - size)
  idx = jnp.arange(size, dtype=jnp.int32)
  # Same float ops as gt_occupancy_to_global ((index - centre) as float32, times the cell),
  # so the lookups, hence the codes, are identical cell for cell.
  rows = (start[0] + idx - cfg.centre).astype(jnp.float32) * cfg.cell_size
  cols = (start[1] + idx - cfg.centre).astype(jnp.float32) * cfg.cell_size
  y, x = jnp.meshgrid(rows, cols, indexing="ij")
  world = start_pose_world[:2] + geometry.rotate(jnp.stack([x, y], axis=-1),
                                                 start_pose_world[2])
  return registration._lookup_occupancy(occupancy, world[..., 0], world[..., 1], gt_cell_size)


def correct_cells(pred: jax.Array, gt: jax.Array) -> jax.Array:
  """[] float32 correctly mapped cells (map_quality's Acc in cells) of [W, W, 2] vs [W, W]."""
  return metrics.map_quality(pred, gt, cell_size=1.0)["acc_m2"]


def _map_shape(m) -> tuple[int, ...]:
  if isinstance(m, registration.PackedMap):
    return (m.size, m.size, 2)
  return tuple(jnp.shape(m))


def make(config: AnticipationConfig | None = None) -> base.Reward:
  """The anticipation reward (module docstring) as a `base.Reward`."""
  cfg = base.config_from(AnticipationConfig, config, NAME)
  g = cfg.global_map
  w = cfg.window
  area = g.cell_size ** 2

  def init(params, key, first: base.Transition) -> AnticipationState:
    del params, key, first
    return AnticipationState(acc_gain_m2=jnp.float32(0.0))

  def reset(params, state, first):
    del state
    return init(params, None, first)

  def step(params, state: AnticipationState, tr: base.Transition):
    del params
    base.require(tr, NEEDS, NAME)
    for name in ("map_prev", "map"):
      got = _map_shape(getattr(tr, name))
      if got != (g.size, g.size, 2):
        raise ValueError(f"anticipation: transition.{name} must be a stored global map of "
                         f"{g.size} x {g.size} cells, 2 channels; got {got}")
    start = jnp.clip(jnp.asarray(tr.window_start, jnp.int32), 0, g.size - w)
    gt = gt_window(tr.occupancy, tr.start_pose_world, start, w, g, cfg.gt_cell_size)
    before = registration.read_window(tr.map_prev, start, w)
    after = registration.read_window(tr.map, start, w)
    gained = correct_cells(after, gt) - correct_cells(before, gt)  # exact integers
    reward = gained * area
    state = AnticipationState(acc_gain_m2=state.acc_gain_m2 + reward)
    return reward, state, {NAME: reward, f"{NAME}/acc_gain_m2": state.acc_gain_m2}

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=base.no_learner,
                     init=init, reset=reset, step=step, update=None)
