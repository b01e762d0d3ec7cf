"""Impact reward with grid visit counts (Table 1's "Impact (Grid)" row).

Bigazzi et al. 2022 ("Focus on Impact", FoI), after RIDE (Raileanu & Rocktäschel 2020):
    r_t = ||phi(o_{t+1}) - phi(o_t)||_2 / N(s_{t+1})^(1/2)
N(s_{t+1}) = visits of the agent's 25 cm cell of the map frame in this episode, the visit
of s_{t+1} included (incremented before use, as the authors' code does; the paper's Eq.
writes N(s_t); the start cell counts once at reset, as in the code), kept in
`counts.VisitMemory` and reset with the episode. The cell is taken from the transition's
map-frame pose (the estimated pose the navigator registers with; FoI uses the noisy pose
sensor's reading, both are the agent's own estimate).

phi: `encoders.Encoder` on the 64 x 64 RGB-D view, randomly initialised and FROZEN (no
update), as in the authors' code, where the impact encoder's weights have
requires_grad=False: random CNN features still move when the view changes, and a fixed
phi keeps the reward stationary.

Paper vs the authors' code, and the choice:
  * distance: the paper's l2 norm; the code's mean absolute difference over the 512
    features (mean(sqrt(mse(f, f', 'none')))). Default `distance="l2"` (the paper).
  * count: the paper divides by sqrt(N); the code's grid variant divides by N itself
    (sqrt only in its DME variant). Default `count_power=0.5` (the paper); 1.0 = the code.
  * phi's input: the code stacks 4 grey 42 x 42 frames of RGB and of depth; we use one
    64 x 64 RGB-D frame (the state then holds one feature vector, not 4 frames).
  * cells: the code's cells are 5 x 5 map cells aligned with the map corner; ours are
    25 cm cells centred on the map origin (same size).
State bytes per env: 4 * D (phi_t, 2 KB at D = 512) + 8 * (max_episode_steps + 1) + 4.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx, struct

from jaxplore.rewards import base, counts, encoders

NAME = "impact_grid"
NEEDS = ("rgb", "depth", "pose")


@dataclasses.dataclass(frozen=True)
class ImpactGridConfig:
  """Encoder, distance, count cell and exponent (module docstring)."""
  encoder: encoders.EncoderConfig = encoders.EncoderConfig()
  distance: Literal["l2", "mean_abs"] = "l2"
  count_power: float = 0.5
  cell_size: float = 0.25
  max_episode_steps: int = 1000

  def __post_init__(self):
    check_distance(self.distance, "ImpactGridConfig")
    if self.max_episode_steps < 1:
      raise ValueError(f"ImpactGridConfig.max_episode_steps must be >= 1; got "
                       f"{self.max_episode_steps}")
    if self.count_power < 0:
      raise ValueError(f"ImpactGridConfig.count_power must be >= 0; got {self.count_power}")
    if not self.cell_size > 0:
      raise ValueError(f"ImpactGridConfig.cell_size must be > 0 metres; got {self.cell_size}")


def check_distance(distance: str, where: str) -> None:
  if distance not in ("l2", "mean_abs"):
    raise ValueError(f"{where}.distance must be 'l2' or 'mean_abs'; got {distance!r}")


@struct.dataclass
class ImpactGridState:
  """phi: [D] float32 features of o_t; visits: the episode's visited cells."""
  phi: jax.Array
  visits: counts.VisitMemory


def make(config: ImpactGridConfig | None = None) -> base.Reward:
  """The grid impact reward (module docstring) as a `base.Reward`."""
  cfg = base.config_from(ImpactGridConfig, config, NAME)
  graphdef = nnx.graphdef(nnx.eval_shape(
      lambda: encoders.Encoder(cfg.encoder, rngs=nnx.Rngs(0))))

  def init_learner(key):
    return encoders.init_encoder(key, cfg.encoder)[1], ()

  def features(params, tr: base.Transition) -> jax.Array:
    x = encoders.preprocess(tr.rgb, tr.depth, cfg.encoder)
    return nnx.merge(graphdef, params)(x)

  def init(params, key, first: base.Transition) -> ImpactGridState:
    del key
    base.require(first, NEEDS, NAME)
    mem = counts.record(counts.empty(cfg.max_episode_steps + 1),
                        counts.cell_of(first.pose, cfg.cell_size))
    return ImpactGridState(phi=features(params, first), visits=mem)

  def reset(params, state, first):
    del state
    return init(params, None, first)

  def step(params, state: ImpactGridState, tr: base.Transition):
    base.require(tr, NEEDS, NAME)
    phi = features(params, tr)
    impact = encoders.feature_distance(phi, state.phi, cfg.distance)
    mem, n = counts.visit(state.visits, tr.pose, cfg.cell_size)
    reward = impact / n.astype(jnp.float32) ** cfg.count_power  # n >= 1
    metrics = {NAME: reward, f"{NAME}/impact": impact,
               f"{NAME}/visit_count": n.astype(jnp.float32)}
    return reward, ImpactGridState(phi=phi, visits=mem), metrics

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=init_learner,
                     init=init, reset=reset, step=step, update=None)
