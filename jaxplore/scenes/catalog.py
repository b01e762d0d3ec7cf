"""Room types and the object catalog: sizes, primitive builders, colours and placement rules.

Object category names follow COCO / Matterport3D wording so captions and detectors agree with
the ids. Category ids: 0..4 are the structural ids of `types.py`; object categories follow in
`OBJECTS` order from `types.FIRST_OBJECT_CATEGORY`.

Object local frame (metres): the footprint is the rectangle [-w/2, w/2] x [-d/2, d/2] centred
on the origin, z up from the floor; the object's *back* is at y = -d/2 (it goes against a wall)
and its *front* faces +y. A placed object is rotated by its yaw about +z and translated to its
footprint centre, so its footprint is one oriented rectangle: its collision proxy.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Literal

import numpy as np

from jaxplore.scenes import types

ROOM_TYPES: tuple[str, ...] = (
    "bedroom", "bathroom", "kitchen", "living room", "dining room", "office", "corridor")
ROOM_ID = {name: i for i, name in enumerate(ROOM_TYPES)}

# Room colours for drawings (RGB in [0, 1]), indexed like ROOM_TYPES.
ROOM_COLORS = np.array([
    [0.80, 0.87, 0.97],  # bedroom: pale blue
    [0.80, 0.95, 0.95],  # bathroom: pale cyan
    [0.98, 0.90, 0.78],  # kitchen: pale orange
    [0.90, 0.96, 0.80],  # living room: pale green
    [0.97, 0.85, 0.88],  # dining room: pale pink
    [0.90, 0.86, 0.97],  # office: pale violet
    [0.92, 0.92, 0.88],  # corridor: pale grey
], np.float32)

Rule = Literal["wall", "corner", "center", "bedside", "around_table"]


@dataclasses.dataclass(frozen=True)
class Part:
  """One primitive in the object's local frame (metres).

  kind 'box': centre (x, y, z), half sizes (hx, hy, hz), axis-aligned in the local frame.
  kind 'cyl': centre (x, y, z), radius hx, half height hz (hy unused).
  """
  kind: Literal["box", "cyl"]
  center: tuple[float, float, float]
  half: tuple[float, float, float]
  rgb: tuple[float, float, float]


Builder = Callable[[np.random.Generator, float, float, float, np.ndarray], list[Part]]


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """One object category.

  Attributes:
    name: COCO / Matterport3D style category name.
    size: ((w_lo, w_hi), (d_lo, d_hi), (h_lo, h_hi)) footprint width (local x), depth
      (local y) and height ranges, metres.
    rule: placement rule: 'wall' (back against a wall), 'corner' (against two walls),
      'center' (free-standing with clearance), 'bedside' (next to a bed's head),
      'around_table' (faces a table or desk it belongs to).
    flush: objects that may stand flush against each other (kitchen runs, bathroom fixtures);
      any other pair keeps a walkable gap so no unreachable slivers appear.
    palette: [K, 3] base colours; each instance picks one and jitters it.
    build: (rng, w, d, h, base_rgb) -> parts in the local frame.
    square: width and depth drawn equal (round things).
  """
  name: str
  size: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
  rule: Rule
  flush: bool
  palette: np.ndarray
  build: Builder
  square: bool = False


def _shade(rgb, f: float) -> tuple[float, float, float]:
  return tuple(float(np.clip(c * f, 0.0, 1.0)) for c in rgb)


def _box(x, y, z, hx, hy, hz, rgb) -> Part:
  return Part("box", (x, y, z), (hx, hy, hz), tuple(float(c) for c in rgb))


def _cyl(x, y, z, r, hh, rgb) -> Part:
  return Part("cyl", (x, y, z), (r, r, hh), tuple(float(c) for c in rgb))


def _legs(w, d, h, t, rgb, inset=0.03) -> list[Part]:
  """Four square legs of side 2t under a top at height h."""
  xs, ys = w / 2 - inset - t, d / 2 - inset - t
  return [_box(sx * xs, sy * ys, h / 2, t, t, h / 2, rgb) for sx in (-1, 1) for sy in (-1, 1)]


# ----------------------------------------------------------------------------------------
# Builders. Each returns parts whose union stays inside the footprint and below height h.

def _bed(rng, w, d, h, rgb):
  frame_h, mat_h = 0.28, 0.22
  linen = _shade((0.95, 0.94, 0.9), rng.uniform(0.9, 1.0))
  return [
      _box(0, 0.03, frame_h / 2, w / 2, d / 2 - 0.03, frame_h / 2, rgb),
      _box(0, 0.05, frame_h + mat_h / 2, w / 2 - 0.03, d / 2 - 0.08, mat_h / 2, linen),
      _box(0, -d / 2 + 0.03, h / 2, w / 2, 0.03, h / 2, _shade(rgb, 0.8)),  # headboard
      _box(0, -d / 2 + 0.28, frame_h + mat_h + 0.06, w / 2 - 0.12, 0.15, 0.06, linen),  # pillow
  ]


def _nightstand(rng, w, d, h, rgb):
  return [_box(0, 0, h / 2 - 0.01, w / 2, d / 2, h / 2 - 0.01, rgb),
          _box(0, d / 2 - 0.01, h * 0.7, w / 2 - 0.04, 0.01, h * 0.12, _shade(rgb, 0.8))]


def _wardrobe(rng, w, d, h, rgb):
  parts = [_box(0, -0.01, h / 2, w / 2, d / 2 - 0.01, h / 2, rgb)]
  n = 2 if w < 1.4 else 3
  dw = w / n
  for k in range(n):  # door panels with a visible seam
    parts.append(_box(-w / 2 + dw * (k + 0.5), d / 2 - 0.01, h / 2, dw / 2 - 0.01, 0.01,
                      h / 2 - 0.03, _shade(rgb, 1.1)))
  return parts


def _dresser(rng, w, d, h, rgb):
  parts = [_box(0, 0, h / 2, w / 2, d / 2 - 0.01, h / 2, rgb)]
  for k in range(3):  # drawer fronts
    parts.append(_box(0, d / 2 - 0.005, h * (0.2 + 0.28 * k), w / 2 - 0.03, 0.005, h * 0.12,
                      _shade(rgb, 1.12)))
  return parts


def _table(rng, w, d, h, rgb):
  top = 0.025
  return [_box(0, 0, h - top, w / 2, d / 2, top, rgb)] + _legs(w, d, h - 2 * top, 0.025,
                                                              _shade(rgb, 0.75))


def _chair(rng, w, d, h, rgb):
  seat_h = 0.45
  return ([_box(0, 0, seat_h - 0.02, w / 2, d / 2, 0.02, rgb),
           _box(0, -d / 2 + 0.02, (seat_h + h) / 2, w / 2, 0.02, (h - seat_h) / 2,
                _shade(rgb, 0.9))] + _legs(w, d, seat_h - 0.04, 0.015, _shade(rgb, 0.6), 0.01))


def _bookshelf(rng, w, d, h, rgb):
  t = 0.02
  parts = [_box(-w / 2 + t, 0, h / 2, t, d / 2, h / 2, rgb),
           _box(w / 2 - t, 0, h / 2, t, d / 2, h / 2, rgb),
           _box(0, -d / 2 + t / 2, h / 2, w / 2 - 2 * t, t / 2, h / 2, _shade(rgb, 0.8))]
  n = int(np.clip(round(h / 0.35), 3, 6))
  for k in range(n + 1):
    parts.append(_box(0, 0, t + k * (h - 2 * t) / n, w / 2 - 2 * t, d / 2, t, rgb))
  for k in range(n):  # a row of books on each shelf: one coloured slab, a bit shallower
    book = _shade(rng.uniform(0.2, 0.9, 3), 1.0)
    bh = rng.uniform(0.15, 0.25)
    parts.append(_box(0, -0.02, 2 * t + k * (h - 2 * t) / n + bh / 2, w / 2 - 3 * t,
                      d / 2 - 0.04, bh / 2, book))
  return parts


def _lamp(rng, w, d, h, rgb):
  r = w / 2
  shade_h = 0.3
  return [_cyl(0, 0, 0.02, r * 0.6, 0.02, (0.2, 0.2, 0.2)),
          _cyl(0, 0, (h - shade_h) / 2, 0.015, (h - shade_h) / 2, (0.3, 0.3, 0.3)),
          _cyl(0, 0, h - shade_h / 2, r, shade_h / 2, rgb)]


def _sofa(rng, w, d, h, rgb, arm=0.15):
  seat_h, back_t = 0.42, 0.18
  return [
      _box(0, 0.02, 0.1, w / 2 - 0.02, d / 2 - 0.02, 0.1, _shade(rgb, 0.7)),  # plinth
      _box(0, back_t / 2, (seat_h + 0.2) / 2, w / 2 - arm, d / 2 - back_t / 2,
           (seat_h - 0.2) / 2 + 0.1, rgb),  # seat cushions
      _box(0, -d / 2 + back_t / 2, h / 2, w / 2, back_t / 2, h / 2, _shade(rgb, 0.9)),
      _box(-w / 2 + arm / 2, 0, 0.31, arm / 2, d / 2, 0.31, _shade(rgb, 0.85)),
      _box(w / 2 - arm / 2, 0, 0.31, arm / 2, d / 2, 0.31, _shade(rgb, 0.85)),
  ]


def _armchair(rng, w, d, h, rgb):
  return _sofa(rng, w, d, h, rgb, arm=0.13)


def _tv(rng, w, d, h, rgb):
  stand_h = rng.uniform(0.4, 0.5)
  screen_w = min(w - 0.1, (h - stand_h - 0.05) * 16 / 9)
  screen_h = screen_w * 9 / 16
  return [_box(0, 0, stand_h / 2, w / 2, d / 2, stand_h / 2, rgb),  # TV stand
          _box(0, -0.05, stand_h + 0.02, 0.12, 0.08, 0.02, (0.1, 0.1, 0.1)),  # foot
          _box(0, -0.05, stand_h + 0.04 + screen_h / 2, screen_w / 2, 0.025, screen_h / 2,
               (0.05, 0.05, 0.06))]


def _plant(rng, w, d, h, rgb):
  r = w / 2
  pot_h = min(0.4, 0.35 * h)
  pot = _shade((0.65, 0.35, 0.2) if rng.random() < 0.6 else (0.85, 0.85, 0.82),
               rng.uniform(0.85, 1.1))
  return [_cyl(0, 0, pot_h / 2, r * 0.6, pot_h / 2, pot),
          _cyl(0, 0, (pot_h + h) / 2, r, (h - pot_h) / 2, rgb)]


def _counter(rng, w, d, h, rgb):
  top = _shade(rng.choice([[0.9, 0.9, 0.88], [0.25, 0.25, 0.27], [0.7, 0.6, 0.5]]), 1.0)
  return [_box(0, -0.02, (h - 0.04) / 2, w / 2, d / 2 - 0.02, (h - 0.04) / 2, rgb),
          _box(0, 0, h - 0.02, w / 2, d / 2, 0.02, top)]


def _sink(rng, w, d, h, rgb):
  top = (0.93, 0.93, 0.92)
  return [_box(0, -0.02, (h - 0.1) / 2, w / 2 - 0.02, d / 2 - 0.02, (h - 0.1) / 2, rgb),
          _box(0, 0, h - 0.05, w / 2, d / 2, 0.05, top),
          _box(0, 0.02, h - 0.04, w / 2 - 0.12, d / 2 - 0.12, 0.045, (0.75, 0.78, 0.8)),
          _cyl(0, -d / 2 + 0.06, h + 0.1, 0.015, 0.1, (0.7, 0.7, 0.72))]


def _fridge(rng, w, d, h, rgb):
  return [_box(0, 0, h / 2, w / 2, d / 2, h / 2, rgb),
          _box(0, d / 2 - 0.003, h * 0.62, w / 2 - 0.01, 0.003, 0.004, _shade(rgb, 0.6)),
          _box(w / 2 - 0.06, d / 2 - 0.015, h * 0.75, 0.01, 0.015, 0.15, (0.6, 0.6, 0.6)),
          _box(w / 2 - 0.06, d / 2 - 0.015, h * 0.45, 0.01, 0.015, 0.12, (0.6, 0.6, 0.6))]


def _oven(rng, w, d, h, rgb):
  return [_box(0, 0, h / 2 - 0.01, w / 2, d / 2, h / 2 - 0.01, rgb),
          _box(0, d / 2 - 0.005, h * 0.42, w / 2 - 0.08, 0.005, h * 0.2, (0.05, 0.05, 0.05)),
          _box(0, 0, h - 0.005, w / 2 - 0.02, d / 2 - 0.02, 0.005, (0.1, 0.1, 0.1))]


def _microwave(rng, w, d, h, rgb):
  cart = (0.3, 0.3, 0.32)
  cart_h = h - 0.3
  return ([_box(0, 0, cart_h - 0.015, w / 2, d / 2, 0.015, cart),
           _box(0, 0, 0.15, w / 2 - 0.03, d / 2 - 0.03, 0.01, cart)]
          + _legs(w, d, cart_h - 0.03, 0.012, cart, 0.0)
          + [_box(0, 0, cart_h + 0.15, w / 2 - 0.02, d / 2 - 0.04, 0.15, rgb),
             _box(-0.05, d / 2 - 0.04, cart_h + 0.15, w / 2 - 0.15, 0.004, 0.1, (0.05,) * 3)])


def _toilet(rng, w, d, h, rgb):
  return [_box(0, -d / 2 + 0.1, h * 0.7, w / 2, 0.1, h * 0.3, rgb),  # tank
          _box(0, -d / 2 + 0.1, h * 0.2, w * 0.25, 0.1, h * 0.2, rgb),  # pedestal
          _cyl(0, 0.08, 0.2, min(w / 2, d / 2 - 0.1), 0.2, rgb)]  # bowl


def _bathtub(rng, w, d, h, rgb):
  t = 0.07
  return [_box(0, 0, 0.05, w / 2, d / 2, 0.05, rgb),
          _box(-w / 2 + t / 2, 0, h / 2, t / 2, d / 2, h / 2, rgb),
          _box(w / 2 - t / 2, 0, h / 2, t / 2, d / 2, h / 2, rgb),
          _box(0, -d / 2 + t / 2, h / 2, w / 2 - t, t / 2, h / 2, rgb),
          _box(0, d / 2 - t / 2, h / 2, w / 2 - t, t / 2, h / 2, _shade(rgb, 0.95))]


def _shower(rng, w, d, h, rgb):
  glass = (0.75, 0.85, 0.9)
  return [_box(0, 0, 0.04, w / 2, d / 2, 0.04, rgb),
          _box(w / 2 - 0.005, 0, h / 2, 0.005, d / 2, h / 2, glass),
          _box(0, d / 2 - 0.005, h / 2, w / 2, 0.005, h / 2, glass),
          _cyl(-w / 2 + 0.05, -d / 2 + 0.05, h * 0.5, 0.012, h * 0.45, (0.7, 0.7, 0.72))]


def _washer(rng, w, d, h, rgb):
  return [_box(0, 0, h / 2, w / 2, d / 2, h / 2, rgb),
          _box(0, d / 2 - 0.005, h * 0.5, 0.17, 0.005, 0.17, (0.25, 0.3, 0.35)),
          _box(0, d / 2 - 0.005, h * 0.9, w / 2 - 0.03, 0.005, 0.04, (0.4, 0.4, 0.42))]


def _stool(rng, w, d, h, rgb):
  return [_cyl(0, 0, h - 0.03, w / 2, 0.03, rgb),
          _cyl(0, 0, (h - 0.06) / 2, 0.03, (h - 0.06) / 2, (0.5, 0.5, 0.52)),
          _cyl(0, 0, 0.01, w / 2 * 0.8, 0.01, (0.5, 0.5, 0.52))]


def _cabinet(rng, w, d, h, rgb):
  return [_box(0, -0.01, h / 2, w / 2, d / 2 - 0.01, h / 2, rgb),
          _box(-w / 4, d / 2 - 0.01, h / 2, w / 4 - 0.01, 0.01, h / 2 - 0.03, _shade(rgb, 1.1)),
          _box(w / 4, d / 2 - 0.01, h / 2, w / 4 - 0.01, 0.01, h / 2 - 0.03, _shade(rgb, 1.1))]


def _mirror(rng, w, d, h, rgb):
  return [_box(0, 0, 0.02, w / 2, d / 2, 0.02, rgb),
          _box(0, -d / 2 + 0.03, h / 2, w / 2, 0.03, h / 2, rgb),
          _box(0, -d / 2 + 0.065, h / 2 + 0.05, w / 2 - 0.04, 0.005, h / 2 - 0.1,
               (0.8, 0.88, 0.92))]


def _trash_can(rng, w, d, h, rgb):
  return [_cyl(0, 0, h / 2, w / 2, h / 2, rgb)]


def _fireplace(rng, w, d, h, rgb):
  return [_box(0, 0, h / 2, w / 2 - 0.05, d / 2 - 0.02, h / 2, rgb),
          _box(0, d / 2 - 0.02, h * 0.35, w * 0.25, 0.02, h * 0.25, (0.08, 0.06, 0.05)),
          _box(0, 0, h - 0.03, w / 2, d / 2, 0.03, _shade(rgb, 0.8))]  # mantel


def _piano(rng, w, d, h, rgb):
  return [_box(0, -0.1, h / 2, w / 2, d / 2 - 0.1, h / 2, rgb),
          _box(0, d / 2 - 0.1, 0.72, w / 2 - 0.05, 0.1, 0.03, (0.95, 0.95, 0.93)),  # keys
          _box(-w / 2 + 0.04, d / 2 - 0.1, 0.36, 0.03, 0.1, 0.36, rgb),
          _box(w / 2 - 0.04, d / 2 - 0.1, 0.36, 0.03, 0.1, 0.36, rgb)]


def _coat_rack(rng, w, d, h, rgb):
  return [_cyl(0, 0, 0.015, w / 2, 0.015, rgb),
          _cyl(0, 0, h / 2, 0.02, h / 2, rgb),
          _cyl(0, 0, h - 0.25, w / 2 * 0.7, 0.15, _shade(rng.uniform(0.2, 0.7, 3), 1.0))]


def _pal(*rgbs) -> np.ndarray:
  return np.array(rgbs, np.float32)


_WOOD = _pal([0.55, 0.38, 0.24], [0.72, 0.55, 0.38], [0.35, 0.24, 0.16], [0.85, 0.75, 0.6],
             [0.95, 0.95, 0.93], [0.25, 0.25, 0.27])
_FABRIC = _pal([0.45, 0.5, 0.6], [0.6, 0.55, 0.5], [0.3, 0.35, 0.3], [0.7, 0.3, 0.25],
               [0.2, 0.25, 0.4], [0.8, 0.78, 0.72], [0.35, 0.35, 0.37])
_WHITE = _pal([0.96, 0.96, 0.96], [0.92, 0.93, 0.95], [0.9, 0.88, 0.85])
_APPLIANCE = _pal([0.93, 0.93, 0.93], [0.7, 0.71, 0.73], [0.2, 0.2, 0.22])
_KITCHEN = _pal([0.95, 0.95, 0.93], [0.45, 0.55, 0.5], [0.3, 0.35, 0.45], [0.72, 0.55, 0.38],
                [0.25, 0.25, 0.27])
_GREEN = _pal([0.25, 0.5, 0.2], [0.2, 0.4, 0.15], [0.35, 0.6, 0.3], [0.3, 0.45, 0.25])
_SHADE = _pal([0.95, 0.92, 0.8], [0.9, 0.85, 0.75], [0.3, 0.3, 0.3], [0.8, 0.7, 0.5])

OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("bed", ((0.9, 1.8), (1.95, 2.15), (0.9, 1.2)), "wall", False, _WOOD, _bed),
    ObjectSpec("nightstand", ((0.4, 0.55), (0.35, 0.45), (0.45, 0.6)), "bedside", False, _WOOD,
               _nightstand),
    ObjectSpec("wardrobe", ((0.8, 2.0), (0.55, 0.65), (1.8, 2.2)), "wall", True, _WOOD,
               _wardrobe),
    ObjectSpec("dresser", ((0.8, 1.4), (0.4, 0.55), (0.7, 1.0)), "wall", True, _WOOD, _dresser),
    ObjectSpec("desk", ((1.0, 1.6), (0.55, 0.8), (0.72, 0.76)), "wall", False, _WOOD, _table),
    ObjectSpec("chair", ((0.42, 0.5), (0.42, 0.52), (0.8, 1.0)), "around_table", False,
               _WOOD, _chair),
    ObjectSpec("bookshelf", ((0.6, 1.2), (0.28, 0.4), (1.2, 2.0)), "wall", True, _WOOD,
               _bookshelf),
    ObjectSpec("lamp", ((0.3, 0.45), (0.3, 0.45), (1.4, 1.8)), "corner", False, _SHADE, _lamp,
               square=True),
    ObjectSpec("couch", ((1.6, 2.4), (0.8, 0.95), (0.75, 0.9)), "wall", False, _FABRIC, _sofa),
    ObjectSpec("armchair", ((0.7, 0.9), (0.7, 0.9), (0.75, 0.95)), "corner", False, _FABRIC,
               _armchair),
    ObjectSpec("coffee table", ((0.8, 1.2), (0.5, 0.7), (0.4, 0.48)), "center", False, _WOOD,
               _table),
    ObjectSpec("tv", ((1.0, 1.8), (0.35, 0.5), (1.0, 1.4)), "wall", True, _WOOD, _tv),
    ObjectSpec("potted plant", ((0.3, 0.6), (0.3, 0.6), (0.6, 1.5)), "corner", False, _GREEN,
               _plant, square=True),
    ObjectSpec("dining table", ((1.2, 2.0), (0.8, 1.0), (0.74, 0.78)), "center", False, _WOOD,
               _table),
    ObjectSpec("counter", ((1.2, 2.6), (0.6, 0.65), (0.88, 0.92)), "wall", True, _KITCHEN,
               _counter),
    ObjectSpec("sink", ((0.6, 1.0), (0.45, 0.6), (0.85, 0.9)), "wall", True, _KITCHEN, _sink),
    ObjectSpec("refrigerator", ((0.6, 0.9), (0.65, 0.75), (1.7, 1.9)), "wall", True,
               _APPLIANCE, _fridge),
    ObjectSpec("oven", ((0.6, 0.76), (0.6, 0.65), (0.88, 0.92)), "wall", True, _APPLIANCE,
               _oven),
    ObjectSpec("microwave", ((0.5, 0.6), (0.4, 0.45), (1.0, 1.1)), "wall", True, _APPLIANCE,
               _microwave),
    ObjectSpec("toilet", ((0.38, 0.45), (0.65, 0.75), (0.75, 0.8)), "wall", True, _WHITE,
               _toilet),
    ObjectSpec("bathtub", ((1.5, 1.8), (0.7, 0.8), (0.55, 0.6)), "corner", True, _WHITE,
               _bathtub),
    ObjectSpec("shower", ((0.8, 1.0), (0.8, 1.0), (1.95, 2.05)), "corner", True, _WHITE,
               _shower),
    ObjectSpec("washing machine", ((0.6, 0.6), (0.55, 0.62), (0.85, 0.88)), "wall", True,
               _APPLIANCE, _washer),
    ObjectSpec("stool", ((0.35, 0.45), (0.35, 0.45), (0.45, 0.75)), "wall", False, _FABRIC,
               _stool, square=True),
    ObjectSpec("cabinet", ((0.6, 1.2), (0.4, 0.5), (0.8, 1.2)), "wall", True, _WOOD, _cabinet),
    ObjectSpec("mirror", ((0.4, 0.6), (0.15, 0.2), (1.4, 1.7)), "wall", True, _WOOD, _mirror),
    ObjectSpec("trash can", ((0.25, 0.35), (0.25, 0.35), (0.4, 0.6)), "corner", False,
               _APPLIANCE, _trash_can, square=True),
    ObjectSpec("fireplace", ((1.2, 1.6), (0.4, 0.5), (1.05, 1.2)), "wall", False,
               _pal([0.75, 0.72, 0.68], [0.6, 0.35, 0.3], [0.9, 0.9, 0.88]), _fireplace),
    ObjectSpec("piano", ((1.4, 1.5), (0.55, 0.62), (1.15, 1.3)), "wall", False,
               _pal([0.08, 0.07, 0.07], [0.35, 0.22, 0.15]), _piano),
    ObjectSpec("coat rack", ((0.4, 0.5), (0.4, 0.5), (1.7, 1.85)), "corner", False,
               _pal([0.35, 0.24, 0.16], [0.2, 0.2, 0.2]), _coat_rack, square=True),
)

CATEGORY_NAMES: list[str] = (["void", "wall", "floor", "ceiling", "door frame"]
                             + [o.name for o in OBJECTS])
CATEGORY_ID: dict[str, int] = {name: i for i, name in enumerate(CATEGORY_NAMES)}
NUM_CATEGORIES = len(CATEGORY_NAMES)
assert CATEGORY_ID["bed"] == types.FIRST_OBJECT_CATEGORY
assert CATEGORY_ID["door frame"] == types.CATEGORY_DOOR_FRAME


def object_spec(category: int) -> ObjectSpec:
  """The spec of an object category id (>= FIRST_OBJECT_CATEGORY)."""
  return OBJECTS[category - types.FIRST_OBJECT_CATEGORY]


def _semantic_colors() -> np.ndarray:
  """[NUM_CATEGORIES, 3] float32 fixed distinct colours for semantic visualisation.

  Structural ids get fixed colours; objects are spread round the hue circle with the golden
  ratio so neighbouring ids differ strongly, at two alternating value levels.
  """
  import colorsys
  cols = [(0.0, 0.0, 0.0), (0.35, 0.35, 0.35), (0.85, 0.85, 0.8), (0.7, 0.75, 0.8),
          (0.55, 0.45, 0.35)]
  for k in range(len(OBJECTS)):
    hue = (k * 0.618033988749895) % 1.0
    cols.append(colorsys.hsv_to_rgb(hue, 0.75, 0.95 if k % 2 == 0 else 0.7))
  return np.array(cols, np.float32)


SEMANTIC_COLORS: np.ndarray = _semantic_colors()


@dataclasses.dataclass(frozen=True)
class Slot:
  """What a room type wants: `count` (lo, hi) instances of `name` with probability `prob`.

  `children` are placed relative to each instance (chairs round a table, nightstands by a bed),
  as (child name, probability, (lo, hi)).
  """
  name: str
  prob: float
  count: tuple[int, int] = (1, 1)
  children: tuple[tuple[str, float, tuple[int, int]], ...] = ()


_CHAIRS = (("chair", 1.0, (2, 8)),)
_DESK_CHAIR = (("chair", 0.9, (1, 1)),)

# What each room type holds, in placement order (big, constrained things first).
ROOM_CONTENTS: dict[str, tuple[Slot, ...]] = {
    "bedroom": (Slot("bed", 1.0, children=(("nightstand", 0.85, (1, 2)),)),
                Slot("wardrobe", 0.8), Slot("dresser", 0.45),
                Slot("desk", 0.3, children=_DESK_CHAIR), Slot("tv", 0.15),
                Slot("mirror", 0.3), Slot("bookshelf", 0.2), Slot("armchair", 0.2),
                Slot("lamp", 0.4), Slot("potted plant", 0.3)),
    "bathroom": (Slot("bathtub", 0.55), Slot("shower", 0.5), Slot("toilet", 1.0),
                 Slot("sink", 1.0), Slot("washing machine", 0.3), Slot("cabinet", 0.3),
                 Slot("mirror", 0.2), Slot("trash can", 0.5)),
    "kitchen": (Slot("refrigerator", 1.0), Slot("counter", 1.0, (1, 2)), Slot("oven", 0.9),
                Slot("sink", 0.8), Slot("microwave", 0.5), Slot("washing machine", 0.2),
                Slot("cabinet", 0.3), Slot("dining table", 0.35, children=_CHAIRS),
                Slot("stool", 0.4, (1, 3)), Slot("trash can", 0.6),
                Slot("potted plant", 0.2)),
    "living room": (Slot("couch", 1.0), Slot("tv", 0.85), Slot("coffee table", 0.8),
                    Slot("armchair", 0.7, (1, 2)), Slot("bookshelf", 0.5, (1, 2)),
                    Slot("fireplace", 0.2), Slot("piano", 0.1), Slot("cabinet", 0.4),
                    Slot("dining table", 0.2, children=_CHAIRS), Slot("lamp", 0.6),
                    Slot("potted plant", 0.7, (1, 2))),
    "dining room": (Slot("dining table", 1.0, children=_CHAIRS), Slot("cabinet", 0.6),
                    Slot("bookshelf", 0.2), Slot("lamp", 0.3), Slot("potted plant", 0.5, (1, 2))),
    "office": (Slot("desk", 1.0, (1, 2), children=_DESK_CHAIR), Slot("bookshelf", 0.8, (1, 2)),
               Slot("cabinet", 0.5), Slot("couch", 0.15), Slot("armchair", 0.3),
               Slot("trash can", 0.5), Slot("lamp", 0.4), Slot("potted plant", 0.4)),
    "corridor": (Slot("cabinet", 0.3), Slot("mirror", 0.3), Slot("coat rack", 0.3),
                 Slot("potted plant", 0.4, (1, 2))),
}
assert set(ROOM_CONTENTS) == set(ROOM_TYPES)


def room_types_of(name: str) -> tuple[str, ...]:
  """Room types an object category goes in (derived from ROOM_CONTENTS)."""
  out = []
  for room, slots in ROOM_CONTENTS.items():
    names = {s.name for s in slots} | {c[0] for s in slots for c in s.children}
    if name in names:
      out.append(room)
  return tuple(out)


def build_object(rng: np.random.Generator, category: int, max_size=None):
  """Samples one instance of `category`: (w, d, h) metres, parts in the local frame.

  Args:
    max_size: optional (w_max, d_max) cap on the footprint, metres (tight rooms).
  Returns:
    (w, d, h, parts) or None when the category cannot fit `max_size`.
  """
  spec = object_spec(category)
  (wl, wh), (dl, dh), (hl, hh) = spec.size
  if max_size is not None:
    wh, dh = min(wh, max_size[0]), min(dh, max_size[1])
    if wh < wl or dh < dl:
      return None
  w = float(rng.uniform(wl, wh))
  d = w if spec.square else float(rng.uniform(dl, dh))
  if spec.square and d > dh:
    return None
  h = float(rng.uniform(hl, hh))
  base = spec.palette[rng.integers(len(spec.palette))]
  rgb = np.clip(base + rng.uniform(-0.05, 0.05, 3), 0.0, 1.0)
  return w, d, h, spec.build(rng, w, d, h, rgb)
