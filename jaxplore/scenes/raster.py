"""Rasterising rectangles onto the ground-truth grid and robot-radius reachability (numpy).

Grid convention (types.py): cell [i, j] covers x in [j, j+1) * CELL_SIZE, y in [i, i+1) *
CELL_SIZE; a cell belongs to a shape when its *centre* lies inside the shape.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from jaxplore.scenes import types

ROBOT_RADIUS = 0.18  # LoCoBot base radius, metres


def fill_rects(grid: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: np.ndarray,
               value) -> None:
  """Sets, in place, grid cells whose centre lies inside any oriented rectangle.

  Args:
    grid: [G, G] array to write.
    center: [N, 2] metres; half: [N, 2] metres (half-size along the rectangle's own x, y);
    yaw: [N] radians. Zero-size rectangles write nothing.
    value: what to write.
  """
  g = grid.shape[0]
  cs = types.CELL_SIZE
  for (cx, cy), (hx, hy), th in zip(np.asarray(center, np.float64),
                                    np.asarray(half, np.float64), np.asarray(yaw, np.float64)):
    if hx <= 0 or hy <= 0:
      continue
    c, s = np.cos(th), np.sin(th)
    ex, ey = abs(c) * hx + abs(s) * hy, abs(s) * hx + abs(c) * hy  # AABB half extents
    j0, j1 = max(0, int(np.floor((cx - ex) / cs))), min(g, int(np.ceil((cx + ex) / cs)) + 1)
    i0, i1 = max(0, int(np.floor((cy - ey) / cs))), min(g, int(np.ceil((cy + ey) / cs)) + 1)
    if j0 >= j1 or i0 >= i1:
      continue
    xs = (np.arange(j0, j1) + 0.5) * cs - cx
    ys = (np.arange(i0, i1) + 0.5) * cs - cy
    # Local coordinates of every cell centre in the window: rotate by -yaw.
    lx = c * xs[None, :] + s * ys[:, None]
    ly = -s * xs[None, :] + c * ys[:, None]
    inside = (np.abs(lx) < hx) & (np.abs(ly) < hy)
    grid[i0:i1, j0:j1][inside] = value


def fill_aabbs(grid: np.ndarray, boxes: np.ndarray, value) -> None:
  """Sets cells whose centre lies in any axis-aligned box [N, 4] (x0, y0, x1, y1), metres."""
  cs = types.CELL_SIZE
  g = grid.shape[0]
  for x0, y0, x1, y1 in np.asarray(boxes, np.float64):
    # Centre (k + 0.5) * cs inside (x0, x1)  <=>  k in (x0/cs - 0.5, x1/cs - 0.5).
    j0, j1 = int(np.floor(x0 / cs - 0.5)) + 1, int(np.ceil(x1 / cs - 0.5))
    i0, i1 = int(np.floor(y0 / cs - 0.5)) + 1, int(np.ceil(y1 / cs - 0.5))
    grid[max(0, i0):min(g, i1), max(0, j0):min(g, j1)] = value


def clearance(occupancy: np.ndarray) -> np.ndarray:
  """[G, G] float32 distance, metres, from each free cell centre to the nearest non-free
  cell centre (0 on non-free cells)."""
  free = occupancy == types.OCC_FREE
  return (ndimage.distance_transform_edt(free) * types.CELL_SIZE).astype(np.float32)


def traversable(occupancy: np.ndarray, radius: float = ROBOT_RADIUS,
                dist: np.ndarray | None = None) -> np.ndarray:
  """[G, G] bool: free cells where a disc of `radius` metres centred there touches nothing.

  A non-free cell's nearest point can be up to half a cell nearer than its centre, so the
  centre distance must exceed radius + CELL_SIZE / 2 (conservative).
  """
  if dist is None:
    dist = clearance(occupancy)
  return dist > radius + types.CELL_SIZE / 2


def components(mask: np.ndarray) -> tuple[np.ndarray, int]:
  """4-connected components of a bool mask: (labels [G, G] int32, count)."""
  labels, n = ndimage.label(mask)
  return labels.astype(np.int32), int(n)
