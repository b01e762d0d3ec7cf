"""Invariants of generated apartments, checked with reference code independent of the
generator (separating-axis overlap tests, a direct per-cell rasteriser, scipy flood fill)."""
from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy import ndimage

from jaxplore.scenes import catalog, floorplan, furnish, generate, splits, types

SMALL = 20
LARGE = 3
ROBOT_RADIUS = 0.18


@functools.lru_cache(maxsize=None)
def _scene(family, split, index):
  return generate.generate_scene(family, split, index)


def _all_scenes():
  return ([("small", "train", i) for i in range(SMALL - 4)] +
          [("small", "val", i) for i in range(2)] + [("small", "test", i) for i in range(2)] +
          [("large", "train", i) for i in range(LARGE - 1)] + [("large", "test", 0)])


SCENES = _all_scenes()


# --------------------------------------------------------------------------- reference geometry

def _corners(c, h, yaw):
  """[N, 4, 2] corners of oriented rectangles."""
  c, h, yaw = np.atleast_2d(c), np.atleast_2d(h), np.atleast_1d(yaw)
  co, si = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
  sx = np.array([-1, 1, 1, -1])[None] * h[:, :1]
  sy = np.array([-1, -1, 1, 1])[None] * h[:, 1:]
  return np.stack([c[:, :1] + co * sx - si * sy, c[:, 1:] + si * sx + co * sy], -1)


def _sat_overlap(ca, cb, tol=1e-4):
  """Whether convex quads ca [4,2] and cb [4,2] overlap by more than tol (separating axes)."""
  for poly in (ca, cb):
    for k in range(4):
      e = poly[(k + 1) % 4] - poly[k]
      n = np.array([-e[1], e[0]]) / (np.linalg.norm(e) + 1e-12)
      pa, pb = ca @ n, cb @ n
      if pa.max() <= pb.min() + tol or pb.max() <= pa.min() + tol:
        return False
  return True


def _point_rect_dist(p, c, h, yaw):
  """[N] distance from point p [2] to oriented rectangles (0 inside)."""
  d = p[None] - c
  co, si = np.cos(yaw), np.sin(yaw)
  lx, ly = co * d[:, 0] + si * d[:, 1], -si * d[:, 0] + co * d[:, 1]
  dx, dy = np.maximum(np.abs(lx) - h[:, 0], 0), np.maximum(np.abs(ly) - h[:, 1], 0)
  return np.hypot(dx, dy)


def _split_obstacles(s):
  """(wall idx, object idx) into the obstacle arrays; objects follow walls in instance order."""
  used = np.flatnonzero(s.obstacle_half[:, 0] > 0)
  nwall = int(np.count_nonzero(s.box_category == types.CATEGORY_WALL))
  return used[:nwall], used[nwall:]


# --------------------------------------------------------------------------------------- tests

def test_catalog():
  names = catalog.CATEGORY_NAMES
  assert len(names) - types.FIRST_OBJECT_CATEGORY >= 25
  assert len(set(names)) == len(names)
  assert names[:5] == ["void", "wall", "floor", "ceiling", "door frame"]
  for required in ("bed", "chair", "couch", "dining table", "toilet", "sink", "tv",
                   "refrigerator", "oven", "potted plant", "bathtub", "washing machine"):
    assert required in catalog.CATEGORY_ID
  assert catalog.SEMANTIC_COLORS.shape == (len(names), 3)
  assert len({tuple(c) for c in catalog.SEMANTIC_COLORS.round(3)}) == len(names)
  for room in ("bedroom", "bathroom", "kitchen", "living room", "dining room", "office",
               "corridor"):
    assert room in catalog.ROOM_TYPES
  rng = np.random.default_rng(0)
  for cat in range(types.FIRST_OBJECT_CATEGORY, len(names)):
    assert catalog.room_types_of(names[cat]), names[cat]
    for _ in range(3):  # parts stay inside the footprint and between floor and top
      w, d, h, parts = catalog.build_object(rng, cat)
      for p in parts:
        (x, y, z), (hx, hy, hz) = p.center, p.half
        if p.kind == "cyl":
          hy = hx
        assert abs(x) + hx <= w / 2 + 1e-6 and abs(y) + hy <= d / 2 + 1e-6, names[cat]
        assert z - hz >= -1e-6 and z + hz <= h + 0.25, names[cat]  # faucets may poke up


