"""Exploration rewards of the paper's Table 1 (+ count-only novelty), chosen by name.

    from jaxplore import rewards
    reward = rewards.make_reward("impact_grid", {"distance": "mean_abs"})

Names: coverage (ΔAS, m²), anticipation (ΔAcc, m²), curiosity (ICM forward error),
impact_grid (feature change / sqrt(grid visits)), impact_dme (feature change / sqrt of a
PixelCNN pseudo-count), novelty (1 / sqrt(visits), 0.5 m cells). Each module's docstring
gives the exact formula and where the paper and the authors' code differ; `base` gives the
calling contract (`Reward`, `Transition`). The trainer scales the per-step rewards summed
over a global step's window and logs each step's metrics as `reward/<key>`.
"""
from __future__ import annotations

from typing import Any, Callable

from jaxplore.rewards import (anticipation, coverage, curiosity, impact_dme, impact_grid,
                              novelty)
from jaxplore.rewards.base import Reward, Transition

_FACTORIES: dict[str, tuple[Callable[[Any], Reward], type]] = {
    coverage.NAME: (coverage.make, coverage.CoverageConfig),
    anticipation.NAME: (anticipation.make, anticipation.AnticipationConfig),
    curiosity.NAME: (curiosity.make, curiosity.CuriosityConfig),
    impact_grid.NAME: (impact_grid.make, impact_grid.ImpactGridConfig),
    impact_dme.NAME: (impact_dme.make, impact_dme.ImpactDMEConfig),
    novelty.NAME: (novelty.make, novelty.NoveltyConfig),
}
NAMES: tuple[str, ...] = tuple(_FACTORIES)


def config_class(name: str) -> type:
  """The frozen config dataclass of reward `name` (ValueError for an unknown name)."""
  _check(name)
  return _FACTORIES[name][1]


def make_reward(name: str, config: Any = None) -> Reward:
  """Builds reward `name` closed over `config`.

  Args:
    name: one of NAMES.
    config: None (defaults), the reward's config dataclass, or a mapping / ConfigDict of
      its fields to override (unknown keys are refused, listing the valid ones).

  Returns:
    a `base.Reward`.
  """
  _check(name)
  return _FACTORIES[name][0](config)


def _check(name: str) -> None:
  if name not in _FACTORIES:
    raise ValueError(f"unknown reward {name!r}; valid names are {list(NAMES)}")


__all__ = ["NAMES", "Reward", "Transition", "config_class", "make_reward"]
