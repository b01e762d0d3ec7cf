"""Map quality metrics of the paper (IoU, Acc, AS), with OccAnt's definitions.

All functions take maps with arbitrary leading batch axes [..., M, M(, 2)] and reduce only
the two map axes, so they work on one env or a batch without vmap.

Cell classes. With pred = (obstacle prob, explored prob) [..., M, M, 2] (float, or a stored
uint8 map, which is decoded as p / 255) and the ground truth gt [..., M, M] uint8 codes
(0 outside the apartment, 1 free, 2 obstacle; `registration.gt_occupancy_to_global`):
  * evaluated cells E = gt != 0 (inside the apartment), further restricted to `valid` if
    given (e.g. the GT-visible area, for mapping-only quality). Cells outside E count
    nowhere: a predicted obstacle beyond the outer walls is neither right nor wrong.
  * predicted known   K = explored prob > 0.5;
    predicted obstacle = K and obstacle prob > 0.5;  predicted free = K and obstacle <= 0.5.
    Unknown cells (not K) belong to neither predicted class, so unexplored GT cells lower
    the IoU through the union and are never "correct".
  * GT obstacle = E and gt == 2;  GT free = E and gt == 1.
Metrics:
  * IoU_c = |pred_c & gt_c| / |pred_c | gt_c| over E for c in {free, obstacle} (1.0 when the
    union is empty: nothing to get wrong); IoU = (IoU_free + IoU_obstacle) / 2 (OccAnt).
  * Acc = (|pred_free & gt_free| + |pred_obstacle & gt_obstacle|) * cell_size², m².
  * AS  = |seen & inside| * cell_size², m², with `seen` a [..., M, M] explored map (> 0.5) and
    inside = gt != 0. Pass the explored channel of a map built from the TRUE depth at the TRUE
    pose (geometric projection, `projection.project_depth` + `registration`) for the paper's
    "area seen"; the predicted map's explored channel gives the agent's belief instead.
    %AS = 100 * AS / (|inside| * cell_size²) (0 for an empty apartment).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxplore.mapping.registration import OCC_FREE, OCC_OBSTACLE, OCC_OUTSIDE, decode_map

_AXES = (-2, -1)


def _count(x: jax.Array) -> jax.Array:
  return jnp.sum(x.astype(jnp.float32), axis=_AXES)


def _iou(a: jax.Array, b: jax.Array) -> jax.Array:
  inter = _count(a & b)
  union = _count(a | b)
  return jnp.where(union > 0, inter / jnp.maximum(union, 1.0), 1.0)


def map_quality(pred: jax.Array, gt: jax.Array, cell_size: float = 0.05,
                valid: jax.Array | None = None) -> dict[str, jax.Array]:
  """IoU and Acc of a predicted map against the ground truth (module docstring).

  Args:
    pred: [..., M, M, 2] predicted (obstacle, explored); float probabilities or stored uint8.
    gt: [..., M, M] uint8 GT codes in the same frame.
    cell_size: metres per cell.
    valid: optional [..., M, M] bool restricting the evaluated cells.

  Returns:
    {'iou', 'iou_free', 'iou_occupied', 'acc_m2', 'acc_free_m2', 'acc_occupied_m2'}, each
    float32 of shape [...].
  """
  p = decode_map(pred)
  evaluated = gt != OCC_OUTSIDE
  if valid is not None:
    evaluated = evaluated & valid.astype(bool)
  known = (p[..., 1] > 0.5) & evaluated
  pred_occ = known & (p[..., 0] > 0.5)
  pred_free = known & ~(p[..., 0] > 0.5)
  gt_occ = evaluated & (gt == OCC_OBSTACLE)
  gt_free = evaluated & (gt == OCC_FREE)
  iou_free = _iou(pred_free, gt_free)
  iou_occ = _iou(pred_occ, gt_occ)
  area = cell_size * cell_size
  acc_free = _count(pred_free & gt_free) * area
  acc_occ = _count(pred_occ & gt_occ) * area
  return {
      "iou": 0.5 * (iou_free + iou_occ),
      "iou_free": iou_free,
      "iou_occupied": iou_occ,
      "acc_m2": acc_free + acc_occ,
      "acc_free_m2": acc_free,
      "acc_occupied_m2": acc_occ,
  }


def area_seen(seen: jax.Array, gt: jax.Array, cell_size: float = 0.05) -> dict[str, jax.Array]:
  """AS (m²) and %AS of an explored map (module docstring).

  Args:
    seen: [..., M, M] explored probability (float) or stored uint8 explored channel, or bool.
    gt: [..., M, M] uint8 GT codes in the same frame.
    cell_size: metres per cell.

  Returns:
    {'as_m2', 'as_pct', 'as_cells'} float32 of shape [...]; as_cells is the paper's coverage
    count (AS in GT cells), whose step difference is the coverage reward.
  """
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