def test_deterministic_and_varied():
  a = generate.generate_scene("small", "train", 7)
  b = generate.generate_scene("small", "train", 7)
  c = generate.generate_scene("small", "train", 8)
  for k, v in vars(a).items():
    np.testing.assert_array_equal(v, getattr(b, k), err_msg=k)
  assert not np.array_equal(a.obstacle_center, c.obstacle_center)


def test_seeds_disjoint_and_range_errors():
  seen = {}
  for fam in ("small", "large"):
    for split in ("train", "val", "test"):
      for i in sorted(set(range(100)) | {splits.SPLIT_SIZES[fam][split] - 1}):
        seed = splits.scene_seed(fam, split, i)
        assert seed not in seen, (fam, split, i, seen.get(seed))
        seen[seed] = (fam, split, i)
  with pytest.raises(ValueError, match="0..99"):
    generate.generate_scene("small", "val", 100)
  with pytest.raises(ValueError, match="out of range"):
    generate.generate_scene("large", "train", -1)
  with pytest.raises(ValueError, match="family"):
    generate.generate_scene("medium", "train", 0)
  with pytest.raises(ValueError, match="split"):
    generate.generate_scene("small", "dev", 0)


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_shapes_dtypes_parking(name):
  s = _scene(*name)
  cap = types.CAPACITY[name[0]]
  nb, nc, no, ni, nr, ns, g = (cap.num_boxes, cap.num_cylinders, cap.num_obstacles,
                               cap.num_instances, cap.num_rooms, cap.num_starts, cap.grid_size)
  spec = dict(box_center=((nb, 3), np.float32), box_half=((nb, 3), np.float32),
              box_yaw=((nb,), np.float32), box_rgb=((nb, 3), np.float32),
              box_category=((nb,), np.int32), box_instance=((nb,), np.int32),
              cyl_center=((nc, 3), np.float32), cyl_radius=((nc,), np.float32),
              cyl_half_height=((nc,), np.float32), cyl_rgb=((nc, 3), np.float32),
              cyl_category=((nc,), np.int32), cyl_instance=((nc,), np.int32),
              obstacle_center=((no, 2), np.float32), obstacle_half=((no, 2), np.float32),
              obstacle_yaw=((no,), np.float32), occupancy=((g, g), np.uint8),
              room_index=((g, g), np.int8), room_type=((nr,), np.int32),
              room_bounds=((nr, 4), np.float32), instance_category=((ni,), np.int32),
              instance_room=((ni,), np.int32), start_pose=((ns, 3), np.float32),
              num_rooms=((), np.int32), num_instances=((), np.int32),
              free_area=((), np.float32), ceiling_height=((), np.float32))
  for k, (shape, dtype) in spec.items():
    v = getattr(s, k)
    assert v.shape == shape and v.dtype == dtype, (k, v.shape, v.dtype)
  assert 2.6 - 1e-5 <= float(s.ceiling_height) <= 2.8 + 1e-5
  for prefix, half in (("box", s.box_half), ("cyl", s.cyl_radius)):
    center = getattr(s, f"{prefix}_center")
    parked = center[:, 2] == types.PARK_Z
    used = ~parked
    assert np.all(half[parked] == 0)
    assert np.all(getattr(s, f"{prefix}_category")[parked] == 0)
    assert np.all(getattr(s, f"{prefix}_instance")[parked] == 0)
    assert np.all(getattr(s, f"{prefix}_category")[used] > 0)
    rgb = getattr(s, f"{prefix}_rgb")[used]
    assert np.all((rgb >= 0) & (rgb <= 1))
  park_o = s.obstacle_half[:, 0] == 0
  assert np.all(s.obstacle_half[park_o] == 0) and np.all(s.obstacle_center[park_o] < -100)
  # Instances: parts share their instance's category; walls and frames are instance 0.
  nint = int(s.num_instances)
  assert s.instance_category[0] == 0 and s.instance_room[0] == -1
  assert np.all(s.instance_category[1:nint + 1] >= types.FIRST_OBJECT_CATEGORY)
  assert np.all(s.instance_category[nint + 1:] == 0) and np.all(s.instance_room[nint + 1:] == -1)
  for cat, inst in ((s.box_category, s.box_instance), (s.cyl_category, s.cyl_instance)):
    obj = inst > 0
    np.testing.assert_array_equal(cat[obj], s.instance_category[inst[obj]])
    assert np.all(np.isin(cat[~obj], [0, types.CATEGORY_WALL, types.CATEGORY_DOOR_FRAME]))
  assert set(np.unique(s.box_instance[s.box_instance > 0])) | set(
      np.unique(s.cyl_instance[s.cyl_instance > 0])) == set(range(1, nint + 1))
  nrooms = int(s.num_rooms)
  assert np.all(s.room_type[:nrooms] >= 0) and np.all(s.room_type[nrooms:] == -1)
  lo, hi = {"small": (2, 6), "large": (6, 20)}[name[0]]
  assert lo <= nrooms <= hi
  _, objs = _split_obstacles(s)
  assert len(objs) == nint


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_occupancy_matches_obstacles_and_rooms(name):
  s = _scene(*name)
  g = s.occupancy.shape[0]
  cs = types.CELL_SIZE
  inside = np.zeros((g, g), bool)
  used = np.flatnonzero(s.obstacle_half[:, 0] > 0)
  for c, h, yaw in zip(s.obstacle_center[used], s.obstacle_half[used], s.obstacle_yaw[used]):
    r = float(np.hypot(*h)) + cs
    j = np.arange(max(0, int((c[0] - r) / cs)), min(g, int((c[0] + r) / cs) + 1))
    i = np.arange(max(0, int((c[1] - r) / cs)), min(g, int((c[1] + r) / cs) + 1))
    X, Y = np.meshgrid((j + 0.5) * cs, (i + 0.5) * cs)
    co, si = np.cos(yaw), np.sin(yaw)
    lx = co * (X - c[0]) + si * (Y - c[1])
    ly = -si * (X - c[0]) + co * (Y - c[1])
    inside[i[0]:i[-1] + 1, j[0]:j[-1] + 1] |= (np.abs(lx) < h[0]) & (np.abs(ly) < h[1])
  occ = s.occupancy
  np.testing.assert_array_equal(occ == types.OCC_OBSTACLE, inside)
  assert set(np.unique(occ)) <= {types.OCC_OUTSIDE, types.OCC_FREE, types.OCC_OBSTACLE}
  np.testing.assert_allclose(float(s.free_area),
                             np.count_nonzero(occ == types.OCC_FREE) * cs * cs, rtol=1e-6)
  lo, hi = floorplan.PLAN_CONFIG[name[0]].free_area
  assert lo <= float(s.free_area) <= hi
  # >= 1 m of outside margin round the apartment.
  m = int(1.0 / cs)
  assert np.all(occ[:m] == 0) and np.all(occ[-m:] == 0)
  assert np.all(occ[:, :m] == 0) and np.all(occ[:, -m:] == 0)
  # room_index: cell centres inside room r's floor are r (unless covered by... nothing else:
  # floors never overlap); all others -1.
  nr = int(s.num_rooms)
  expect = np.full((g, g), -1, np.int8)
  centres = (np.arange(g) + 0.5) * cs
  for r in range(nr):
    x0, y0, x1, y1 = s.room_bounds[r]
    jj = (centres > x0) & (centres < x1)
    ii = (centres > y0) & (centres < y1)
    assert np.all(expect[np.ix_(ii, jj)] == -1), "room floors overlap"
    expect[np.ix_(ii, jj)] = r
  np.testing.assert_array_equal(s.room_index, expect)
  # Every free cell is in a room or a doorway (never outside the outer walls).
  free = occ == types.OCC_FREE
  assert np.all(occ[s.room_index >= 0] != types.OCC_OUTSIDE)
  frames = s.box_category == types.CATEGORY_DOOR_FRAME
  # Free cells outside rooms are doorway cells only: 2 cells through a 0.1 m wall.
  doorway_cells = sum(2 * int(round(2 * s.box_half[b, :2].max() / cs)) for b in
                      np.flatnonzero(frames))
  assert np.count_nonzero(free & (s.room_index < 0)) == doorway_cells


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_connected_under_robot_radius(name):
  s = _scene(*name)
  cs = types.CELL_SIZE
  free = s.occupancy == types.OCC_FREE
  # Dilate obstacles by the robot radius (conservatively: + half a cell).
  dist = ndimage.distance_transform_edt(free) * cs
  ok = dist > ROBOT_RADIUS + cs / 2
  labels, _ = ndimage.label(ok)
  start_labels = set()
  for x, y, _ in s.start_pose:
    start_labels.add(int(labels[int(y / cs), int(x / cs)]))
  assert len(start_labels) == 1 and 0 not in start_labels
  lab = start_labels.pop()
  for r in range(int(s.num_rooms)):
    assert np.any((labels == lab) & (s.room_index == r)), f"room {r} unreachable"
  # Nearly all free floor is reachable (few slivers behind furniture).
  reach = ndimage.binary_dilation(labels == lab, iterations=5) & free
  assert reach.sum() >= 0.95 * free.sum()


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_objects_placed_by_rules(name):
  s = _scene(*name)
  walls, objs = _split_obstacles(s)
  oc, oh, oy = s.obstacle_center, s.obstacle_half, s.obstacle_yaw
  quads = _corners(oc[objs], oh[objs], oy[objs])
  wq = _corners(oc[walls], oh[walls], oy[walls])
  # Door clearance zones from door-frame boxes: 0.6 m either side of the wall, full opening.
  frames = np.flatnonzero(s.box_category == types.CATEGORY_DOOR_FRAME)
  zones = []
  for b in frames:
    c, h = s.box_center[b, :2], s.box_half[b, :2].copy()
    thin = int(np.argmin(h))
    h[thin] += floorplan.DOOR_CLEAR - 0.01
    zones.append(_corners(c, h, 0.0)[0])
  for k, q in enumerate(quads):
    inst = k + 1
    room = int(s.instance_room[inst])
    x0, y0, x1, y1 = s.room_bounds[room]
    assert np.all(q[:, 0] >= x0 - 1e-4) and np.all(q[:, 0] <= x1 + 1e-4), inst
    assert np.all(q[:, 1] >= y0 - 1e-4) and np.all(q[:, 1] <= y1 + 1e-4), inst
    for z in zones:
      assert not _sat_overlap(q, z), f"instance {inst} blocks a doorway"
    near = np.flatnonzero(np.linalg.norm(oc[walls] - oc[objs[k]], axis=1)
                          < np.hypot(*oh[objs[k]]) + np.hypot(*oh[walls].T))
    for w in near:
      assert not _sat_overlap(q, wq[w]), f"instance {inst} hits a wall"
    for m in range(k + 1, len(quads)):
      if np.linalg.norm(oc[objs[k]] - oc[objs[m]]) < np.hypot(*oh[objs[k]]) + np.hypot(
          *oh[objs[m]]):
        assert not _sat_overlap(q, quads[m]), f"instances {inst} and {m + 1} overlap"


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_start_poses_have_clearance(name):
  s = _scene(*name)
  used = s.obstacle_half[:, 0] > 0
  rooms = set()
  for x, y, yaw in s.start_pose:
    d = _point_rect_dist(np.array([x, y]), s.obstacle_center[used], s.obstacle_half[used],
                         s.obstacle_yaw[used])
    assert d.min() >= 0.3
    assert -np.pi <= yaw <= np.pi
    r = int(s.room_index[int(y / types.CELL_SIZE), int(x / types.CELL_SIZE)])
    assert r >= 0
    rooms.add(r)
  assert len(rooms) >= min(int(s.num_rooms), 2)


