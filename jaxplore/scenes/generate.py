"""`generate_scene`: a deterministic procedural apartment as a fixed-capacity `Scene`.

    scene = generate_scene("small", "train", 0)        # one apartment, numpy arrays
    batch = generate_batch("large", "val", range(8))   # [B, ...] stacked, same family

Pipeline (host, numpy): floor plan (floorplan.py) -> furniture (furnish.py) -> rasterised
occupancy and room grids (raster.py) -> reachability repair -> start poses -> slot arrays.
A draw that cannot meet the family's rules (free area range, capacity, connectivity) is
discarded and the same generator draws again, so the result is still a function of the name.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from jaxplore.scenes import floorplan, furnish, raster, splits, types

START_CLEARANCE = 0.3   # metres from any obstacle (types.py contract)
PARK_XY = -1000.0       # parked obstacle centre, metres
MAX_DRAWS = 40
_TRIM = np.array([[0.95, 0.95, 0.93], [0.55, 0.4, 0.28], [0.3, 0.3, 0.3], [0.8, 0.7, 0.55]])


def _rasterise(plan: floorplan.FloorPlan, objects: list[furnish.Placed], g: int):
  """(occupancy [G,G] uint8, room_index [G,G] int8) from rooms, doorways, walls, objects."""
  occ = np.full((g, g), types.OCC_OUTSIDE, np.uint8)
  room_index = np.full((g, g), -1, np.int8)
  floors = plan.floors()
  raster.fill_aabbs(occ, floors, types.OCC_FREE)
  raster.fill_aabbs(occ, np.array([d.opening() for d in plan.doors]).reshape(-1, 4),
                    types.OCC_FREE)
  for r, f in enumerate(floors):
    raster.fill_aabbs(room_index, f[None], r)
  oc, oh, oy = _obstacles(plan, objects)
  raster.fill_rects(occ, oc, oh, oy, types.OCC_OBSTACLE)
  return occ, room_index


def _obstacles(plan, objects):
  """Collision rectangles: walls (yaw 0) then object footprints, ([N,2], [N,2], [N])."""
  w = plan.walls
  centers = [w[:, :2]] + [np.array([[o.x, o.y]]) for o in objects]
  halves = [w[:, 2:]] + [np.array([[o.w / 2, o.d / 2]]) for o in objects]
  yaws = [np.zeros(len(w))] + [np.array([o.yaw]) for o in objects]
  return np.concatenate(centers), np.concatenate(halves), np.concatenate(yaws)


def _unreachable_rooms(occ, room_index, num_rooms):
  """(rooms whose floor the robot's main reachable component misses, traversable mask,
  main-component mask, clearance map)."""
  dist = raster.clearance(occ)
  trav = raster.traversable(occ, dist=dist)
  labels, n = raster.components(trav)
  if n == 0:
    return list(range(num_rooms)), trav, np.zeros_like(trav), dist
  sizes = np.bincount(labels.ravel(), minlength=n + 1)
  sizes[0] = 0
  main = labels == int(np.argmax(sizes))
  reached = np.zeros(num_rooms, bool)
  ri = room_index[main]
  reached[np.unique(ri[ri >= 0])] = True
  return [r for r in range(num_rooms) if not reached[r]], trav, main, dist


def _starts(rng, main, dist, room_index, num_rooms, n, obstacles):
  """[n, 3] (x, y, yaw) start poses spread round-robin over rooms (random room order)."""
  ok = main & (dist >= START_CLEARANCE + types.CELL_SIZE)
  per_room = [np.flatnonzero((room_index == r) & ok) for r in range(num_rooms)]
  rooms = [r for r in rng.permutation(num_rooms) if len(per_room[r])]
  if not rooms:
    return None
  out = np.zeros((n, 3), np.float32)
  g = main.shape[0]
  for k in range(n):
    cells = per_room[rooms[k % len(rooms)]]
    for _ in range(100):
      c = int(cells[rng.integers(len(cells))])
      i, j = divmod(c, g)
      p = np.array([(j + 0.5) * types.CELL_SIZE, (i + 0.5) * types.CELL_SIZE])
      # The grid test is approximate (an obstacle may cover part of a free cell): check the
      # exact distance to every rectangle.
      if _rect_distance(p, *obstacles).min() >= START_CLEARANCE + 1e-3:
        break
    else:
      return None
    out[k] = (p[0], p[1], rng.uniform(-np.pi, np.pi))
  return out


def _rect_distance(p, center, half, yaw):
  """[N] distance, metres, from point p [2] to oriented rectangles (0 inside)."""
  d = p[None] - center
  co, si = np.cos(yaw), np.sin(yaw)
  lx, ly = co * d[:, 0] + si * d[:, 1], -si * d[:, 0] + co * d[:, 1]
  return np.hypot(np.maximum(np.abs(lx) - half[:, 0], 0), np.maximum(np.abs(ly) - half[:, 1], 0))


def _draw(rng, family: types.Family) -> types.Scene | None:
  cap = types.CAPACITY[family]
  g = cap.grid_size
  cfg = floorplan.PLAN_CONFIG[family]
  plan = floorplan.make_floorplan(rng, family, g * types.CELL_SIZE)
  if plan is None or plan.num_rooms > cap.num_rooms:
    return None
  nw, nd = len(plan.walls), len(plan.doors)
  if nw + nd > cap.num_boxes or nw > cap.num_obstacles:
    return None
  budget = furnish.Budget(boxes=cap.num_boxes - nw - nd, cyls=cap.num_cylinders,
                          obstacles=cap.num_obstacles - nw, instances=cap.num_instances - 1)
  objects = furnish.furnish(rng, plan, budget)
  # Repair: a room the robot cannot reach loses its most recently placed group until it can.
  for _ in range(50):
    occ, room_index = _rasterise(plan, objects, g)
    bad, trav, main, dist = _unreachable_rooms(occ, room_index, plan.num_rooms)
    if not bad:
      break
    in_bad = [o for o in objects if o.room == bad[0]]
    if not in_bad:
      return None
    last = in_bad[-1].group
    objects = [o for o in objects if o.group != last]
  else:
    return None
  free_area = float(np.count_nonzero(occ == types.OCC_FREE)) * types.CELL_SIZE ** 2
  if not cfg.free_area[0] <= free_area <= cfg.free_area[1]:
    return None
  starts = _starts(rng, main, dist, room_index, plan.num_rooms, cap.num_starts,
                   _obstacles(plan, objects))
  if starts is None:
    return None
  return _assemble(rng, plan, objects, occ, room_index, starts, free_area, cap)


def _assemble(rng, plan, objects, occ, room_index, starts, free_area, cap) -> types.Scene:
  """Fills the fixed-capacity slot arrays; unused slots are parked (types.py)."""
  ceil = plan.ceiling_height
  nb, nc, no, ni, nr = (cap.num_boxes, cap.num_cylinders, cap.num_obstacles,
                        cap.num_instances, cap.num_rooms)
  box_center = np.zeros((nb, 3), np.float32)
  box_center[:, 2] = types.PARK_Z
  box_half = np.zeros((nb, 3), np.float32)
  box_yaw = np.zeros(nb, np.float32)
  box_rgb = np.zeros((nb, 3), np.float32)
  box_cat = np.zeros(nb, np.int32)
  box_inst = np.zeros(nb, np.int32)
  cyl_center = np.zeros((nc, 3), np.float32)
  cyl_center[:, 2] = types.PARK_Z
  cyl_radius = np.zeros(nc, np.float32)
  cyl_hh = np.zeros(nc, np.float32)
  cyl_rgb = np.zeros((nc, 3), np.float32)
  cyl_cat = np.zeros(nc, np.int32)
  cyl_inst = np.zeros(nc, np.int32)

  b = 0
  for cx, cy, hx, hy in plan.walls:
    box_center[b] = (cx, cy, ceil / 2)
    box_half[b] = (hx, hy, ceil / 2)
    box_rgb[b] = np.clip(plan.wall_rgb * rng.uniform(0.97, 1.03), 0, 1)
    box_cat[b] = types.CATEGORY_WALL
    b += 1
  trim = _TRIM[rng.integers(len(_TRIM))]
  t = floorplan.WALL_T / 2
  for d in plan.doors:
    mid, half_open = (d.lo + d.hi) / 2 * floorplan.DM, (d.hi - d.lo) / 2 * floorplan.DM
    line = d.coord * floorplan.DM
    cz, hz = (d.header_z + ceil) / 2, (ceil - d.header_z) / 2
    if d.axis == 0:
      box_center[b], box_half[b] = (line, mid, cz), (t, half_open, hz)
    else:
      box_center[b], box_half[b] = (mid, line, cz), (half_open, t, hz)
    box_rgb[b] = trim
    box_cat[b] = types.CATEGORY_DOOR_FRAME
    b += 1

  c = 0
  instance_category = np.zeros(ni, np.int32)
  instance_room = np.full(ni, -1, np.int32)
  for k, o in enumerate(objects):
    inst = k + 1
    instance_category[inst] = o.category
    instance_room[inst] = o.room
    co, si = np.cos(o.yaw), np.sin(o.yaw)
    for p in o.parts:
      lx, ly, lz = p.center
      wx, wy = o.x + co * lx - si * ly, o.y + si * lx + co * ly
      if p.kind == "box":
        box_center[b] = (wx, wy, lz)
        box_half[b] = p.half
        box_yaw[b] = o.yaw
        box_rgb[b] = p.rgb
        box_cat[b], box_inst[b] = o.category, inst
        b += 1
      else:
        cyl_center[c] = (wx, wy, lz)
        cyl_radius[c] = p.half[0]
        cyl_hh[c] = p.half[2]
        cyl_rgb[c] = p.rgb
        cyl_cat[c], cyl_inst[c] = o.category, inst
        c += 1
  assert b <= nb and c <= nc and len(objects) < ni  # the budget guarantees it

  oc, oh, oy = _obstacles(plan, objects)
  obstacle_center = np.full((no, 2), PARK_XY, np.float32)
  obstacle_half = np.zeros((no, 2), np.float32)
  obstacle_yaw = np.zeros(no, np.float32)
  obstacle_center[:len(oc)], obstacle_half[:len(oc)], obstacle_yaw[:len(oc)] = oc, oh, oy

  room_type = np.full(nr, -1, np.int32)
  room_type[:plan.num_rooms] = plan.room_type
  room_bounds = np.zeros((nr, 4), np.float32)
  room_bounds[:plan.num_rooms] = plan.floors()
  return types.Scene(
      box_center=box_center, box_half=box_half, box_yaw=box_yaw, box_rgb=box_rgb,
      box_category=box_cat, box_instance=box_inst, cyl_center=cyl_center,
      cyl_radius=cyl_radius, cyl_half_height=cyl_hh, cyl_rgb=cyl_rgb, cyl_category=cyl_cat,
      cyl_instance=cyl_inst, obstacle_center=obstacle_center, obstacle_half=obstacle_half,
      obstacle_yaw=obstacle_yaw, occupancy=occ, room_index=room_index, room_type=room_type,
      room_bounds=room_bounds, instance_category=instance_category,
      instance_room=instance_room, start_pose=starts,
      num_rooms=np.array(plan.num_rooms, np.int32),
      num_instances=np.array(len(objects), np.int32),
      free_area=np.array(free_area, np.float32),
      ceiling_height=np.array(ceil, np.float32))


def generate_scene(family: types.Family, split: types.Split, index: int) -> types.Scene:
  """The apartment named (family, split, index): numpy arrays shaped by CAPACITY[family].

  Deterministic: the same name gives bit-identical arrays on every machine with the same
  numpy. Raises ValueError for an unknown family/split or an index outside the split's range
  (splits.SPLIT_SIZES).
  """
  rng = np.random.default_rng(splits.scene_seed(family, split, index))
  for _ in range(MAX_DRAWS):
    scene = _draw(rng, family)
    if scene is not None:
      return scene
  raise RuntimeError(f"could not generate {family}/{split}/{index} within {MAX_DRAWS} draws; "
                     "the family's plan config and capacity disagree")


def generate_batch(family: types.Family, split: types.Split,
                   indices: Iterable[int]) -> types.Scene:
  """Apartments of one family stacked with a leading batch axis [B, ...] (numpy)."""
  indices = list(indices)
  for i in indices:  # before int(): True must be refused, not read as scene 1
    splits.check_index(family, split, i)
  return types.stack_scenes([generate_scene(family, split, int(i)) for i in indices])


def num_scenes(family: types.Family, split: types.Split) -> int:
  """How many apartments (family, split) holds: valid indices are 0..num_scenes - 1."""
  splits.check_index(family, split, 0)
  return splits.SPLIT_SIZES[family][split]
