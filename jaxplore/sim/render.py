"""Pure-JAX RGB-D + semantic ray caster over a Scene's slot arrays (DESIGN.md decision 2).

Written for one camera; batch it with `jax.vmap`. It runs under jit on CPU and GPU and agrees
with MuJoCo's `mj_ray` on the same geometry (tests/sim/test_render.py).

Why it is fast: every primitive is *upright* (boxes rotate about z only, cylinders stand on z)
and the camera has pitch 0, so a ray's horizontal direction depends only on its image column and
its vertical slope only on its row. The ray-primitive slab test therefore factorises:
  horizontal entry/exit  t_h[column, slot]   (W x S work: 2-D slabs or the circle quadratic),
  vertical entry/exit    t_v[row, slot]      (H x S work: the z slab),
and the per-pixel work is a max, a min and a compare per slot, fused by XLA into the min-reduction
over slots (no H x W x S intermediate is kept on GPU).

The ray parameter t is the z-depth (see camera.py): the forward component of every ray is 1.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.scenes import types
from jaxplore.sim import checks
from jaxplore.sim.camera import CameraConfig

_BIG = 1e12       # "no intersection" ray parameter; larger than any real depth
_LIGHT = np.array([0.45, 0.30, 0.84], np.float32)
_LIGHT = _LIGHT / np.linalg.norm(_LIGHT)
_AMBIENT = 0.45
_FLOOR_RGB = np.array([0.62, 0.52, 0.40], np.float32)  # floor albedo, modulated per room
_CEILING_RGB = np.array([0.93, 0.93, 0.90], np.float32)
_TILE = 0.5        # floor tile size, metres; a faint checker gives the floor texture


def _slab(origin, direction, half):
  """Entry/exit t of the ray origin + t * direction through the slab |x| <= half (broadcasts)."""
  safe = jnp.where(jnp.abs(direction) < 1e-9, 1e-9, direction)
  t1 = (-half - origin) / safe
  t2 = (half - origin) / safe
  return jnp.minimum(t1, t2), jnp.maximum(t1, t2)


def _ray_directions(pose: jax.Array, camera: CameraConfig):
  """Horizontal ray directions per column [W, 2] and vertical slopes per row [H] (world)."""
  x_n, y_n = camera.normalised_coords()
  cos, sin = jnp.cos(pose[2]), jnp.sin(pose[2])
  forward = jnp.stack([cos, sin])
  left = jnp.stack([-sin, cos])
  horizontal = forward[None, :] - x_n[:, None] * left[None, :]      # [W, 2]
  slope = -jnp.asarray(y_n)                                         # [H] dz/dt
  return horizontal, slope


def _box_intervals(scene: types.Scene, eye, horizontal, slope):
  """Slab intervals of every box: horizontal [W, NB] x/y pairs and vertical [H, NB]."""
  cos, sin = jnp.cos(scene.box_yaw), jnp.sin(scene.box_yaw)              # [NB]
  rel = eye[None, :2] - scene.box_center[:, :2]                          # [NB, 2]
  ox = cos * rel[:, 0] + sin * rel[:, 1]
  oy = -sin * rel[:, 0] + cos * rel[:, 1]
  dx = cos[None] * horizontal[:, :1] + sin[None] * horizontal[:, 1:]     # [W, NB]
  dy = -sin[None] * horizontal[:, :1] + cos[None] * horizontal[:, 1:]
  tx_in, tx_out = _slab(ox[None], dx, scene.box_half[None, :, 0])
  ty_in, ty_out = _slab(oy[None], dy, scene.box_half[None, :, 1])
  tz_in, tz_out = _slab(eye[2] - scene.box_center[None, :, 2], slope[:, None],
                        scene.box_half[None, :, 2])
  return (tx_in, ty_in, jnp.maximum(tx_in, ty_in), jnp.minimum(tx_out, ty_out), dx, dy,
          tz_in, tz_out)


def _cylinder_intervals(scene: types.Scene, eye, horizontal, slope):
  """Entry/exit of every cylinder: horizontal [W, NC] (circle) and vertical [H, NC]."""
  rel = eye[None, :2] - scene.cyl_center[:, :2]                          # [NC, 2]
  a = jnp.sum(horizontal**2, axis=-1)[:, None]                           # [W, 1]
  b = 2.0 * (horizontal @ rel.T)                                         # [W, NC]
  c = jnp.sum(rel**2, axis=-1)[None] - scene.cyl_radius[None] ** 2       # [1, NC]
  disc = b * b - 4.0 * a * c
  root = jnp.sqrt(jnp.maximum(disc, 0.0))
  miss = (disc < 0.0) | (scene.cyl_radius[None] <= 0.0)
  th_in = jnp.where(miss, _BIG, (-b - root) / (2.0 * a))
  th_out = jnp.where(miss, -_BIG, (-b + root) / (2.0 * a))
  tz_in, tz_out = _slab(eye[2] - scene.cyl_center[None, :, 2], slope[:, None],
                        scene.cyl_half_height[None])
  return th_in, th_out, tz_in, tz_out


def _nearest(h_in, h_out, v_in, v_out):
  """Nearest positive hit per pixel over slots: (t [H, W] exact, slot [H, W]).

  One integer min-reduction finds depth and slot together: for t >= 0 the float32 bit
  pattern orders like the float, so the low ceil(log2 S) mantissa bits are replaced by the
  slot index and the minimum of the packed words carries both (a variadic argmin reduction is
  about twice the work on GPU). Packing perturbs t by < 2^-(23 - bits) relative (< 1 mm at
  10 m for 448 slots), so only the slot is taken from it; t is then recomputed exactly.
  """
  slots = h_in.shape[-1]
  bits = max(1, int(np.ceil(np.log2(slots))))
  low = (1 << bits) - 1
  t_in = jnp.maximum(h_in[None], v_in[:, None])        # [H, W, S] (fused, never stored on GPU)
  t_out = jnp.minimum(h_out[None], v_out[:, None])
  t = jnp.where((t_in <= t_out) & (t_in > 0.0), t_in, _BIG)
  packed = (jax.lax.bitcast_convert_type(t, jnp.int32) & ~low) | jnp.arange(slots, dtype=jnp.int32)
  slot = jnp.min(packed, axis=-1) & low
  rows, cols = jnp.arange(v_in.shape[0])[:, None], jnp.arange(h_in.shape[0])[None, :]
  t_in_best = jnp.maximum(h_in[cols, slot], v_in[rows, slot])
  t_out_best = jnp.minimum(h_out[cols, slot], v_out[rows, slot])
  hit = (t_in_best <= t_out_best) & (t_in_best > 0.0)
  return jnp.where(hit, t_in_best, _BIG), slot


def _visible_boxes(h_in, h_out, v_in, v_out, budget: int) -> jax.Array:
  """Indices [budget] of the boxes some pixel ray can hit, nearest first (per-camera culling).

  A box can be hit by pixel (r, c) only if column c's horizontal interval and row r's
  vertical interval are both non-empty in front of the camera, so a box with no such column
  or no such row (behind the camera, outside the field of view, parked below the floor) can
  never be the nearest hit. Rendering only the others is exact whenever at most `budget`
  boxes pass; beyond that the farthest are dropped (they are the likeliest to be occluded).
  """
  by_column = jnp.any((h_in <= h_out) & (h_out > 0.0), axis=0)        # [S]
  by_row = jnp.any((v_in <= v_out) & (v_out > 0.0), axis=0)           # [S]
  near = jnp.min(jnp.where((h_in <= h_out) & (h_out > 0.0), jnp.maximum(h_in, 0.0), _BIG), 0)
  score = jnp.where(by_column & by_row, near, 2 * _BIG)
  _, keep = jax.lax.top_k(-score, budget)
  return keep


def render(scene: types.Scene, pose: jax.Array, camera: CameraConfig = CameraConfig()) -> dict:
  """Renders one RGB-D + semantic frame.

  Args:
    scene: one apartment (no batch axis).
    pose: [3] float32 robot pose (x, y, yaw) in metres and radians; the eye is at
      (x, y, camera.height).
    camera: the sensor settings; camera.box_budget may not exceed the scene's box slots.

  Shapes are checked (ValueError naming the argument, in jit too; a batch points at
  `jax.vmap`). Non-finite pose rule: a pose with a NaN or inf renders the void frame — rgb 0
  (black), depth 0 (no return), category 0 (void) and instance 0 everywhere — so it is
  flagged, not a plausible picture: a finite pose always sees some floor, wall or ceiling.

  Returns:
    dict with
      rgb: [H, W, 3] uint8, albedo x Lambert shading (fixed sun) with mild distance falloff;
      depth: [H, W] float32 z-depth, metres; 0 where the hit is nearer than min_depth or
        farther than max_depth (no return);
      category: [H, W] int32 category id of the hit (wall 1, floor 2, ceiling 3, objects >= 5);
      instance: [H, W] int32 object instance id of the hit (0 for structure).
  """
  checks.scene(scene, "render")
  checks.shape(pose, (3,), "pose", "render")
  slots = scene.box_center.shape[0]
  if camera.box_budget > slots:
    raise ValueError(f"render: camera.box_budget={camera.box_budget} exceeds the scene's "
                     f"{slots} box slots; use 0 (no culling) or at most {slots}")
  pose = jnp.asarray(pose, jnp.float32)
  finite = jnp.all(jnp.isfinite(pose))
  eye = jnp.stack([pose[0], pose[1], jnp.float32(camera.height)])
  horizontal, slope = _ray_directions(pose, camera)                      # [W, 2], [H]
  rows, cols = camera.rows, camera.width

  tx_in, ty_in, bh_in, bh_out, bdx, bdy, bz_in, bz_out = _box_intervals(
      scene, eye, horizontal, slope)
  if camera.box_budget:
    keep = _visible_boxes(bh_in, bh_out, bz_in, bz_out, camera.box_budget)
    tx_in, ty_in, bh_in, bh_out, bdx, bdy = (a[:, keep] for a in (tx_in, ty_in, bh_in, bh_out,
                                                                  bdx, bdy))
    bz_in, bz_out = bz_in[:, keep], bz_out[:, keep]
  t_box, box_local = _nearest(bh_in, bh_out, bz_in, bz_out)
  box_slot = keep[box_local] if camera.box_budget else box_local
  ch_in, ch_out, cz_in, cz_out = _cylinder_intervals(scene, eye, horizontal, slope)
  t_cyl, cyl_slot = _nearest(ch_in, ch_out, cz_in, cz_out)

  ceiling = scene.ceiling_height
  t_floor = jnp.where(slope < 0.0, -eye[2] / jnp.where(slope < 0.0, slope, -1.0), _BIG)
  t_ceil = jnp.where(slope > 0.0, (ceiling - eye[2]) / jnp.where(slope > 0.0, slope, 1.0), _BIG)
  t_plane = jnp.minimum(t_floor, t_ceil)[:, None] * jnp.ones((1, cols), jnp.float32)

  # Which primitive wins per pixel: 0 box, 1 cylinder, 2 floor/ceiling plane.
  t_all = jnp.stack([t_box, t_cyl, t_plane], axis=-1)
  kind = jnp.argmin(t_all, axis=-1)
  t = jnp.min(t_all, axis=-1)
  col_index = jnp.broadcast_to(jnp.arange(cols)[None], (rows, cols))
  row_index = jnp.broadcast_to(jnp.arange(rows)[:, None], (rows, cols))

  # Normals. Box: the slab that sets the entry point; cylinder: z cap or radial.
  def take(a, slot, index):  # a: [W or H, S] -> [H, W]
    return a[index, slot]
  b_entry_h = take(bh_in, box_local, col_index)
  b_entry_z = take(bz_in, box_local, row_index)
  b_by_x = take(tx_in, box_local, col_index) >= take(ty_in, box_local, col_index)
  yaw = scene.box_yaw[box_slot]
  cy, sy = jnp.cos(yaw), jnp.sin(yaw)
  sx_ = -jnp.sign(take(bdx, box_local, col_index))
  sy_ = -jnp.sign(take(bdy, box_local, col_index))
  box_n_local = jnp.where(b_by_x[..., None], jnp.stack([sx_, 0 * sx_], -1),
                          jnp.stack([0 * sy_, sy_], -1))
  box_n = jnp.stack([cy * box_n_local[..., 0] - sy * box_n_local[..., 1],
                     sy * box_n_local[..., 0] + cy * box_n_local[..., 1],
                     jnp.zeros_like(cy)], -1)
  z_normal = jnp.stack([jnp.zeros_like(t), jnp.zeros_like(t),
                        -jnp.sign(slope)[:, None] * jnp.ones_like(t)], -1)
  box_n = jnp.where((b_entry_z >= b_entry_h)[..., None], z_normal, box_n)

  hit_xy = eye[None, None, :2] + t[..., None] * horizontal[None]          # [H, W, 2]
  c_entry_z = take(cz_in, cyl_slot, row_index) >= take(ch_in, cyl_slot, col_index)
  radial = hit_xy - scene.cyl_center[cyl_slot][..., :2]
  radial = radial / jnp.maximum(jnp.linalg.norm(radial, axis=-1, keepdims=True), 1e-6)
  cyl_n = jnp.where(c_entry_z[..., None], z_normal,
                    jnp.concatenate([radial, jnp.zeros_like(radial[..., :1])], -1))
  plane_n = z_normal  # floor faces up (rays going down), ceiling down (rays going up)

  is_floor = (kind == 2) & (slope[:, None] < 0.0)
  # Floor albedo: a per-room tint and a faint tile checker, looked up at the hit point.
  cell = jnp.floor(hit_xy / types.CELL_SIZE).astype(jnp.int32)
  grid = scene.room_index.shape[0]
  room = scene.room_index[jnp.clip(cell[..., 1], 0, grid - 1), jnp.clip(cell[..., 0], 0, grid - 1)]
  room_type = jnp.where(room >= 0, scene.room_type[jnp.maximum(room, 0).astype(jnp.int32)], 0)
  tint = 0.85 + 0.15 * jnp.cos(1.7 * room_type.astype(jnp.float32))[..., None] * jnp.array(
      [1.0, 0.6, -0.4])
  tiles = jnp.floor(hit_xy / _TILE).astype(jnp.int32).sum(-1) % 2
  floor_rgb = jnp.asarray(_FLOOR_RGB) * tint * (0.93 + 0.07 * tiles)[..., None]
  plane_rgb = jnp.where(is_floor[..., None], floor_rgb, jnp.asarray(_CEILING_RGB))

  albedo = jnp.select([kind[..., None] == 0, kind[..., None] == 1],
                      [scene.box_rgb[box_slot], scene.cyl_rgb[cyl_slot]], plane_rgb)
  normal = jnp.select([kind[..., None] == 0, kind[..., None] == 1], [box_n, cyl_n], plane_n)
  lambert = jnp.maximum(normal @ jnp.asarray(_LIGHT), 0.0)
  falloff = 1.0 / (1.0 + 0.03 * jnp.minimum(t, 30.0))
  shade = (_AMBIENT + (1.0 - _AMBIENT) * lambert) * falloff
  rgb = jnp.clip(albedo * shade[..., None] * 255.0 + 0.5, 0, 255).astype(jnp.uint8)

  category = jnp.select(
      [kind == 0, kind == 1, is_floor],
      [scene.box_category[box_slot], scene.cyl_category[cyl_slot],
       jnp.full_like(box_slot, types.CATEGORY_FLOOR)],
      jnp.full_like(box_slot, types.CATEGORY_CEILING)).astype(jnp.int32)
  instance = jnp.select([kind == 0, kind == 1],
                        [scene.box_instance[box_slot], scene.cyl_instance[cyl_slot]],
                        jnp.zeros_like(box_slot)).astype(jnp.int32)
  valid = (t >= camera.min_depth) & (t <= camera.max_depth)
  depth = jnp.where(valid & finite, t, 0.0).astype(jnp.float32)
  # The non-finite pose rule (docstring): the void frame.
  return dict(rgb=jnp.where(finite, rgb, jnp.uint8(0)), depth=depth,
              category=jnp.where(finite, category, types.CATEGORY_VOID),
              instance=jnp.where(finite, instance, 0))