def _open_gaps(s, lo, hi):
  """Gaps between two obstacle rectangles of width in (lo, hi) m that nothing else closes.

  Rectangle-rectangle distance is the least vertex-to-rectangle distance either way (exact
  for disjoint convex shapes); a gap is open when a disc of half its width (less 1 cm)
  round the midpoint of the closest points is free of every other obstacle, i.e. the robot
  could be pushed into it. Returns [(i, j, width)].
  """
  used = np.flatnonzero(s.obstacle_half[:, 0] > 0)
  c, h, yaw = (s.obstacle_center[used].astype(np.float64), s.obstacle_half[used].astype(np.float64),
               s.obstacle_yaw[used].astype(np.float64))
  q = _corners(c, h, yaw)                                                  # [N, 4, 2]
  n = len(used)
  # Every vertex against every rectangle, in the rectangle's frame: distance and closest point.
  d = q.reshape(-1, 1, 2) - c[None]                                        # [4N, N, 2]
  co, si = np.cos(yaw)[None], np.sin(yaw)[None]
  lx, ly = co * d[..., 0] + si * d[..., 1], -si * d[..., 0] + co * d[..., 1]
  px, py = np.clip(lx, -h[:, 0], h[:, 0]), np.clip(ly, -h[:, 1], h[:, 1])
  dist = np.hypot(lx - px, ly - py).reshape(n, 4, n)                       # [owner, k, other]
  closest = np.stack([c[None, :, 0] + co * px - si * py, c[None, :, 1] + si * px + co * py],
                     -1).reshape(n, 4, n, 2)
  out = []
  for i in range(n):
    for j in range(i + 1, n):
      cand = [(dist[i, k, j], q[i, k], closest[i, k, j]) for k in range(4)]
      cand += [(dist[j, k, i], q[j, k], closest[j, k, i]) for k in range(4)]
      w, a, b = min(cand, key=lambda t: t[0])
      if not lo < w < hi:
        continue
      others = np.delete(np.arange(n), [i, j])
      mid = (a + b) / 2
      if _point_rect_dist(mid, c[others], h[others], yaw[others]).min() > w / 2 - 0.01:
        out.append((int(used[i]), int(used[j]), float(w)))
  return out


