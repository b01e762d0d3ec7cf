"""Checks at the sim's edge: config numbers, argument shapes, one apartment vs a batch.

Shapes are static under `jax.jit` and `jax.vmap`, so the shape checks run at trace time too
and cost nothing per step; value checks (NaN, out-of-range actions) cannot raise inside jit
and are rules of the functions they guard instead (see env.py and render.py).
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from jaxplore.scenes import types

BATCH_HINT = "for a batch use sim.wrappers.Batched / jax.vmap"

# Per-apartment shape of every Scene field: a symbol names a slot count shared by the fields
# that use it (types.Capacity), an int is a fixed size.
SCENE_SHAPES: dict[str, tuple] = {
    "box_center": ("NB", 3), "box_half": ("NB", 3), "box_yaw": ("NB",), "box_rgb": ("NB", 3),
    "box_category": ("NB",), "box_instance": ("NB",),
    "cyl_center": ("NC", 3), "cyl_radius": ("NC",), "cyl_half_height": ("NC",),
    "cyl_rgb": ("NC", 3), "cyl_category": ("NC",), "cyl_instance": ("NC",),
    "obstacle_center": ("NO", 2), "obstacle_half": ("NO", 2), "obstacle_yaw": ("NO",),
    "occupancy": ("G", "G"), "room_index": ("G", "G"), "room_type": ("NR",),
    "room_bounds": ("NR", 4), "instance_category": ("NI",), "instance_room": ("NI",),
    "start_pose": ("NS", 3), "num_rooms": (), "num_instances": (), "free_area": (),
    "ceiling_height": (),
}


def finite_numbers(config, name: str) -> None:
  """Refuses, naming the field, any number field of a config dataclass that is not a finite
  real number (NaN, inf, a bool, a string); int-typed fields must be ints.

  Nested dataclasses (EnvConfig.camera) are left to their own checks.
  """
  for f in dataclasses.fields(config):
    value = getattr(config, f.name)
    if dataclasses.is_dataclass(value):
      continue
    wants_int = f.type in (int, "int")
    ok_type = (isinstance(value, numbers.Integral) if wants_int else
               isinstance(value, numbers.Real))
    if isinstance(value, (bool, np.bool_)) or not ok_type:
      kind = "an int" if wants_int else "a real number"
      raise ValueError(f"{name}.{f.name}={value!r} must be {kind}, got {type(value).__name__}")
    if not math.isfinite(float(value)):
      raise ValueError(f"{name}.{f.name}={value!r} must be finite")


def shape(x, expected: tuple, arg: str, where: str) -> None:
  """Raises ValueError naming `arg`, the expected and the given shape, unless x has it."""
  got = tuple(np.shape(x))
  if got != tuple(expected):
    raise ValueError(f"{where}: {arg} must have shape {tuple(expected)}, got {got}"
                     + (f"; {BATCH_HINT}" if len(got) > len(expected) else ""))


def scene(s, where: str) -> None:
  """Checks that `s` is ONE apartment: a types.Scene whose fields have the per-apartment
  shapes of SCENE_SHAPES, with one slot count per symbol across fields.

  Raises:
    TypeError: not a Scene.
    ValueError: naming the field, the shape expected and the shape got; a batch of scenes
      (every field with one extra leading axis) gets the Batched / vmap hint.
  """
  if not isinstance(s, types.Scene):
    raise TypeError(f"{where}: scene must be a jaxplore.scenes.types.Scene, got "
                    f"{type(s).__name__}")
  shapes = {k: tuple(np.shape(getattr(s, k))) for k in SCENE_SHAPES}
  extra = {len(shapes[k]) - len(v) for k, v in SCENE_SHAPES.items()}
  if extra == {1} and len({shapes[k][0] for k in shapes}) == 1:
    raise ValueError(f"{where}: scene has a leading batch axis of {shapes['occupancy'][0]} "
                     f"(occupancy {shapes['occupancy']}); this function takes ONE apartment "
                     f"(occupancy [G, G]); {BATCH_HINT}")
  sizes: dict[str, tuple[int, str]] = {}
  for k, spec in SCENE_SHAPES.items():
    got = shapes[k]
    ok = len(got) == len(spec)
    for dim, want in zip(got, spec) if ok else ():
      if isinstance(want, int):
        ok &= dim == want
      elif want in sizes:
        ok &= dim == sizes[want][0]
      else:
        sizes[want] = (dim, k)
    if not ok:
      expect = "[" + ", ".join(str(w) for w in spec) + "]"
      known = ", ".join(f"{w}={sizes[w][0]} (from {sizes[w][1]})" for w in spec
                        if isinstance(w, str) and w in sizes and sizes[w][1] != k)
      raise ValueError(f"{where}: scene.{k} must have shape {expect}"
                       + (f" with {known}" if known else "") + f" (one apartment), got {got}"
                       + (f"; {BATCH_HINT}" if len(got) > len(spec) else ""))
