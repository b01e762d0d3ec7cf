"""Geometric projection of a depth image into an egocentric local map (no parameters).

Local-map convention (used by every module in `jaxplore.mapping`):
  * A local map is float32 [L, L, 2] with L odd (101 by default), cells of `cell_size`
    metres (5 cm); channel 0 is the obstacle probability, channel 1 the explored probability.
  * The agent stands at the CENTRE of cell (a, a), a = L // 2 (cell (50, 50) for L = 101);
    centring (rather than OccAnt's bottom-centre) lets the mapper anticipate behind and beside
    the agent and makes rotation about the agent a permutation of cells for multiples of 90°.
  * Image-like axes, agent looking "up": row 0 is the farthest ahead, rows grow backwards;
    column 0 is the farthest left, columns grow to the agent's right. Cell (r, c) covers the
    agent-frame square forward in [(a - r - 0.5), (a - r + 0.5)) * cell_size and left in
    [(a - c - 0.5), (a - c + 0.5)) * cell_size; its centre is
    forward = (a - r) * cell_size, left = (a - c) * cell_size.

Camera (`jaxplore.sim.camera.CameraConfig`): pinhole at `height` metres above the floor on the
agent's origin, pitch 0, optical axis along the heading; fx = fy = (W/2)/tan(hfov/2), cx = W/2,
cy = H/2; depth is z-depth in metres with 0 meaning "no return". The point seen by pixel
(r, c) with depth d is, in the agent frame (forward, left, up):
  x_n = (c + 0.5 - cx)/fx,  y_n = (r + 0.5 - cy)/fy,
  forward = d,  left = -x_n * d,  up = height - y_n * d.

Labels (OccAnt's geometric ego map, Ramakrishnan et al. 2020, with its height thresholds):
  * a point is *valid* if min_depth <= d <= max_depth (so d = 0 is dropped), it lies inside
    the local map, and its height is <= obstacle_max_height (ceiling points say nothing about
    the floor below them);
  * a cell is *explored* (channel 1 = 1) if >= explored_min_points valid points fall in it;
  * a cell is an *obstacle* (channel 0 = 1) if >= obstacle_min_points valid points with
    height in [obstacle_min_height, obstacle_max_height] fall in it. Points below the band are
    floor: they mark the cell explored but not occupied.
  Rays are not traced: cells between the camera and a hit stay unknown unless a floor point
  lands in them (as in OccAnt); anticipation of the rest is the mapper's job.

Anticipation region R (`anticipation_region`; Occupancy Anticipation's "FOV + depth
projection, dilated" mask, Ramakrishnan et al. 2020, with walls ignored). A cell is in R if
  * its centre lies in the camera's horizontal field of view on the floor, walls ignored:
    0 <= forward <= target_range and |left| <= forward * tan(hfov / 2) (the FOV wedge; the
    default range reaches the local map's forward edge, a * cell_size = 2.5 m for L = 101),
    or it is explored by the depth projection above,
  * after a dilation of that union by `target_dilation` cells (Chebyshev: a square of side
    2 * target_dilation + 1; OccAnt dilates twice with a 5 x 5 kernel, i.e. by 4 cells),
  * and it is not behind the agent: forward >= 0 (rows 0..a).
R depends on the depth image only (no ground truth), so it is known at deployment: the
mapper is trained on R (`registration.anticipation_target`, `mapper.mapper_loss`) and reports
"unknown" outside it (`mapper.Mapper`).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

# The camera contract is the simulator's (one definition for renderer and mapper); its
# fields: height (camera height above the floor, m), width, rows (pixels), hfov_deg,
# min_depth, max_depth (m).
from jaxplore.sim.camera import CameraConfig


@dataclasses.dataclass(frozen=True)
class LocalMapConfig:
  """Egocentric local map geometry and projection thresholds (module docstring)."""
  size: int = 101                    # L, odd
  cell_size: float = 0.05            # metres per cell
  obstacle_min_height: float = 0.2   # metres above the floor (OccAnt HEIGHT_THRESH[0])
  obstacle_max_height: float = 1.5   # metres above the floor (OccAnt HEIGHT_THRESH[1])
  obstacle_min_points: int = 1       # points in the band needed to call a cell occupied
  explored_min_points: int = 1       # valid points needed to call a cell explored
  # Anticipation region R (module docstring): the FOV wedge's reach, metres ahead (None: the
  # local map's forward edge), and the dilation of wedge + projection, cells.
  target_range: float | None = None
  target_dilation: int = 4

  def __post_init__(self):
    if self.size % 2 != 1 or self.size < 3:
      raise ValueError(f"LocalMapConfig.size must be odd and >= 3 (the agent sits on the "
                       f"centre cell); got {self.size}")
    if not self.cell_size > 0:
      raise ValueError(f"LocalMapConfig.cell_size must be > 0 metres; got {self.cell_size}")
    if self.target_range is not None and not self.target_range > 0:
      raise ValueError(f"LocalMapConfig.target_range must be > 0 metres or None (the "
                       f"window's forward edge); got {self.target_range}")
    if self.target_dilation < 0:
      raise ValueError(f"LocalMapConfig.target_dilation must be >= 0 cells; got "
                       f"{self.target_dilation}")

  @property
  def centre(self) -> int:
    """Row and column index a of the agent's cell."""
    return self.size // 2

  @property
  def reach(self) -> float:
    """The FOV wedge's forward reach, metres: target_range, or the window's forward edge."""
    return self.centre * self.cell_size if self.target_range is None else self.target_range


