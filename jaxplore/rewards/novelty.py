"""Count-only novelty reward (the sixth row, a known baseline): r_t = 1 / sqrt(N(s_{t+1})).

N(s_{t+1}) = visits of the agent's 0.5 m cell of the map frame in this episode, the visit of
s_{t+1} included (incremented before use; the start cell counts once at reset), from the
transition's map-frame pose (`counts.VisitMemory`, reset with the episode). It is impact's
count term without the feature change: FoI's "pseudo_grid" variant (1 / N with 25 cm cells);
the classic count bonus (Strehl & Littman 2008, Bellemare et al. 2016) uses 1 / sqrt(N),
which we keep. No learned part. State bytes per env: 8 * (max_episode_steps + 1) + 4.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.rewards import base, counts

NAME = "novelty"
NEEDS = ("pose",)


@dataclasses.dataclass(frozen=True)
class NoveltyConfig:
  """cell_size: metres per count cell; max_episode_steps: visits remembered exactly."""
  cell_size: float = 0.5
  max_episode_steps: int = 1000

  def __post_init__(self):
    if not self.cell_size > 0:
      raise ValueError(f"NoveltyConfig.cell_size must be > 0 metres; got {self.cell_size}")
    if self.max_episode_steps < 1:
      raise ValueError(f"NoveltyConfig.max_episode_steps must be >= 1; got "
                       f"{self.max_episode_steps}")


@struct.dataclass
class NoveltyState:
  visits: counts.VisitMemory


def make(config: NoveltyConfig | None = None) -> base.Reward:
  """The count-only novelty reward (module docstring) as a `base.Reward`."""
  cfg = base.config_from(NoveltyConfig, config, NAME)

  def init(params, key, first: base.Transition) -> NoveltyState:
    del params, key
    base.require(first, NEEDS, NAME)
    mem = counts.record(counts.empty(cfg.max_episode_steps + 1),
                        counts.cell_of(first.pose, cfg.cell_size))
    return NoveltyState(visits=mem)

  def reset(params, state, first):
    del state
    return init(params, None, first)

  def step(params, state: NoveltyState, tr: base.Transition):
    del params
    base.require(tr, NEEDS, NAME)
    mem, n = counts.visit(state.visits, tr.pose, cfg.cell_size)
    reward = jax.lax.rsqrt(n.astype(jnp.float32))  # n >= 1
    return reward, NoveltyState(visits=mem), {NAME: reward,
                                              f"{NAME}/visit_count": n.astype(jnp.float32)}

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=base.no_learner,
                     init=init, reset=reset, step=step, update=None)
