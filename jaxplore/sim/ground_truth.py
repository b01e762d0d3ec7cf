"""Ground truth computed on device: explored area, objects in view, map rasterisation.

Grid convention (types.py): cell [i, j] covers x in [j, j+1) * CELL_SIZE, y in [i, i+1) * CELL_SIZE.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.scenes import types
from jaxplore.sim.camera import CameraConfig


def depth_to_world_xy(depth: jax.Array, pose: jax.Array, camera: CameraConfig, stride: int = 1):
  """World xy [h, w, 2] of each (strided) pixel's 3-D point, and a validity mask [h, w]."""
  x_n, _ = camera.normalised_coords()
  d = depth[::stride, ::stride]
  xn = jnp.asarray(x_n[::stride])[None, :]
  c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
  forward, left = d, -xn * d
  x = pose[0] + c * forward - s * left
  y = pose[1] + s * forward + c * left
  return jnp.stack([x, y], -1), d > 0


def update_explored(explored: jax.Array, depth: jax.Array, pose: jax.Array,
                    camera: CameraConfig, stride: int = 1) -> jax.Array:
  """Marks the grid cells hit by the true depth's points (floor, walls, objects) as seen.

  The area seen (AS) is `explored & (occupancy != OCC_OUTSIDE)` cells x CELL_SIZE². Depth 0
  (no return) marks nothing, so only cells within the sensor's range count.

  Args:
    explored: [G, G] bool.  depth: [H, W] float32 z-depth, metres.  pose: [3].
  """
  grid = explored.shape[0]
  xy, valid = depth_to_world_xy(depth, pose, camera, stride)
  cell = jnp.floor(xy / types.CELL_SIZE).astype(jnp.int32)
  inside = valid & (cell >= 0).all(-1) & (cell < grid).all(-1)
  flat = jnp.where(inside, cell[..., 1] * grid + cell[..., 0], grid * grid)  # OOB: dropped
  seen = jnp.zeros(grid * grid, bool).at[flat.reshape(-1)].set(True, mode="drop")
  return explored | seen.reshape(grid, grid)


def area_seen(explored: jax.Array, occupancy: jax.Array) -> jax.Array:
  """Area seen (m²): explored cells inside the apartment (free or obstacle)."""
  inside = occupancy != types.OCC_OUTSIDE
  return jnp.sum(explored & inside, axis=(-2, -1)).astype(jnp.float32) * types.CELL_SIZE**2


def instance_fractions(instance: jax.Array, num_instances: int) -> jax.Array:
  """[NI] float32 fraction of the image's pixels covered by each instance id (id 0 = none)."""
  counts = jnp.zeros(num_instances, jnp.float32).at[instance.reshape(-1)].add(1.0, mode="drop")
  return (counts / instance.size).at[0].set(0.0)


def relevant_objects(visible_fraction: jax.Array, threshold: float = 0.10) -> jax.Array:
  """[NI] bool: the paper's relevant objects, covering >= threshold of the image."""
  return visible_fraction >= threshold


def obstacle_distance(scene: types.Scene, xy: jax.Array) -> jax.Array:
  """[] float32 signed distance, metres, from the point xy [2] to the nearest obstacle
  rectangle: negative inside one (minus the depth to its boundary), +inf with none.

  The robot's footprint (a disc of radius r at the pose) is `r - obstacle_distance` inside
  the nearest obstacle where that is positive (the fuzz's penetration, sim/fuzz.py).
  """
  d = xy[None, :] - scene.obstacle_center                                  # [NO, 2]
  c, s = jnp.cos(scene.obstacle_yaw), jnp.sin(scene.obstacle_yaw)
  local = jnp.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
  q = jnp.abs(local) - scene.obstacle_half
  outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
  inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
  used = scene.obstacle_half[:, 0] > 0
  return jnp.min(jnp.where(used, outside + inside, jnp.inf))


def rasterise_occupancy(scene: types.Scene) -> np.ndarray:
  """The occupancy grid recomputed from the slot arrays (host, numpy): rooms free, obstacle
  rectangles (walls, object footprints) obstacles; cell centres decide. For tests and for
  scenes built by hand."""
  g = scene.occupancy.shape[-1]
  centres = (np.arange(g) + 0.5) * types.CELL_SIZE
  xx, yy = np.meshgrid(centres, centres)
  occ = np.zeros((g, g), np.uint8)
  for (x0, y0, x1, y1), rt in zip(np.asarray(scene.room_bounds), np.asarray(scene.room_type)):
    if rt >= 0:
      occ[(xx >= x0) & (xx < x1) & (yy >= y0) & (yy < y1)] = types.OCC_FREE
  for c, h, yaw in zip(np.asarray(scene.obstacle_center), np.asarray(scene.obstacle_half),
                       np.asarray(scene.obstacle_yaw)):
    if h[0] <= 0:
      continue
    dx, dy = xx - c[0], yy - c[1]
    lx = np.cos(yaw) * dx + np.sin(yaw) * dy
    ly = -np.sin(yaw) * dx + np.cos(yaw) * dy
    occ[(np.abs(lx) <= h[0]) & (np.abs(ly) <= h[1])] = types.OCC_OBSTACLE
  return occ
