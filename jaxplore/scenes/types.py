"""The scene contract: a procedurally generated apartment as a fixed-capacity pytree.

Every apartment of a family has the same array shapes (DESIGN.md decision 1), so a batch of
*different* apartments is one compiled program and changing apartments never recompiles.
Unused slots are *parked*: moved far below the floor (z = PARK_Z) with zero size, category 0
and instance 0, so they are never hit by a ray and never touch the robot.

Gap contract: no two obstacle rectangles leave an open gap of 0.2-0.5 m (furnish.NARROW_MAX
to furnish.WALK_GAP) between them. The robot (0.36 m wide) pushed into such a slot sinks
2-8 cm into both sides and stays wedged (sim/mjcf.py); the simulator's bound of 1 cm on
footprint penetration (sim/fuzz.py) holds only for scenes that keep it, hand-made ones too.

Coordinates: world frame, metres; x, y horizontal, z up; yaw in radians, counter-clockwise
about +z from +x. The apartment lies in [0, grid_size * cell_size]² (the ground-truth grid's
extent); the floor is the plane z = 0 and the ceiling z = ceiling_height.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import numpy as np
from flax import struct

Family = Literal["small", "large"]
Split = Literal["train", "val", "test"]

CELL_SIZE = 0.05  # metres per ground-truth grid cell (the paper's 5 cm)
PARK_Z = -100.0   # z of parked (unused) slots, metres

# Structural category ids; object categories follow from FIRST_OBJECT_CATEGORY in catalog order.
CATEGORY_VOID = 0      # no hit / parked slot
CATEGORY_WALL = 1
CATEGORY_FLOOR = 2
CATEGORY_CEILING = 3
CATEGORY_DOOR_FRAME = 4
FIRST_OBJECT_CATEGORY = 5

# Occupancy grid values (uint8).
OCC_OUTSIDE = 0   # outside the apartment (beyond the outer walls)
OCC_FREE = 1      # inside, floor with nothing on it
OCC_OBSTACLE = 2  # a wall or an object's footprint


@dataclasses.dataclass(frozen=True)
class Capacity:
  """Slot counts of one family: the fixed shapes of its Scene arrays."""
  num_boxes: int        # rendered boxes (walls, door frames, object parts)
  num_cylinders: int    # rendered upright cylinders (object parts)
  num_obstacles: int    # collision proxies: oriented 2-D rectangles, floor to ceiling
  num_instances: int    # object instances, id 0 reserved for "no object"
  num_rooms: int
  num_starts: int       # candidate start poses
  grid_size: int        # ground-truth grid is grid_size x grid_size cells of CELL_SIZE


CAPACITY: dict[str, Capacity] = {
    "small": Capacity(num_boxes=384, num_cylinders=64, num_obstacles=192, num_instances=96,
                      num_rooms=8, num_starts=32, grid_size=512),
    "large": Capacity(num_boxes=1536, num_cylinders=256, num_obstacles=768, num_instances=384,
                      num_rooms=24, num_starts=32, grid_size=1024),
}


@struct.dataclass
class Scene:
  """One apartment. All arrays are numpy on the host and jax.Array once on device.

  Leading batch axis B is added by `stack_scenes`; shapes below are for one apartment.

  Attributes:
    box_center: [NB, 3] float32, box centre, metres.
    box_half: [NB, 3] float32, half-sizes along the box's own x, y, z axes, metres.
    box_yaw: [NB] float32, rotation about +z, radians.
    box_rgb: [NB, 3] float32 albedo in [0, 1].
    box_category: [NB] int32 category id (0 void, 1 wall, 4 door frame, >= 5 objects).
    box_instance: [NB] int32 object instance id (0 for walls, frames and parked slots).
    cyl_center: [NC, 3] float32 centre of an upright (z-axis) cylinder, metres.
    cyl_radius: [NC] float32, metres.
    cyl_half_height: [NC] float32, metres.
    cyl_rgb, cyl_category, cyl_instance: as for boxes.
    obstacle_center: [NO, 2] float32 xy centre of a collision rectangle, metres.
    obstacle_half: [NO, 2] float32 half-sizes, metres (parked: centre far away, half 0).
    obstacle_yaw: [NO] float32 radians.
    occupancy: [G, G] uint8, OCC_* values; cell [i, j] covers x in [j, j+1)*CELL_SIZE,
      y in [i, i+1)*CELL_SIZE (row = y, column = x).
    room_index: [G, G] int8, index of the room covering the cell, -1 outside / in walls.
    room_type: [NR] int32 index into catalog.ROOM_TYPES, -1 for unused room slots.
    room_bounds: [NR, 4] float32 (x0, y0, x1, y1) of each room's floor rectangle, metres.
    instance_category: [NI] int32 category of each instance id (0 for unused ids).
    instance_room: [NI] int32 room index of each instance id (-1 unused).
    start_pose: [NS, 3] float32 (x, y, yaw) start poses in free space with >= 0.3 m clearance.
    num_rooms, num_instances: [] int32 counts actually used.
    free_area: [] float32 free-floor area, m² (OCC_FREE cells x CELL_SIZE²).
    ceiling_height: [] float32 metres.
  """
  box_center: jax.Array
  box_half: jax.Array
  box_yaw: jax.Array
  box_rgb: jax.Array
  box_category: jax.Array
  box_instance: jax.Array
  cyl_center: jax.Array
  cyl_radius: jax.Array
  cyl_half_height: jax.Array
  cyl_rgb: jax.Array
  cyl_category: jax.Array
  cyl_instance: jax.Array
  obstacle_center: jax.Array
  obstacle_half: jax.Array
  obstacle_yaw: jax.Array
  occupancy: jax.Array
  room_index: jax.Array
  room_type: jax.Array
  room_bounds: jax.Array
  instance_category: jax.Array
  instance_room: jax.Array
  start_pose: jax.Array
  num_rooms: jax.Array
  num_instances: jax.Array
  free_area: jax.Array
  ceiling_height: jax.Array


def stack_scenes(scenes: list[Scene]) -> Scene:
  """Stacks same-family scenes into one Scene with a leading batch axis [B, ...] (numpy)."""
  if not scenes:
    raise ValueError("stack_scenes needs at least one scene")
  return jax.tree.map(lambda *xs: np.stack(xs), *scenes)


# Fill value of each slot array's unused entries (module docstring: parked slots). Centres
# not listed are filled with 0; box and cylinder centres are parked below the floor.
_PAD = {"box_center": None, "cyl_center": None, "obstacle_center": -1000.0, "occupancy":
        OCC_OUTSIDE, "room_index": -1, "room_type": -1, "instance_room": -1}


def pad_scene(scene: Scene, capacity: Capacity) -> Scene:
  """One apartment (numpy) re-slotted into a larger family's capacity: the extra slots are
  parked, the grid grows at its far edges with OCC_OUTSIDE (world coordinates unchanged), so
  the geometry, the renderer's picture and the physics are those of the original. Lets
  apartments of both families share one compiled program (tests/sim/test_fuzz.py).

  Raises:
    ValueError: naming the slot kind, where the capacity is smaller than the scene's.
  """
  want = {"box": capacity.num_boxes, "cyl": capacity.num_cylinders,
          "obstacle": capacity.num_obstacles, "instance": capacity.num_instances,
          "room": capacity.num_rooms, "grid": capacity.grid_size}
  have = {"box": scene.box_center.shape[0], "cyl": scene.cyl_center.shape[0],
          "obstacle": scene.obstacle_center.shape[0], "instance": scene.instance_category.shape[0],
          "room": scene.room_type.shape[0], "grid": scene.occupancy.shape[0]}
  if scene.start_pose.shape[0] != capacity.num_starts:
    raise ValueError(f"pad_scene: start poses {scene.start_pose.shape[0]} != capacity's "
                     f"{capacity.num_starts} (start poses are not slots: they cannot be padded)")
  for k in want:
    if want[k] < have[k]:
      raise ValueError(f"pad_scene: the capacity has {want[k]} {k} slots, the scene {have[k]}")
  out = {}
  for name, value in vars(scene).items():
    value = np.asarray(value)
    kind = ("grid" if name in ("occupancy", "room_index") else
            "instance" if name.startswith("instance_") else name.split("_")[0])
    if kind not in want or value.ndim == 0:
      out[name] = value
      continue
    pad = [(0, want[kind] - have[kind])] * (2 if kind == "grid" else 1)
    pad += [(0, 0)] * (value.ndim - len(pad))
    fill = _PAD.get(name, 0)
    padded = np.pad(value, pad, constant_values=0 if fill is None else fill)
    if fill is None:  # parked below the floor
      padded[have[kind]:, 2] = PARK_Z
    out[name] = padded.astype(value.dtype)
  return Scene(**out)
