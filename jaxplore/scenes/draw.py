"""Top-down drawings of a scene: floor plan PNG and occupancy-grid RGB (host, matplotlib Agg)."""
from __future__ import annotations

import numpy as np

from jaxplore.scenes import catalog, types

_OCC_RGB = np.array([[255, 255, 255], [222, 222, 222], [40, 40, 40]], np.uint8)


def occupancy_to_rgb(occupancy: np.ndarray) -> np.ndarray:
  """[G, G] uint8 OCC_* grid -> [G, G, 3] uint8 image (outside white, free light grey,
  obstacle dark). Row 0 is y = 0 (flip vertically to show with y up)."""
  occ = np.asarray(occupancy)
  return _OCC_RGB[np.clip(occ, 0, 2)]


def _rect_corners(c, h, yaw) -> np.ndarray:
  """[4, 2] corners of an oriented rectangle, metres."""
  co, si = np.cos(yaw), np.sin(yaw)
  loc = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h
  return c + loc @ np.array([[co, si], [-si, co]])


def draw_floorplan(scene: types.Scene, path: str, title: str | None = None,
                   trajectory: np.ndarray | None = None, start: np.ndarray | None = None,
                   labels: bool = True, dpi: int = 110) -> None:
  """Writes a PNG of one (unbatched) scene's floor plan.

  Rooms are filled by type and labelled; object footprints are coloured by category
  (catalog.SEMANTIC_COLORS) and labelled with their names; walls are dark; door frames brown.

  Args:
    scene: one Scene (numpy or jax arrays, no batch axis).
    path: output .png path.
    trajectory: optional [T, 2] xy metres, drawn as a line.
    start: optional (x, y[, yaw]) start marker; defaults to trajectory[0] if a trajectory is
      given, else start_pose[0].
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.patches import Polygon, Rectangle

  s = {k: np.asarray(v) for k, v in vars(scene).items()}
  nr = int(s["num_rooms"])
  bounds = s["room_bounds"][:nr]
  lo = bounds[:, :2].min(0) - 0.6
  hi = bounds[:, 2:].max(0) + 0.6
  size = hi - lo
  scale = 9.0 / max(size)
  fig, ax = plt.subplots(figsize=(max(4.0, size[0] * scale) + 0.2, max(4.0, size[1] * scale)
                                  + (0.4 if title else 0.1)))
  for r in range(nr):
    x0, y0, x1, y1 = bounds[r]
    t = int(s["room_type"][r])
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=catalog.ROOM_COLORS[t], lw=0))
    if labels:
      ax.text((x0 + x1) / 2, y1 - 0.15, catalog.ROOM_TYPES[t], ha="center", va="top",
              fontsize=8, color="0.25", style="italic")
  on = s["obstacle_half"][:, 0] > 0
  inst_of = {}
  # Which obstacle is which object: walls come first (category 1 boxes), objects follow in
  # instance order, one rectangle each.
  nwall = int(np.count_nonzero(s["box_category"] == types.CATEGORY_WALL))
  ni = int(s["num_instances"])
  for k in range(ni):
    inst_of[nwall + k] = k + 1
  for o in np.flatnonzero(on):
    corners = _rect_corners(s["obstacle_center"][o], s["obstacle_half"][o], s["obstacle_yaw"][o])
    if o < nwall:
      ax.add_patch(Polygon(corners, closed=True, color="0.15", lw=0))
      continue
    cat = int(s["instance_category"][inst_of.get(o, 0)])
    ax.add_patch(Polygon(corners, closed=True, facecolor=catalog.SEMANTIC_COLORS[cat],
                         edgecolor="0.2", lw=0.5, alpha=0.9))
    if labels:
      c = s["obstacle_center"][o]
      ax.text(c[0], c[1], catalog.CATEGORY_NAMES[cat], ha="center", va="center", fontsize=5,
              color="black")
  frames = np.flatnonzero(s["box_category"] == types.CATEGORY_DOOR_FRAME)
  for b in frames:
    c, h = s["box_center"][b, :2], s["box_half"][b, :2]
    ax.add_patch(Rectangle(c - h, 2 * h[0], 2 * h[1], color=(0.6, 0.4, 0.2), alpha=0.6, lw=0))
  if trajectory is not None:
    tr = np.asarray(trajectory)
    ax.plot(tr[:, 0], tr[:, 1], "-", color="crimson", lw=1.2)
    if start is None and len(tr):
      start = tr[0]
  if start is None:
    start = s["start_pose"][0]
  start = np.asarray(start, np.float64)
  ax.plot(start[0], start[1], "o", color="crimson", ms=6)
  if len(start) > 2:
    ax.arrow(start[0], start[1], 0.4 * np.cos(start[2]), 0.4 * np.sin(start[2]),
             head_width=0.12, color="crimson")
  ax.set_xlim(lo[0], hi[0])
  ax.set_ylim(lo[1], hi[1])
  ax.set_aspect("equal")
  ax.set_xlabel("x (m)")
  ax.set_ylabel("y (m)")
  if title:
    ax.set_title(title, fontsize=9)
  fig.tight_layout()
  fig.savefig(path, dpi=dpi)
  plt.close(fig)
