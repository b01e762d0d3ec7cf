"""Floor plans: typed rectangular rooms, walls with doorways, door frames (pure numpy).

A plan is laid out on an integer decimetre lattice so that every wall face and room edge falls
on a multiple of 0.05 m: ground-truth cell centres (odd multiples of 0.025 m) then never sit
on a boundary and rasterisation is exact. Rooms partition the apartment's outer rectangle
(binary space partition, optionally around a corridor); walls of thickness WALL_T are centred
on the partition lines, so a room's floor is its partition rectangle shrunk by WALL_T / 2.
Doors join rooms along a spanning tree of the adjacency graph (plus a few loops in large
apartments), so every room is reachable from every other.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxplore.scenes import catalog, types

DM = 0.1                  # metres per plan lattice unit
WALL_T = 0.1              # wall thickness, metres
DOOR_W_DM = 9             # a normal doorway: 0.9 m
DOOR_MARGIN_DM = 3        # doorway edge to the nearest wall junction, 0.3 m
DOOR_CLEAR = 0.6          # furniture-free depth in front of and behind a doorway, metres
DOOR_CLEAR_SIDE = 0.5     # ... and sideways beyond the opening (furnish.WALK_GAP), metres
MAX_BATHROOM_M2 = 14.0   # larger rooms are never typed bathroom
MARGIN_M = 1.2            # OCC_OUTSIDE margin round the outer walls, metres (>= 1 m required)


@dataclasses.dataclass(frozen=True)
class FamilyPlanConfig:
  """Plan parameters of a family (sizes in metres, areas in m²)."""
  rooms: tuple[int, int]         # inclusive range of room count (corridors included)
  gross_area: tuple[float, float]  # outer-rectangle area range
  aspect: tuple[float, float]    # long / short side of the outer rectangle
  min_side_dm: int               # smallest room side
  corridor_prob: float           # chance of a corridor (when rooms >= corridor_min_rooms)
  corridor_min_rooms: int
  loop_door_prob: float          # chance that a non-tree adjacency also gets a door
  free_area: tuple[float, float]  # accepted free-floor area range (the family's definition)
  max_corner_cuts: int           # corner rooms that may be removed from the outline


PLAN_CONFIG: dict[str, FamilyPlanConfig] = {
    "small": FamilyPlanConfig(rooms=(2, 6), gross_area=(52.0, 175.0), aspect=(1.0, 1.7),
                              min_side_dm=22, corridor_prob=0.35, corridor_min_rooms=5,
                              loop_door_prob=0.1, free_area=(40.0, 150.0),
                              max_corner_cuts=1),
    "large": FamilyPlanConfig(rooms=(6, 20), gross_area=(190.0, 720.0), aspect=(1.0, 2.2),
                              min_side_dm=24, corridor_prob=0.85, corridor_min_rooms=6,
                              loop_door_prob=0.25, free_area=(150.0, 600.0),
                              max_corner_cuts=2),
}


@dataclasses.dataclass(frozen=True)
class Door:
  """A doorway in the wall on a lattice line.

  axis 0: the wall lies on the vertical line x = coord (dm), opening y in [lo, hi) dm;
  axis 1: the wall lies on the horizontal line y = coord, opening x in [lo, hi).
  """
  axis: int
  coord: int
  lo: int
  hi: int
  rooms: tuple[int, int]
  header_z: float  # top of the opening, metres (a door-frame box fills it up to the ceiling)

  def opening(self) -> np.ndarray:
    """[4] (x0, y0, x1, y1) metres of the gap in the wall (floor cells here are free)."""
    c, t = self.coord * DM, WALL_T / 2
    if self.axis == 0:
      return np.array([c - t, self.lo * DM, c + t, self.hi * DM])
    return np.array([self.lo * DM, c - t, self.hi * DM, c + t])

  def clearance(self) -> np.ndarray:
    """[4] (x0, y0, x1, y1) metres of the zone kept free of furniture on both sides."""
    x0, y0, x1, y1 = self.opening()
    if self.axis == 0:
      return np.array([x0 - DOOR_CLEAR, y0 - DOOR_CLEAR_SIDE, x1 + DOOR_CLEAR,
                       y1 + DOOR_CLEAR_SIDE])
    return np.array([x0 - DOOR_CLEAR_SIDE, y0 - DOOR_CLEAR, x1 + DOOR_CLEAR_SIDE,
                     y1 + DOOR_CLEAR])


@dataclasses.dataclass(frozen=True)
class FloorPlan:
  """Rooms, doors and walls of one apartment.

  Attributes:
    cells: [R, 4] int (x0, y0, x1, y1) partition rectangles, dm, world frame.
    room_type: [R] int index into catalog.ROOM_TYPES.
    doors: the doorways.
    walls: [NW, 4] float (cx, cy, hx, hy) wall boxes (yaw 0), metres.
    ceiling_height: metres.
    wall_rgb: [3] the apartment's wall paint.
  """
  cells: np.ndarray
  room_type: np.ndarray
  doors: tuple[Door, ...]
  walls: np.ndarray
  ceiling_height: float
  wall_rgb: np.ndarray

  @property
  def num_rooms(self) -> int:
    return len(self.cells)

  def floors(self) -> np.ndarray:
    """[R, 4] float (x0, y0, x1, y1) room floor rectangles (inside the wall faces), metres."""
    t = WALL_T / 2
    return self.cells * DM + np.array([t, t, -t, -t])


def _bsp(rng, rects: list[list[int]], fixed: set[int], n: int, min_side: int) -> list[list[int]]:
  """Splits rectangles (not those in `fixed`) until there are n or none can be split."""
  rects = [list(r) for r in rects]
  while len(rects) < n:
    cands, weights = [], []
    for i, (x0, y0, x1, y1) in enumerate(rects):
      if i in fixed:
        continue
      w, h = x1 - x0, y1 - y0
      if max(w, h) >= 2 * min_side:
        cands.append(i)
        weights.append(float(w * h) ** 1.5)
    if not cands:
      break
    weights = np.asarray(weights) / np.sum(weights)
    i = cands[rng.choice(len(cands), p=weights)]
    x0, y0, x1, y1 = rects[i]
    w, h = x1 - x0, y1 - y0
    if w >= 2 * min_side and (h < 2 * min_side or w > 1.2 * h or
                              (h <= 1.2 * w and rng.random() < 0.5)):
      cut = int(np.clip(round(x0 + w * rng.uniform(0.3, 0.7)), x0 + min_side, x1 - min_side))
      rects[i:i + 1] = [[x0, y0, cut, y1], [cut, y0, x1, y1]]
    else:
      cut = int(np.clip(round(y0 + h * rng.uniform(0.3, 0.7)), y0 + min_side, y1 - min_side))
      rects[i:i + 1] = [[x0, y0, x1, cut], [x0, cut, x1, y1]]
    fixed = {j if j < i else j + 1 for j in fixed}  # indices after i shifted by the split
  return rects


# Typical size rank (0 = largest) used to give big rooms to living rooms, small to bathrooms.
_SIZE_RANK = {"living room": 0.0, "dining room": 1.0, "bedroom": 1.6, "kitchen": 2.2,
              "office": 2.6, "bathroom": 4.5}
_EXTRA = (("bedroom", 2.0), ("bathroom", 1.4), ("office", 1.1), ("dining room", 0.7),
          ("living room", 0.6), ("kitchen", 0.3))


def _room_types(rng, areas: np.ndarray) -> list[str]:
  """Room types for non-corridor rooms with the given areas (m²): a plausible household."""
  m = len(areas)
  base = ["living room", "bathroom", "kitchen", "bedroom"]
  if m == 2 and rng.random() < 0.5:
    base = ["living room", "bedroom"]
  names = base[:m]
  extra_names = [e[0] for e in _EXTRA]
  p = np.array([e[1] for e in _EXTRA])
  cap = {"kitchen": 1 + m // 10, "living room": 1 + m // 6, "dining room": 1 + m // 10}
  while len(names) < m:
    t = extra_names[rng.choice(len(p), p=p / p.sum())]
    if names.count(t) < cap.get(t, m):  # one kitchen per household, not three
      names.append(t)
  key = [_SIZE_RANK[t] + rng.uniform(0, 1.2) for t in names]
  names = [names[k] for k in np.argsort(key)]
  out = [""] * m
  for rank, room in enumerate(np.argsort(-areas)):
    out[room] = names[rank]
    # A bathroom the size of a living room is implausible (2-room flats, coarse splits).
  return out


def _carve_bathrooms(rng, cells: np.ndarray, names: list[str], max_rooms: int, min_side: int):
  """Bathrooms bigger than MAX_BATHROOM_M2 keep a strip of min_side..min_side+0.6 m at one
  end; the rest becomes a bedroom or office (or, with no room slot left, the whole room
  does), since a bathroom the size of a living room is implausible."""
  cells = [list(c) for c in cells]
  for i in range(len(cells)):
    x0, y0, x1, y1 = cells[i]
    w, h = x1 - x0, y1 - y0
    if names[i] != "bathroom" or w * h * DM * DM <= MAX_BATHROOM_M2:
      continue
    other = "bedroom" if rng.random() < 0.7 else "office"
    long_ = max(w, h)
    cut = int(rng.integers(min_side, min_side + 7))
    if len(cells) >= max_rooms or long_ - cut < min_side or min(w, h) * cut * DM * DM > (
        MAX_BATHROOM_M2):
      names[i] = other
      continue
    at_lo = rng.random() < 0.5
    if w >= h:
      c = x0 + cut if at_lo else x1 - cut
      bath, rest = ([x0, y0, c, y1], [c, y0, x1, y1]) if at_lo else ([c, y0, x1, y1],
                                                                     [x0, y0, c, y1])
    else:
      c = y0 + cut if at_lo else y1 - cut
      bath, rest = ([x0, y0, x1, c], [x0, c, x1, y1]) if at_lo else ([x0, c, x1, y1],
                                                                     [x0, y0, x1, c])
    cells[i] = bath
    cells.append(rest)
    names.append(other)
  return np.asarray(cells, np.int64), names


def _shared(a, b):
  """(axis, coord, lo, hi) of the wall segment two partition rectangles share, or None."""
  for axis, (lo_i, hi_i, plo, phi) in ((0, (0, 2, 1, 3)), (1, (1, 3, 0, 2))):
    for p, q in ((a, b), (b, a)):
      if p[hi_i] == q[lo_i]:
        lo, hi = max(p[plo], q[plo]), min(p[phi], q[phi])
        if hi > lo:
          return axis, p[hi_i], lo, hi
  return None


def _connected(rects) -> bool:
  """Whether rooms form one component through walls long enough for a doorway."""
  need = DOOR_W_DM + 2 * DOOR_MARGIN_DM
  parent = list(range(len(rects)))
  for i in range(len(rects)):
    for j in range(i + 1, len(rects)):
      s = _shared(rects[i], rects[j])
      if s is not None and s[3] - s[2] >= need:
        parent[_find(parent, i)] = _find(parent, j)
  return len({_find(parent, i) for i in range(len(rects))}) == 1


def _cut_corners(rng, rects, fixed, k, min_rooms):
  """Removes up to k rooms that sit in a corner of the outline, keeping the rest connected."""
  rects = [list(r) for r in rects]
  fixed_rects = [rects[i] for i in fixed]
  for _ in range(k):
    if len(rects) <= min_rooms:
      break
    a = np.asarray(rects)
    x0, y0, x1, y1 = a[:, 0].min(), a[:, 1].min(), a[:, 2].max(), a[:, 3].max()
    corner = [i for i, r in enumerate(rects) if r not in fixed_rects and
              (r[0] == x0 or r[2] == x1) and (r[1] == y0 or r[3] == y1)]
    for i in rng.permutation(len(corner)) if corner else []:
      rest = rects[:corner[i]] + rects[corner[i] + 1:]
      if _connected(rest):
        rects = rest
        break
  return rects


def _find(parent, i):
  while parent[i] != i:
    parent[i] = parent[parent[i]]
    i = parent[i]
  return i


def _door_graph(rng, cells, types_: list[str], loop_prob: float):
  """Edges (i, j, segment) that get a door: a random spanning tree + optional loops.

  Bathrooms are made leaves where the rest of the plan stays connected without them, since a
  bathroom one must cross to reach another room is implausible.
  """
  need = DOOR_W_DM + 2 * DOOR_MARGIN_DM
  edges = []
  r = len(cells)
  for i in range(r):
    for j in range(i + 1, r):
      s = _shared(cells[i], cells[j])
      if s is not None and s[3] - s[2] >= need:
        edges.append((i, j, s))
  is_bath = [t == "bathroom" for t in types_]
  order = rng.permutation(len(edges))
  # Edges touching a corridor or living room first: hubs get many doors, like real plans.
  hub = {"corridor": 0, "living room": 1}
  def key(k):
    i, j, _ = edges[k]
    return (is_bath[i] or is_bath[j],
            min(hub.get(types_[i], 2), hub.get(types_[j], 2)) + rng.uniform(0, 1.5))
  order = sorted(order, key=key)
  parent = list(range(r))
  chosen, rest, bath_deg = [], [], [0] * r
  for k in order:
    i, j, s = edges[k]
    # A bathroom takes only one door while some other way in remains possible.
    if (is_bath[i] and bath_deg[i]) or (is_bath[j] and bath_deg[j]):
      rest.append(k)
      continue
    a, b = _find(parent, i), _find(parent, j)
    if a != b:
      parent[a] = b
      chosen.append(k)
      bath_deg[i] += is_bath[i]
      bath_deg[j] += is_bath[j]
    else:
      rest.append(k)
  for k in rest:  # fall back: connect what the bathroom rule left apart
    i, j, s = edges[k]
    a, b = _find(parent, i), _find(parent, j)
    if a != b:
      parent[a] = b
      chosen.append(k)
  if len({_find(parent, i) for i in range(r)}) != 1:
    return None
  chosen_set = set(chosen)
  for k in rest:
    i, j, s = edges[k]
    if k not in chosen_set and not (is_bath[i] or is_bath[j]) and rng.random() < loop_prob:
      chosen.append(k)
  return [edges[k] for k in chosen]


def _walls(cells: np.ndarray, doors: list[Door], ceiling: float) -> np.ndarray:
  """[NW, 4] (cx, cy, hx, hy) wall boxes: merged runs of partition edges minus doorways.

  Runs are extended by WALL_T / 2 at ends that meet another wall (covering the junction
  square) but not at a doorway's jamb, so openings keep their full width.
  """
  ox, oy = cells[:, 0].min(), cells[:, 1].min()
  W, H = cells[:, 2].max() - ox, cells[:, 3].max() - oy
  # unit[axis][line, k]: lattice unit k along line `line` is a wall (axis 0: vertical lines).
  unit = [np.zeros((W + 1, H), bool), np.zeros((H + 1, W), bool)]
  door = [np.zeros((W + 1, H), bool), np.zeros((H + 1, W), bool)]
  for x0, y0, x1, y1 in cells - np.array([ox, oy, ox, oy]):
    unit[0][x0, y0:y1] = unit[0][x1, y0:y1] = True
    unit[1][y0, x0:x1] = unit[1][y1, x0:x1] = True
  for d in doors:
    off = oy if d.axis == 0 else ox
    line = d.coord - (ox if d.axis == 0 else oy)
    door[d.axis][line, d.lo - off:d.hi - off] = True
  out = []
  t = WALL_T / 2
  for axis in (0, 1):
    u = unit[axis] & ~door[axis]
    for line in range(u.shape[0]):
      row = np.concatenate([[False], u[line], [False]]).astype(np.int8)
      starts = np.flatnonzero(np.diff(row) == 1)
      ends = np.flatnonzero(np.diff(row) == -1)
      for a, b in zip(starts, ends):
        ea = 0.0 if (a > 0 and door[axis][line, a - 1]) else t
        eb = 0.0 if (b < u.shape[1] and door[axis][line, b]) else t
        lo, hi = a * DM - ea, b * DM + eb
        c_line = (line + (ox if axis == 0 else oy)) * DM
        c_along = (lo + hi) / 2 + (oy if axis == 0 else ox) * DM
        half_along = (hi - lo) / 2
        if axis == 0:
          out.append([c_line, c_along, t, half_along])
        else:
          out.append([c_along, c_line, half_along, t])
  return np.asarray(out, np.float64).reshape(-1, 4)


_WALL_PAINT = np.array([[0.93, 0.92, 0.88], [0.9, 0.88, 0.82], [0.85, 0.87, 0.88],
                        [0.86, 0.9, 0.94], [0.92, 0.88, 0.84], [0.88, 0.92, 0.86]])


def make_floorplan(rng: np.random.Generator, family: types.Family,
                   extent_m: float) -> FloorPlan | None:
  """Samples one floor plan, or None if this draw failed (the caller draws again).

  Args:
    extent_m: side of the ground-truth grid, metres; the plan is centred in it with at least
      MARGIN_M of outside all round.
  """
  cfg = PLAN_CONFIG[family]
  n = int(rng.integers(cfg.rooms[0], cfg.rooms[1] + 1))
  # Area grows with room count so 2-room flats are not 170 m² halls.
  frac = (n - cfg.rooms[0]) / max(1, cfg.rooms[1] - cfg.rooms[0])
  lo, hi = cfg.gross_area
  centre = lo + (hi - lo) * (0.15 + 0.7 * frac)
  area = float(np.clip(centre + rng.uniform(-0.3, 0.3) * (hi - lo), lo, hi))
  aspect = rng.uniform(*cfg.aspect)
  max_side_dm = int((extent_m - 2 * MARGIN_M) / DM) - 1
  W = int(min(max_side_dm, round(np.sqrt(area * aspect) / DM)))
  H = int(min(max_side_dm, round(area / (W * DM) / DM)))
  min_side = cfg.min_side_dm
  if H < min_side or W < min_side:
    return None
  rects: list[list[int]] = []
  fixed: set[int] = set()
  corridor = n >= cfg.corridor_min_rooms and rng.random() < cfg.corridor_prob
  if corridor:
    cw = int(rng.integers(12, 18))
    c0 = int(round(H * rng.uniform(0.35, 0.6))) - cw // 2
    if c0 < min_side or H - c0 - cw < min_side:
      corridor = False
  if corridor:
    end = int(rng.integers(min_side, min_side + 15)) if rng.random() < 0.5 else 0
    span = W - end
    rects = [[0, c0, span, c0 + cw], [0, 0, span, c0], [0, c0 + cw, span, H]]
    if end:
      rects.append([span, 0, W, H])
    fixed = {0}
  else:
    rects = [[0, 0, W, H]]
  # Cut k corner rooms away afterwards so outlines are L- or U-shaped, not always rectangles.
  k_cut = int(rng.integers(0, cfg.max_corner_cuts + 1))
  rects = _bsp(rng, rects, fixed, n + k_cut, min_side)
  rects = _cut_corners(rng, rects, fixed, k_cut, cfg.rooms[0])
  cells = np.asarray(rects, np.int64)
  if rng.random() < 0.5:  # transpose: corridors and long sides run either way
    cells = cells[:, [1, 0, 3, 2]]
  Wt, Ht = cells[:, 2].max(), cells[:, 3].max()
  ext_dm = int(round(extent_m / DM))
  ox, oy = (ext_dm - Wt) // 2, (ext_dm - Ht) // 2
  cells = cells + np.array([ox, oy, ox, oy])
  areas = np.prod(cells[:, 2:] - cells[:, :2], axis=1) * DM * DM
  names = [""] * len(cells)
  if corridor:
    names[0] = "corridor"
  others = [i for i in range(len(cells)) if names[i] == ""]
  for i, t in zip(others, _room_types(rng, areas[others])):
    names[i] = t
  cells, names = _carve_bathrooms(rng, cells, names, cfg.rooms[1], min_side)
  edges = _door_graph(rng, cells, names, cfg.loop_door_prob)
  if edges is None:
    return None
  ceiling = float(np.round(rng.uniform(2.6, 2.8), 2))
  doors = []
  open_types = {"living room", "dining room", "kitchen", "corridor"}
  for i, j, (axis, coord, lo_, hi_) in edges:
    length = hi_ - lo_
    width = DOOR_W_DM
    # Open-plan passages between living spaces are wider than a door.
    if names[i] in open_types and names[j] in open_types and rng.random() < 0.35:
      width = int(rng.integers(DOOR_W_DM, max(DOOR_W_DM + 1,
                                              min(26, length - 2 * DOOR_MARGIN_DM) + 1)))
    p = int(rng.integers(lo_ + DOOR_MARGIN_DM, hi_ - DOOR_MARGIN_DM - width + 1))
    header = float(np.round(rng.uniform(2.0, 2.15), 2))
    doors.append(Door(axis, int(coord), p, p + width, (i, j), header))
  walls = _walls(cells, doors, ceiling)
  wall_rgb = _WALL_PAINT[rng.integers(len(_WALL_PAINT))]
  return FloorPlan(cells=cells, room_type=np.array([catalog.ROOM_ID[t] for t in names]),
                   doors=tuple(doors), walls=walls, ceiling_height=ceiling, wall_rgb=wall_rgb)