def test_open_gaps_reference_finds_a_slot():
  """The reference sees a 0.3 m slot between two boxes, and not the same slot walled off."""
  s = _scene("small", "train", 0)
  s = types.Scene(**{k: np.array(v) for k, v in vars(s).items()})
  free = np.flatnonzero(s.obstacle_half[:, 0] == 0)[:3]
  s.obstacle_center[free] = [(40.0, 40.0), (40.8, 40.0), (40.4, 40.0)]
  s.obstacle_half[free[:2]] = (0.25, 0.25)
  assert [(i, j) for i, j, w in _open_gaps(s, 0.2, 0.5)] == [(free[0], free[1])]
  assert abs(_open_gaps(s, 0.2, 0.5)[0][2] - 0.3) < 1e-5
  s.obstacle_half[free[2]] = (0.06, 0.3)  # a post filling the slot
  assert _open_gaps(s, 0.2, 0.5) == []


@pytest.mark.parametrize("name", SCENES, ids=lambda n: "/".join(map(str, n)))
def test_no_gap_the_robot_could_wedge_into(name):
  """No open gap of (NARROW_MAX, WALK_GAP) between two obstacles (furnish.py: a robot pushed
  into one sinks into both sides and sticks)."""
  gaps = _open_gaps(_scene(*name), furnish.NARROW_MAX + 1e-4, furnish.WALK_GAP - 1e-4)
  assert not gaps, gaps