def local_cell_centres(cfg: LocalMapConfig) -> tuple[np.ndarray, np.ndarray]:
  """Agent-frame centres of the local cells: (forward [L, L], left [L, L]) float32 metres."""
  idx = np.arange(cfg.size, dtype=np.float32)
  off = (cfg.centre - idx) * np.float32(cfg.cell_size)
  forward = np.broadcast_to(off[:, None], (cfg.size, cfg.size))
  left = np.broadcast_to(off[None, :], (cfg.size, cfg.size))
  return forward.astype(np.float32), left.astype(np.float32)


def agent_to_cell(forward: jax.Array, left: jax.Array,
                  cfg: LocalMapConfig) -> tuple[jax.Array, jax.Array]:
  """Local (row, col) int32 of agent-frame points (metres), unclipped (may be out of range)."""
  row = cfg.centre - jnp.floor(forward / cfg.cell_size + 0.5).astype(jnp.int32)
  col = cfg.centre - jnp.floor(left / cfg.cell_size + 0.5).astype(jnp.int32)
  return row, col


def depth_to_points(depth: jax.Array, camera: CameraConfig) -> tuple[jax.Array, jax.Array]:
  """Back-projects a z-depth image into the agent frame.

  Args:
    depth: [H, W] float32 z-depth, metres; 0 = no return.
    camera: the camera; H, W must match.

  Returns:
    points: [H, W, 3] float32 (forward, left, up) metres, up measured from the floor.
    valid: [H, W] bool, min_depth <= depth <= max_depth.
  """
  if depth.shape != (camera.rows, camera.width):
    raise ValueError(f"depth has shape {depth.shape} but the camera is "
                     f"{camera.rows}x{camera.width}: pass the matching CameraConfig")
  xn, yn = camera.normalised_coords()   # [W], [H]
  xn, yn = xn[None, :], yn[:, None]
  d = depth.astype(jnp.float32)
  points = jnp.stack([d, -xn * d, camera.height - yn * d], axis=-1)
  valid = (d >= camera.min_depth) & (d <= camera.max_depth)
  return points, valid


