"""Map quality metrics of the paper (IoU, Acc, AS), with OccAnt's definitions, and the area
a map predicts outside the apartment.

All functions take maps with arbitrary leading batch axes [..., M, M(, 2)] and reduce only
the two map axes, so they work on one env or a batch without vmap.

Cell classes. With pred = (obstacle prob, explored prob) [..., M, M, 2] (float, a stored
uint8 map, decoded as p / 255, or a `registration.PackedMap`) and the ground truth gt
[..., M, M] uint8 codes (0 outside the apartment, 1 free, 2 obstacle;
`registration.gt_occupancy_to_global`):
  * evaluated cells E = gt != 0 (inside the apartment), further restricted to `valid` if
    given (e.g. the GT-visible area, for mapping-only quality).
  * predicted known   K = explored prob > 0.5;
    predicted obstacle = K and obstacle prob > 0.5;  predicted free = K and obstacle <= 0.5.
    Unknown cells (not K) belong to neither predicted class, so unexplored GT cells lower
    the IoU through the union and are never "correct".
  * GT obstacle = E and gt == 2;  GT free = E and gt == 1.
OccAnt-compatible metrics (cells outside the apartment count nowhere in them: a predicted
free cell beyond the outer walls is neither right nor wrong):
  * IoU_c = |pred_c & gt_c| / |pred_c | gt_c| over E for c in {free, obstacle} (1.0 when the
    union is empty: nothing to get wrong); IoU = (IoU_free + IoU_obstacle) / 2 (OccAnt).
  * Acc = (|pred_free & gt_free| + |pred_obstacle & gt_obstacle|) * cell_size², m².
  * AS  = |seen & inside| * cell_size², m², with `seen` a [..., M, M] explored map (> 0.5) and
    inside = gt != 0. Pass the explored channel of a map built from the TRUE depth at the TRUE
    pose (geometric projection, `projection.project_depth` + `registration`) for the paper's
    "area seen"; the predicted map's explored channel gives the agent's belief instead.
    %AS = 100 * AS / (|inside| * cell_size²) (0 for an empty apartment).
Metrics that see the outside (in `map_quality`; O = gt == 0, the cells beyond the
apartment's footprint, restricted to `valid` too):
  * outside_free_m2 = |pred_free & O| * cell_size², outside_occupied_m2 = |pred_obstacle &
    O| * cell_size², and outside_free_pct = 100 * outside_free_m2 / (predicted free area
    over the whole window) (0 when nothing is predicted free);
  * iou_window: the IoU above over the whole window (E or O), with GT free / obstacle as
    before, so every cell predicted free or occupied outside the footprint enters the union
    of its class and counts as wrong; iou_window <= iou, equal when nothing is predicted
    outside.
When Acc <= AS holds. Acc counts correct cells of the predicted map, AS the inside cells
the oracle has seen. Split Acc = Acc_seen + Acc_unseen over seen / unseen inside cells:
Acc_seen <= AS always (each counted cell is a seen inside cell), i.e.
`map_quality(pred, gt, valid=seen)['acc_m2'] <= area_seen(seen, gt)['as_m2']` holds for
every map. The whole-map Acc <= AS therefore holds whenever no correctly predicted cell lies
outside the seen area: for the geometric projection registered at the TRUE pose with the
oracle's window (it marks exactly the oracle's cells), and for any map whose known cells
are a subset of the oracle's. It does not hold by definition for an anticipating mapper
(OccAnt's and the paper's: correct anticipated cells are unseen) nor for a projection
registered at a drifting pose (its cells shift onto unseen ones). The paper's Table 1 has
Acc < AS on every row (its mappers anticipate), which its definitions do not force.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxplore.mapping.registration import (OCC_FREE, OCC_OBSTACLE, OCC_OUTSIDE, PackedMap,
                                           decode_map)

_AXES = (-2, -1)


def _count(x: jax.Array) -> jax.Array:
  return jnp.sum(x.astype(jnp.float32), axis=_AXES)


def _iou(a: jax.Array, b: jax.Array) -> jax.Array:
  inter = _count(a & b)
  union = _count(a | b)
  return jnp.where(union > 0, inter / jnp.maximum(union, 1.0), 1.0)


def map_quality(pred: Any, gt: jax.Array, cell_size: float = 0.05,
                valid: jax.Array | None = None) -> dict[str, jax.Array]:
  """IoU, Acc and the outside-footprint areas of a predicted map (module docstring).

  Args:
    pred: [..., M, M, 2] predicted (obstacle, explored); float probabilities, stored uint8, or
      a registration.PackedMap.
    gt: [..., M, M] uint8 GT codes in the same frame.
    cell_size: metres per cell.
    valid: optional [..., M, M] bool restricting every count (inside and outside cells).

  Returns:
    {'iou', 'iou_free', 'iou_occupied', 'acc_m2', 'acc_free_m2', 'acc_occupied_m2',
     'outside_free_m2', 'outside_occupied_m2', 'outside_free_pct', 'iou_window',
     'iou_window_free', 'iou_window_occupied'}, each float32 of shape [...].
  """
  p = decode_map(pred)
  window = jnp.ones(gt.shape, bool) if valid is None else valid.astype(bool)
  evaluated = (gt != OCC_OUTSIDE) & window
  outside = (gt == OCC_OUTSIDE) & window
  known = p[..., 1] > 0.5
  occ = p[..., 0] > 0.5
  pred_occ = known & occ & evaluated
  pred_free = known & ~occ & evaluated
  gt_occ = evaluated & (gt == OCC_OBSTACLE)
  gt_free = evaluated & (gt == OCC_FREE)
  iou_free = _iou(pred_free, gt_free)
  iou_occ = _iou(pred_occ, gt_occ)
  out_free = known & ~occ & outside
  out_occ = known & occ & outside
  iou_w_free = _iou(pred_free | out_free, gt_free)
  iou_w_occ = _iou(pred_occ | out_occ, gt_occ)
  area = cell_size * cell_size
  acc_free = _count(pred_free & gt_free) * area
  acc_occ = _count(pred_occ & gt_occ) * area
  n_out_free = _count(out_free)
  n_free = n_out_free + _count(pred_free)
  return {
      "iou": 0.5 * (iou_free + iou_occ),
      "iou_free": iou_free,
      "iou_occupied": iou_occ,
      "acc_m2": acc_free + acc_occ,
      "acc_free_m2": acc_free,
      "acc_occupied_m2": acc_occ,
      "outside_free_m2": n_out_free * area,
      "outside_occupied_m2": _count(out_occ) * area,
      "outside_free_pct": jnp.where(n_free > 0, 100.0 * n_out_free / jnp.maximum(n_free, 1.0),
                                    0.0),
      "iou_window": 0.5 * (iou_w_free + iou_w_occ),
      "iou_window_free": iou_w_free,
      "iou_window_occupied": iou_w_occ,
  }


def area_seen(seen: Any, gt: jax.Array, cell_size: float = 0.05) -> dict[str, jax.Array]:
  """AS (m²) and %AS of an explored map (module docstring).

  Args:
    seen: [..., M, M] explored probability (float) or stored uint8 explored channel, or bool,
      or a whole stored map (registration.PackedMap, e.g. the "expl1" oracle map), whose
      explored channel is used.
    gt: [..., M, M] uint8 GT codes in the same frame.
    cell_size: metres per cell.

  Returns:
    {'as_m2', 'as_pct', 'as_cells'} float32 of shape [...]; as_cells is the paper's coverage
    count (AS in GT cells), whose step difference is the coverage reward.
  """
  if isinstance(seen, PackedMap):
    s = decode_map(seen)[..., 1] > 0.5
  else:
    s = seen if seen.dtype == jnp.bool_ else decode_map(seen) > 0.5
  inside = gt != OCC_OUTSIDE
  cells = _count(s & inside)
  total = _count(inside)
  area = cell_size * cell_size
  return {
      "as_m2": cells * area,
      "as_pct": jnp.where(total > 0, 100.0 * cells / jnp.maximum(total, 1.0), 0.0),
      "as_cells": cells,
  }