def test_generate_batch():
  b = generate.generate_batch("small", "val", [0, 1])
  assert b.occupancy.shape == (2, 512, 512) and b.box_center.shape == (2, 384, 3)
  np.testing.assert_array_equal(b.box_center[1], _scene("small", "val", 1).box_center)


def test_pad_scene_keeps_the_apartment():
  s = _scene("small", "val", 0)
  big = types.CAPACITY["large"]
  p = types.pad_scene(s, big)
  ref = _scene("large", "test", 0)
  for k, v in vars(p).items():
    assert v.shape == getattr(ref, k).shape and v.dtype == getattr(ref, k).dtype, k
  g, nb, nc, no = 512, 384, 64, 192
  np.testing.assert_array_equal(p.occupancy[:g, :g], s.occupancy)
  assert np.all(p.occupancy[g:] == types.OCC_OUTSIDE) and np.all(p.occupancy[:, g:] == 0)
  assert np.all(p.room_index[g:] == -1)
  for k in ("box_center", "box_half", "box_rgb", "box_category", "cyl_center", "cyl_radius",
            "obstacle_center", "obstacle_half", "obstacle_yaw"):
    n = {"box": nb, "cyl": nc, "obs": no}[k[:3]]
    np.testing.assert_array_equal(getattr(p, k)[:n], getattr(s, k), err_msg=k)
  assert np.all(p.box_center[nb:, 2] == types.PARK_Z) and np.all(p.box_half[nb:] == 0)
  assert np.all(p.cyl_center[nc:, 2] == types.PARK_Z) and np.all(p.cyl_radius[nc:] == 0)
  assert np.all(p.obstacle_half[no:] == 0) and np.all(p.obstacle_center[no:] < -100)
  assert np.all(p.instance_room[96:] == -1) and np.all(p.room_type[8:] == -1)
  np.testing.assert_array_equal(p.start_pose, s.start_pose)
  assert float(p.free_area) == float(s.free_area)
  with pytest.raises(ValueError, match="the capacity has 384 box slots, the scene 1536"):
    types.pad_scene(ref, types.CAPACITY["small"])
