"""Furniture placement by room type and rule (pure numpy).

Every object's yaw is a multiple of pi/2, so its footprint is also its axis-aligned bounding
box (AABB) and all placement tests are exact interval tests. Rules that keep the apartment
navigable for a 0.18 m-radius robot:
  * no two footprints overlap; objects stay inside their room's floor rectangle;
  * no footprint enters a doorway's clearance zone (0.6 m deep on both sides);
  * any gap between an object and a wall or another object is either flush (<= 3 cm: no free
    cell fits in it) or walkable (>= WALK_GAP), so furniture makes few unreachable slivers;
    within a placement group (a table and its chairs, a bed and its nightstands) a gap is
    either narrow (<= NARROW_MAX) or walkable;
  * objects keep WALK_GAP from a doorway's jambs (floorplan.DOOR_CLEAR_SIDE).
Together these mean no two obstacles leave an open gap in (NARROW_MAX, WALK_GAP): a slot
the robot (0.36 m wide) could be pushed into with its bumper squeezed between two pieces,
where the opposite contacts cancel and nothing pushes it out (sim/mjcf.py). Measured on 384
drives into gaps of 0.22-0.36 m between large-family obstacles (generator version 1, issue
17): gaps of 0.26-0.34 m let the robot in, 2.1-8.1 cm deep into both sides; narrower ones it
never entered (at most 0.8 mm in); 0.34-0.36 m squeeze it by under 1 cm. NARROW_MAX keeps
6 cm below the first gap it entered.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxplore.scenes import catalog, floorplan, types

WALK_GAP = 0.5     # smallest non-flush gap, metres (robot diameter 0.36 + grid margin)
NARROW_MAX = 0.2   # largest sub-robot gap allowed within a placement group, metres
FLUSH_GAP = 0.01   # gap left against walls and flush neighbours, metres
FLUSH_MAX = 0.03   # largest gap still counted as flush, metres
DECOR_AREA = 18.0  # m² of floor per extra pass of decor
DECOR = frozenset({"potted plant", "lamp", "cabinet", "bookshelf", "armchair", "mirror",
                   "trash can", "stool", "dresser", "coat rack"})
_SIDE_YAW = (0.0, np.pi / 2, np.pi, -np.pi / 2)  # back against S, E, N, W wall: front inward


@dataclasses.dataclass
class Placed:
  """One placed object. x, y: footprint centre (m); yaw (rad); w, d, h: size (m)."""
  category: int
  room: int
  x: float
  y: float
  yaw: float
  w: float
  d: float
  h: float
  parts: list
  aabb: np.ndarray  # [4] (x0, y0, x1, y1) metres
  group: int
  flush: bool
  side: int = -1    # wall side it backs onto (0 S, 1 E, 2 N, 3 W), -1 free-standing

  @property
  def num_boxes(self) -> int:
    return sum(p.kind == "box" for p in self.parts)

  @property
  def num_cyls(self) -> int:
    return sum(p.kind == "cyl" for p in self.parts)


@dataclasses.dataclass
class Budget:
  """Slots left for objects (walls and frames already taken)."""
  boxes: int
  cyls: int
  obstacles: int
  instances: int

  def take(self, nb: int, nc: int) -> bool:
    if nb > self.boxes or nc > self.cyls or self.obstacles < 1 or self.instances < 1:
      return False
    self.boxes -= nb
    self.cyls -= nc
    self.obstacles -= 1
    self.instances -= 1
    return True

  def give(self, nb: int, nc: int) -> None:
    self.boxes += nb
    self.cyls += nc
    self.obstacles += 1
    self.instances += 1


def _aabb(x, y, yaw, w, d) -> np.ndarray:
  c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
  ex, ey = c * w / 2 + s * d / 2, s * w / 2 + c * d / 2
  return np.array([x - ex, y - ey, x + ex, y + ey])


def _sep(a: np.ndarray, b: np.ndarray) -> float:
  """Separation of two AABBs along the best axis, metres (< 0: they overlap)."""
  return float(max(b[0] - a[2], a[0] - b[2], b[1] - a[3], a[1] - b[3]))


def _dist(a: np.ndarray, b: np.ndarray) -> float:
  """Euclidean distance between two AABBs, metres (0 where they touch or overlap)."""
  dx = max(b[0] - a[2], a[0] - b[2], 0.0)
  dy = max(b[1] - a[3], a[1] - b[3], 0.0)
  return float(np.hypot(dx, dy))


def _gap_ok(g: float, walk: float = WALK_GAP) -> bool:
  return FLUSH_GAP - 1e-6 <= g <= FLUSH_MAX or g >= walk


class _Room:
  """Placement state of one room."""

  def __init__(self, index: int, floor: np.ndarray, zones: list[np.ndarray]):
    self.index = index
    self.floor = floor
    self.zones = zones
    self.objects: list[Placed] = []

  def valid(self, box: np.ndarray, flush: bool, group: int, clear: float = 0.0) -> bool:
    """Whether a footprint AABB obeys the rules; `clear` > 0 demands that much free space
    round it (free-standing tables)."""
    f = self.floor
    gaps = (box[0] - f[0], box[1] - f[1], f[2] - box[2], f[3] - box[3])
    for g in gaps:
      if g < FLUSH_GAP - 1e-6 or (clear > 0 and g < clear) or not _gap_ok(g):
        return False
    for z in self.zones:
      if _sep(box, z) < FLUSH_GAP:
        return False
    for o in self.objects:
      g = _sep(box, o.aabb)
      if o.group == group:
        if g < FLUSH_GAP - 1e-6 or NARROW_MAX < _dist(box, o.aabb) < WALK_GAP:
          return False
      elif clear > 0 and g < clear:
        return False
      elif flush and o.flush:
        if not _gap_ok(g):
          return False
      elif g < WALK_GAP:
        return False
    return True


def _wall_pose(floor, side, u, w, d, gap=FLUSH_GAP):
  """Centre (x, y), yaw of a w x d footprint backing onto wall `side` at offset u along it."""
  x0, y0, x1, y1 = floor
  if side == 0:
    return x0 + u + w / 2, y0 + gap + d / 2, _SIDE_YAW[0]
  if side == 2:
    return x0 + u + w / 2, y1 - gap - d / 2, _SIDE_YAW[2]
  if side == 1:
    return x1 - gap - d / 2, y0 + u + w / 2, _SIDE_YAW[1]
  return x0 + gap + d / 2, y0 + u + w / 2, _SIDE_YAW[3]


def _side_len(floor, side) -> tuple[float, float]:
  """(length along the wall, room depth away from it), metres."""
  w, h = floor[2] - floor[0], floor[3] - floor[1]
  return (w, h) if side in (0, 2) else (h, w)


def _along(floor, side, box) -> tuple[float, float]:
  """The footprint's interval along wall `side`, as offsets from the wall's low end."""
  if side in (0, 2):
    return box[0] - floor[0], box[2] - floor[0]
  return box[1] - floor[1], box[3] - floor[1]


def _touches(floor, side, box) -> bool:
  g = (box[1] - floor[1], floor[2] - box[2], floor[3] - box[3], box[0] - floor[0])[side]
  return g <= FLUSH_MAX


def _make(rng, cat, room: _Room, x, y, yaw, w, d, h, parts, group, side=-1) -> Placed:
  spec = catalog.object_spec(cat)
  return Placed(cat, room.index, float(x), float(y), float(yaw), w, d, h, parts,
                _aabb(x, y, yaw, w, d), group, spec.flush, side)


def _try_wall(rng, room: _Room, cat, sample, group, corner=False, prefer_side=None,
              tries=30):
  spec = catalog.object_spec(cat)
  f = room.floor
  lengths = np.array([_side_len(f, s)[0] for s in range(4)])
  for _ in range(tries):
    if prefer_side is not None and rng.random() < 0.7:
      side = prefer_side
    else:
      side = int(rng.choice(4, p=lengths / lengths.sum()))
    L, D = _side_len(f, side)
    w, d, h, parts = sample
    if w > L - 2 * FLUSH_GAP or d > D - WALK_GAP - FLUSH_GAP:
      continue
    if corner:
      u = FLUSH_GAP if rng.random() < 0.5 else L - w - FLUSH_GAP
    else:
      neigh = [o for o in room.objects if o.flush and _touches(f, side, o.aabb)]
      if spec.flush and neigh and rng.random() < 0.7:
        lo, hi = _along(f, side, neigh[rng.integers(len(neigh))].aabb)
        u = hi + 0.02 if rng.random() < 0.5 else lo - 0.02 - w
      else:
        u = rng.uniform(FLUSH_GAP, L - w - FLUSH_GAP)
        if u < WALK_GAP:
          u = FLUSH_GAP
        elif L - w - u < WALK_GAP:
          u = L - w - FLUSH_GAP
    x, y, yaw = _wall_pose(f, side, u, w, d)
    box = _aabb(x, y, yaw, w, d)
    if room.valid(box, spec.flush, group):
      return _make(rng, cat, room, x, y, yaw, w, d, h, parts, group, side)
  return None


def _try_center(rng, room: _Room, cat, sample, group, clear, tries=20):
  spec = catalog.object_spec(cat)
  f = room.floor
  rw, rh = f[2] - f[0], f[3] - f[1]
  w, d, h, parts = sample
  for _ in range(tries):
    along_x = (rw >= rh) == (rng.random() < 0.85)
    yaw = 0.0 if along_x else np.pi / 2
    ex, ey = (w / 2, d / 2) if along_x else (d / 2, w / 2)
    sx, sy = rw / 2 - ex - clear, rh / 2 - ey - clear
    if sx < 0 or sy < 0:
      return None
    x = (f[0] + f[2]) / 2 + rng.uniform(-0.5, 0.5) * sx
    y = (f[1] + f[3]) / 2 + rng.uniform(-0.5, 0.5) * sy
    box = _aabb(x, y, yaw, w, d)
    if room.valid(box, spec.flush, group, clear):
      return _make(rng, cat, room, x, y, yaw, w, d, h, parts, group)
  return None


def _front(o: Placed) -> np.ndarray:
  return np.array([-np.sin(o.yaw), np.cos(o.yaw)])


def _try_front_of(rng, room: _Room, cat, sample, group, anchor: Placed):
  """In front of `anchor` (coffee table before a couch), same orientation, walkable gap."""
  spec = catalog.object_spec(cat)
  w, d, h, parts = sample
  gap = WALK_GAP + rng.uniform(0.0, 0.1)
  x, y = np.array([anchor.x, anchor.y]) + _front(anchor) * (anchor.d / 2 + gap + d / 2)
  box = _aabb(x, y, anchor.yaw, w, d)
  if room.valid(box, spec.flush, group):
    return _make(rng, cat, room, x, y, anchor.yaw, w, d, h, parts, group)
  return None


def _local_to_world(o: Placed, lx, ly):
  c, s = np.cos(o.yaw), np.sin(o.yaw)
  return o.x + c * lx - s * ly, o.y + s * lx + c * ly


def _children_poses(rng, parent: Placed, child_cat: int, n: int, sample_fn):
  """Candidate (x, y, yaw, sample) poses of children round a parent."""
  pname = catalog.object_spec(parent.category).name
  cname = catalog.object_spec(child_cat).name
  out = []
  if cname == "nightstand":
    sides = [-1, 1] if rng.random() < 0.5 else [1, -1]
    for sgn in sides[:n]:
      s = sample_fn()
      if s is None:
        continue
      w, d = s[0], s[1]
      lx = sgn * (parent.w / 2 + 0.02 + w / 2)
      ly = -parent.d / 2 + d / 2  # backs onto the same wall as the bed's head
      x, y = _local_to_world(parent, lx, ly)
      out.append((x, y, parent.yaw, s))
  elif cname == "chair" and pname == "desk":
    s = sample_fn()
    if s is not None:
      x, y = _local_to_world(parent, rng.uniform(-0.15, 0.15), parent.d / 2 + 0.06 + s[1] / 2)
      out.append((x, y, parent.yaw + np.pi, s))
  elif cname == "chair":
    # Side by side at a fixed 0.6 m pitch (gaps of 0.1-0.18 m between 0.42-0.5 m chairs:
    # narrow, see the module docstring), the row centred on the table's side.
    pitch = 0.6
    per_side = max(1, int((parent.w + 0.1) // pitch))
    slots = []
    xs = (np.arange(per_side) - (per_side - 1) / 2) * pitch
    for lx in xs:
      slots.append((lx, 1, np.pi))
      slots.append((lx, -1, 0.0))
    if parent.w >= 1.5:
      slots += [(None, 1, np.pi / 2), (None, -1, -np.pi / 2)]
    for lx, sgn, dyaw in slots[:n]:
      s = sample_fn()
      if s is None:
        continue
      off = 0.04 + s[1] / 2
      if lx is None:  # table ends
        x, y = _local_to_world(parent, sgn * (parent.w / 2 + off), 0.0)
      else:
        x, y = _local_to_world(parent, lx, sgn * (parent.d / 2 + off))
      out.append((x, y, parent.yaw + dyaw, s))
  return out


def furnish(rng: np.random.Generator, plan: floorplan.FloorPlan,
            budget: Budget) -> list[Placed]:
  """Places objects in every room of `plan` within `budget` (updated in place).

  Returns:
    the placed objects; groups (parent + children) are contiguous, parent first.
  """
  floors = plan.floors()
  zones = [d.clearance() for d in plan.doors]
  placed: list[Placed] = []
  group = 0
  order = rng.permutation(plan.num_rooms)  # no room is always last to get capacity
  for r in order:
    f = floors[r]
    room = _Room(int(r), f, [z for z in zones if _sep(z, f) < 0])
    rtype = catalog.ROOM_TYPES[plan.room_type[r]]
    # Small rooms (and corridors) cannot take deep furniture and keep a walkway.
    depth_cap = min(f[2] - f[0], f[3] - f[1]) - WALK_GAP - 0.05
    # Big rooms get extra passes over the small, repeatable things so they are not bare.
    area = (f[2] - f[0]) * (f[3] - f[1])
    slots = list(catalog.ROOM_CONTENTS[rtype])
    for _ in range(int(area // DECOR_AREA)):
      slots += [dataclasses.replace(s, prob=0.6 * s.prob) for s in catalog.ROOM_CONTENTS[rtype]
                if s.name in DECOR]
    for slot in slots:
      if rng.random() >= slot.prob:
        continue
      cat = catalog.CATEGORY_ID[slot.name]
      spec = catalog.object_spec(cat)
      for _ in range(int(rng.integers(slot.count[0], slot.count[1] + 1))):
        sample = catalog.build_object(rng, cat, (10.0, depth_cap))
        if sample is None:
          break
        group += 1
        nb = sum(p.kind == "box" for p in sample[3])
        nc = len(sample[3]) - nb
        if not budget.take(nb, nc):
          continue
        obj = None
        if slot.name == "coffee table":
          couches = [o for o in room.objects if catalog.object_spec(o.category).name == "couch"]
          if couches:
            obj = _try_front_of(rng, room, cat, sample, group, couches[0])
        if obj is None and spec.rule == "center":
          clear = WALK_GAP
          if any(c[0] == "chair" for c in slot.children):
            clear = 0.52 + 0.04 + WALK_GAP  # room for the chairs and a walkway behind them
          obj = _try_center(rng, room, cat, sample, group, clear)
        elif obj is None:
          prefer = None
          if slot.name == "tv":
            couches = [o for o in room.objects
                       if catalog.object_spec(o.category).name == "couch" and o.side >= 0]
            if couches:
              prefer = (couches[0].side + 2) % 4
          obj = _try_wall(rng, room, cat, sample, group, corner=spec.rule == "corner",
                          prefer_side=prefer)
        if obj is None:
          budget.give(nb, nc)
          continue
        room.objects.append(obj)
        placed.append(obj)
        for cname, cprob, (clo, chi) in slot.children:
          if rng.random() >= cprob:
            continue
          ccat = catalog.CATEGORY_ID[cname]
          n = int(rng.integers(clo, chi + 1))
          cspec = catalog.object_spec(ccat)
          for x, y, yaw, s in _children_poses(rng, obj, ccat, n,
                                              lambda: catalog.build_object(rng, ccat)):
            nb = sum(p.kind == "box" for p in s[3])
            nc = len(s[3]) - nb
            box = _aabb(x, y, yaw, s[0], s[1])
            if not room.valid(box, cspec.flush, group) or not budget.take(nb, nc):
              continue
            child = _make(rng, ccat, room, x, y, yaw, s[0], s[1], s[2], s[3], group,
                          obj.side if cname == "nightstand" else -1)
            room.objects.append(child)
            placed.append(child)
  return placed