def project_points(points: jax.Array, valid: jax.Array, cfg: LocalMapConfig) -> jax.Array:
  """Bins agent-frame points into a local map with the module's labelling rule.

  Args:
    points: [..., 3] float32 (forward, left, up) metres, any leading shape (flattened).
    valid: [...] bool, points to use.
    cfg: local map geometry and thresholds.

  Returns:
    [L, L, 2] float32 in {0, 1}: channel 0 obstacle, channel 1 explored.
  """
  pts = points.reshape(-1, 3)
  ok = valid.reshape(-1)
  row, col = agent_to_cell(pts[:, 0], pts[:, 1], cfg)
  height = pts[:, 2]
  L = cfg.size
  inside = (row >= 0) & (row < L) & (col >= 0) & (col < L)
  usable = ok & inside & (height <= cfg.obstacle_max_height)
  in_band = usable & (height >= cfg.obstacle_min_height)
  # Unusable points go to a spare bin L*L that is sliced away: one scatter-add, no masking
  # of indices inside the scatter (fast on GPU, exact on CPU).
  flat = jnp.where(usable, row * L + col, L * L)
  weights = jnp.stack([in_band, usable], axis=-1).astype(jnp.float32)
  counts = jax.ops.segment_sum(weights, flat, num_segments=L * L + 1)[:-1]
  counts = counts.reshape(L, L, 2)
  obstacle = counts[..., 0] >= cfg.obstacle_min_points
  explored = counts[..., 1] >= cfg.explored_min_points
  return jnp.stack([obstacle, explored], axis=-1).astype(jnp.float32)


def project_depth(depth: jax.Array, camera: CameraConfig = CameraConfig(),
                  cfg: LocalMapConfig = LocalMapConfig()) -> jax.Array:
  """Depth image [H, W] (z-depth metres, 0 = none) -> local map [L, L, 2] float32 in {0, 1}.

  One agent; `jax.vmap(project_depth, in_axes=(0, None, None))` for a batch (the configs
  are static Python objects: close over them or mark them static under jit).
  """
  points, valid = depth_to_points(depth, camera)
  return project_points(points, valid, cfg)


def fov_wedge(camera: CameraConfig, cfg: LocalMapConfig) -> np.ndarray:
  """[L, L] bool: local cells whose centre is in the camera's floor FOV within reach.

  0 <= forward <= cfg.reach and |left| <= forward * tan(hfov / 2); walls are ignored (module
  docstring, "Anticipation region"). A numpy constant: it depends on the configs only.
  """
  forward, left = local_cell_centres(cfg)
  tan_half = math.tan(math.radians(camera.hfov_deg) / 2.0)
  # A hair of slack so that cells centred exactly on the FOV edge (|left| == forward for a
  # 90-degree camera) are inside whatever the float rounding of tan(45 deg).
  eps = 1e-6
  return ((forward >= 0.0) & (forward <= cfg.reach + eps)
          & (np.abs(left) <= forward * tan_half + eps))


def dilate(mask: jax.Array, cells: int) -> jax.Array:
  """Binary dilation of [..., H, W] bool by a (2 cells + 1)² square (Chebyshev radius)."""
  if cells == 0:
    return mask
  k = 2 * cells + 1
  lead = mask.ndim - 2
  out = jax.lax.reduce_window(mask.astype(jnp.float32), 0.0, jax.lax.max,
                              (1,) * lead + (k, k), (1,) * mask.ndim, "SAME")
  return out > 0.5


def anticipation_region_from_projection(explored: jax.Array, camera: CameraConfig,
                                        cfg: LocalMapConfig) -> jax.Array:
  """R from the depth projection's explored channel (module docstring).

  Args:
    explored: [L, L] (or [..., L, L]) explored channel of `project_depth` (> 0.5 = explored).
    camera, cfg: the camera and the local map geometry (target_range, target_dilation).

  Returns:
    [..., L, L] bool: the anticipation region.
  """
  wedge = jnp.asarray(fov_wedge(camera, cfg))
  region = dilate(wedge | (explored > 0.5), cfg.target_dilation)
  ahead = jnp.asarray(local_cell_centres(cfg)[0] >= 0.0)   # rows 0..a
  return region & ahead


def anticipation_region(depth: jax.Array, camera: CameraConfig = CameraConfig(),
                        cfg: LocalMapConfig = LocalMapConfig()) -> jax.Array:
  """Depth [H, W] (z-depth m, 0 = none) -> [L, L] bool anticipation region R (one agent).

  The FOV wedge within reach (walls ignored) plus the depth projection's explored cells,
  dilated by cfg.target_dilation cells, not behind the agent (module docstring).
  """
  return anticipation_region_from_projection(project_depth(depth, camera, cfg)[..., 1],
                                             camera, cfg)
