"""Coverage reward: the area seen gained this step (Table 1's "Coverage" row).

    r_t = AS_t - AS_{t-1},   AS_t = |explored_t & inside| * u

with explored_t the env's ground-truth explored map ([G, G] bool, cells hit by the TRUE depth
so far: `sim.ground_truth.update_explored`), inside = occupancy != 0 (the apartment; the
same AS as `mapping.metrics.area_seen`), and u the unit: cell_size² m² per cell (default,
`unit="m2"`) or 1 (`unit="cells"`).

Paper vs the authors' code, and the choice:
  * the paper (Eq. "coverage", after Chaplot et al.) counts "pixels explored in the
    ground-truth map", i.e. GT cells; OccAnt's code counts every explored cell of its GT
    visible-occupancy map in cells (map_scale 1) and scales the global reward by 1e-4.
  * we default to m² so the number is independent of the grid resolution and shares its
    unit with the anticipation reward (Acc, m²) and with Table 1's AS column, so one global
    reward scale fits both; 1 m² = 400 cells at 5 cm, so OccAnt's 1e-4 per cell is 0.04 per
    m². `unit="cells"` gives the paper's count.
  * cells outside the apartment are not counted (our AS metric's definition; OccAnt's
    visible-occupancy map has nothing outside the walls to count anyway).

Cost: the state keeps the running count AS_{t-1} (one int32), so a step is one [G, G]
reduction (G = 512 small, 1024 large), no copy of the previous explored map.
State bytes per env: 4.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.rewards import base
from jaxplore.scenes import types

NAME = "coverage"
NEEDS = ("explored", "occupancy")


@dataclasses.dataclass(frozen=True)
class CoverageConfig:
  """unit: "m2" (default) or "cells"; cell_size: metres per GT cell."""
  unit: Literal["m2", "cells"] = "m2"
  cell_size: float = types.CELL_SIZE

  def __post_init__(self):
    if self.unit not in ("m2", "cells"):
      raise ValueError(f"CoverageConfig.unit must be 'm2' or 'cells'; got {self.unit!r}")
    if not self.cell_size > 0:
      raise ValueError(f"CoverageConfig.cell_size must be > 0 metres; got {self.cell_size}")


@struct.dataclass
class CoverageState:
  """seen_cells: [] int32 explored cells inside the apartment at the previous step."""
  seen_cells: jax.Array


def seen_cells(explored: jax.Array, occupancy: jax.Array) -> jax.Array:
  """[] int32 count of explored cells inside the apartment ([G, G] bool, [G, G] uint8)."""
  return jnp.sum(explored.astype(bool) & (occupancy != 0), dtype=jnp.int32)


def make(config: CoverageConfig | None = None) -> base.Reward:
  """The coverage reward (module docstring) as a `base.Reward`."""
  cfg = base.config_from(CoverageConfig, config, NAME)
  unit = cfg.cell_size ** 2 if cfg.unit == "m2" else 1.0
  area = cfg.cell_size ** 2

  def _count(tr: base.Transition) -> jax.Array:
    base.require(tr, NEEDS, NAME)
    base.check_shape(tr.explored, 2, "coverage: transition.explored [G, G]")
    if tr.explored.shape != tr.occupancy.shape:
      raise ValueError(f"coverage: explored {tr.explored.shape} and occupancy "
                       f"{tr.occupancy.shape} must be the same [G, G] grid")
    return seen_cells(tr.explored, tr.occupancy)

  def init(params, key, first: base.Transition) -> CoverageState:
    del params, key
    return CoverageState(seen_cells=_count(first))

  def reset(params, state, first: base.Transition) -> CoverageState:
    del state
    return init(params, None, first)

  def step(params, state: CoverageState, tr: base.Transition):
    del params
    count = _count(tr)
    reward = (count - state.seen_cells).astype(jnp.float32) * unit
    metrics = {NAME: reward,
               f"{NAME}/area_seen_m2": count.astype(jnp.float32) * area}
    return reward, CoverageState(seen_cells=count), metrics

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=base.no_learner,
                     init=init, reset=reset, step=step, update=None)
