"""Frontier-based exploration and random goals: the baselines' global goal selection.

One agent per call (the caller vmaps). Definitions (tested on hand-made maps):

Frontier cell: a known-free cell 4-adjacent to an unknown cell. Known = explored probability
> explored_threshold; known-free = known and not obstacle (occupied probability <=
obstacle_threshold); unknown = not known (the planner's thresholds, 0.6 / 0.6). 4-adjacency,
not 8, so that a free cell touching unknown space only diagonally (through the corner of a
wall) is not a frontier: no view from there opens new space. Cells beyond the search
window's edge count as known (the edge is not a frontier).

Goal: the frontier cell nearest to the agent by geodesic distance, on the planner's
traversable grid (dilated obstacles, collision stamps, unknown = free) in a crop x crop
window centred on the agent (shifted inside the map), preferring frontier cells at least
`min_distance` away (those under the robot cannot be explored further: their unknown
neighbours are under furniture or outside the view); if there are none, the nearest one at
any distance; if no frontier cell is reachable, a random goal (`random_goal`, region
`fallback_region`, drawn in the search window). The field is computed from the AGENT; with
the wavefront it stops as soon as the nearest frontier is certified: if the best frontier so
far has d_k <= k + 1 cells after k steps, no path of more steps can be shorter (each move is
>= 1 cell), so the choice is exact. Ties: the lowest row, then column.

Retargeting (the public frontier implementations' rules, as pure functions): a new goal is
chosen when there is none yet, when the agent is within `reach_distance` of it (reached),
when it is no longer traversable (turned occupied, dilated or stamped), when a frontier goal
is no longer a frontier (everything around it became known), after `step_budget` steps
(200) or after `max_failures` (2) consecutive planning failures (the caller says whether the
last plan to the goal failed: `~plan.reachable | ~plan.converged`).

Cost. `nearest_frontier` is a distance field over the crop (iterations ~ distance to the
nearest frontier / cell), computed for every env whenever `frontier_goal` runs under vmap,
retargeting or not: call it at the global-goal cadence, or gate it with a batch-level
`lax.cond(jnp.any(needs_retarget(...)))` outside the vmap.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.mapping import registration
from jaxplore.nav import planner as P

Region = Literal["map", "known"]


@dataclasses.dataclass(frozen=True)
class FrontierConfig:
  """Frontier baseline settings (module docstring). Lengths in metres."""
  planner: P.PlannerConfig = P.PlannerConfig()  # thresholds, robot radius, crop = window
  min_distance: float = 0.5        # m; nearer frontier cells only if there is no other
  reach_distance: float = 0.5      # m (Euclidean, agent to goal cell centre)
  step_budget: int = 200           # steps before a new goal is chosen anyway
  max_failures: int = 2            # consecutive failed plans before a new goal
  retarget_when_explored: bool = True
  fallback_region: Region = "known"

  def __post_init__(self):
    def need(ok, name, expected):
      if not ok:
        raise ValueError(f"FrontierConfig.{name} must be {expected}; got "
                         f"{getattr(self, name)!r}")
    need(isinstance(self.planner, P.PlannerConfig), "planner", "a PlannerConfig")
    need(self.min_distance >= 0.0, "min_distance", ">= 0")
    need(self.reach_distance >= 0.0, "reach_distance", ">= 0")
    need(isinstance(self.step_budget, int) and self.step_budget >= 1, "step_budget",
         "an int >= 1")
    need(isinstance(self.max_failures, int) and self.max_failures >= 1, "max_failures",
         "an int >= 1")
    need(self.fallback_region in ("map", "known"), "fallback_region", "'map' or 'known'")


@struct.dataclass
class FrontierState:
  """One agent's frontier goal.

  Attributes:
    goal: [2] int32 global (row, col) of the current goal.
    since: [] int32 step at which it was chosen.
    failures: [] int32 consecutive failed plans towards it.
    active: [] bool, a goal has been chosen.
    is_frontier: [] bool, the goal is a frontier cell (False: a random fallback goal).
  """
  goal: jax.Array
  since: jax.Array
  failures: jax.Array
  active: jax.Array
  is_frontier: jax.Array


def init_state() -> FrontierState:
  """No goal yet (the first `frontier_goal` call chooses one)."""
  return FrontierState(goal=jnp.zeros((2,), jnp.int32), since=jnp.int32(0),
                       failures=jnp.int32(0), active=jnp.bool_(False),
                       is_frontier=jnp.bool_(False))


def _probs(window: jax.Array) -> jax.Array:
  """[H, W, 2] float32 (obstacle, explored) from a map window of any plain dtype."""
  if window.dtype == jnp.uint8:
    return window.astype(jnp.float32) / 255.0
  return window.astype(jnp.float32)


def frontier_mask(map_window: jax.Array, cfg: P.PlannerConfig = P.PlannerConfig(),
                  also_known: jax.Array | None = None) -> jax.Array:
  """[H, W] bool frontier cells (module docstring) of a map window.

  Args:
    map_window: [H, W, 2] probabilities (obstacle, explored), float or uint8 (p * 255).
    also_known: optional [H, W] bool cells to count as known whatever the map says (the
      ground around the robot's own trail, which its camera cannot see: `self_seen`).
  """
  if map_window.ndim != 3 or map_window.shape[-1] != 2:
    raise ValueError(f"frontier_mask: map_window must be [H, W, 2]; got {map_window.shape}")
  p = _probs(map_window)
  known = p[..., 1] > cfg.explored_threshold
  if also_known is not None:
    known = known | also_known
  known_free = known & ~(p[..., 0] > cfg.obstacle_threshold)
  unknown = jnp.pad(~known, 1, constant_values=False)
  rows, cols = known.shape
  near_unknown = (unknown[:-2, 1:-1] | unknown[2:, 1:-1] | unknown[1:-1, :-2]
                  | unknown[1:-1, 2:])
  return known_free & near_unknown


def _window_probs(global_map, start: jax.Array, w: int) -> jax.Array:
  win = P.read_map_window(global_map, start, w)
  if win.ndim != 3:
    raise ValueError("the frontier baseline needs a 2-channel map (obstacle, explored); got "
                     f"a window of shape {win.shape}")
  return _probs(win)


def nearest_frontier(global_map, collision_map, pose: jax.Array,
                     cfg: FrontierConfig = FrontierConfig(), self_seen=None
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The frontier cell nearest to the agent by geodesic distance (module docstring).

  Args:
    global_map: stored global map (PackedMap or [M, M, 2]).
    collision_map: BitMap or [M, M] array (nonzero = stamped).
    pose: [3] float32 map-frame pose.
    self_seen: optional BitMap / [M, M] bool of cells counted as known (`frontier_mask`'s
      also_known): without it the blind spot at the robot's feet, which no view fills, is
      the nearest frontier and the robot circles it.

  Returns:
    cell: [2] int32 global (row, col) (the agent's cell if none is found).
    found: [] bool, a frontier cell is reachable in the window.
    distance: [] float32 m, geodesic distance to it (inf if none).
  """
  pc = cfg.planner
  m = P.map_size_of(global_map)
  n = pc.crop
  if m < n + 2 * pc.dilation_cells:
    raise ValueError(f"nearest_frontier: a {m}-cell map is smaller than the window of {n} "
                     f"cells plus the {pc.dilation_cells}-cell halo; lower planner.crop")
  agent = P.agent_cell(pose, m, pc.cell_size)
  origin = jnp.clip(agent - n // 2, 0, m - n)
  free = P.crop_traversable(global_map, collision_map, origin, agent, pc)
  extra = None if self_seen is None else P.read_bits_window(self_seen, origin, n)
  frontier = frontier_mask(_window_probs(global_map, origin, n), pc, extra) & free
  a = agent - origin
  near = cfg.min_distance / pc.cell_size
  # Frontier cells nearer than min_distance rank after every other one.
  penalty = 4.0 * n * n

  def score(d):
    s = jnp.where(frontier & (d >= 0), d, P.INF)
    return jnp.where(s < near, s + penalty, s)

  def stop(d, k):
    best = jnp.min(score(d))
    return (pc.method == "wavefront") & (best <= k + 1)

  d, _, _ = P.relax_until(P.init_field(free, a), pc, stop)
  s = score(d)
  k = jnp.argmin(s.reshape(-1))
  found = s.reshape(-1)[k] < P.INF
  cell = jnp.stack([k // n, k % n]).astype(jnp.int32) + origin
  cell = jnp.where(found, cell, agent)
  return cell, found, jnp.where(found, d.reshape(-1)[k] * pc.cell_size, P.INF)


def random_goal(key: jax.Array, global_map, region: Region = "map",
                cfg: P.PlannerConfig = P.PlannerConfig(), window: int | None = None,
                pose: jax.Array | None = None) -> jax.Array:
  """A uniformly random goal cell (the random-goals baseline).

  Region 'map': every cell of the map (or of the window) equally likely. Region 'known':
  every explored cell (explored prob > cfg.explored_threshold, free or obstacle) equally
  likely; where there is none, as 'map'. With `window` (cells, static) and `pose`, only the
  window x window cells centred on the agent (shifted inside the map) are drawn from.

  Args:
    key: PRNG key.
    global_map: stored global map (PackedMap or [M, M, 2]).
    region: 'map' or 'known'.

  Returns:
    [2] int32 global (row, col).
  """
  if region not in ("map", "known"):
    raise ValueError(f"random_goal: region must be 'map' or 'known'; got {region!r}")
  m = P.map_size_of(global_map)
  if window is None:
    start, w = jnp.zeros((2,), jnp.int32), m
  else:
    if pose is None:
      raise ValueError("random_goal: window needs the agent's pose")
    w = min(int(window), m)
    start = jnp.clip(P.agent_cell(pose, m, cfg.cell_size) - w // 2, 0, m - w)
  k_cell, k_known = jax.random.split(key)
  uniform = jax.random.randint(k_cell, (2,), 0, w, dtype=jnp.int32)
  if region == "map":
    return uniform + start
  if window is None:
    full = (registration.decode_map(global_map) if P.is_packed(global_map)
            else _probs(jnp.asarray(global_map)))
    explored = full[..., 1]
  else:
    explored = _window_probs(global_map, start, w)[..., 1]
  known = (explored > cfg.explored_threshold).reshape(-1)
  count = jnp.sum(known, dtype=jnp.int32)
  r = jax.random.randint(k_known, (), 0, jnp.maximum(count, 1), dtype=jnp.int32)
  idx = jnp.searchsorted(jnp.cumsum(known, dtype=jnp.int32), r, side="right")
  idx = jnp.clip(idx, 0, w * w - 1).astype(jnp.int32)
  cell = jnp.stack([idx // w, idx % w]) + start
  return jnp.where(count > 0, cell, uniform + start)


def _cell_window(m, goal: jax.Array, half: int, size: int):
  """(start, offset of goal in it) of a (2 * half + 1)^2 window around goal, inside the map."""
  w = 2 * half + 1
  start = jnp.clip(goal - half, 0, size - w)
  return start, goal - start, w


def goal_reached(state: FrontierState, pose: jax.Array, map_size: int,
                 cfg: FrontierConfig = FrontierConfig()) -> jax.Array:
  """[] bool: the agent's position is within reach_distance of the goal cell's centre."""
  xy = P.cell_to_xy(state.goal, map_size, cfg.planner.cell_size)
  return jnp.linalg.norm(jnp.asarray(pose, jnp.float32)[:2] - xy) <= cfg.reach_distance


def goal_blocked(state: FrontierState, global_map, collision_map,
                 cfg: FrontierConfig = FrontierConfig()) -> jax.Array:
  """[] bool: the goal cell is not traversable now (reads a small window around it)."""
  pc = cfg.planner
  m = P.map_size_of(global_map)
  start, off, w = _cell_window(m, state.goal, pc.dilation_cells, m)
  win = P.read_map_window(global_map, start, w)
  free = P.traversable(win, P.read_bits_window(collision_map, start, w), pc)
  return ~free[off[0], off[1]]


def goal_explored(state: FrontierState, global_map,
                  cfg: FrontierConfig = FrontierConfig()) -> jax.Array:
  """[] bool: the goal cell is no longer a frontier cell (reads a 3 x 3 window)."""
  m = P.map_size_of(global_map)
  start, off, w = _cell_window(m, state.goal, 1, m)
  p = _window_probs(global_map, start, w)
  known = p[..., 1] > cfg.planner.explored_threshold
  nb = jnp.stack([known[off[0] - 1, off[1]], known[off[0] + 1, off[1]],
                  known[off[0], off[1] - 1], known[off[0], off[1] + 1]])
  # At the map's edge the window is shifted: its missing side reads as known (no frontier).
  edge = jnp.stack([state.goal[0] == 0, state.goal[0] == m - 1, state.goal[1] == 0,
                    state.goal[1] == m - 1])
  return jnp.all(nb | edge) | ~known[off[0], off[1]] | (p[off[0], off[1], 0]
                                                         > cfg.planner.obstacle_threshold)


def needs_retarget(state: FrontierState, global_map, collision_map, pose: jax.Array,
                   step: jax.Array, cfg: FrontierConfig = FrontierConfig(),
                   plan_failed: jax.Array | bool = False) -> tuple[jax.Array, jax.Array]:
  """The retarget rules (module docstring); cheap (small windows only).

  Args:
    step: [] int32 the env step.
    plan_failed: [] bool, the last plan towards state.goal failed.

  Returns:
    (retarget [] bool, failures [] int32 after counting this plan).
  """
  m = P.map_size_of(global_map)
  failures = jnp.where(jnp.asarray(plan_failed), state.failures + 1, 0).astype(jnp.int32)
  stale = goal_explored(state, global_map, cfg) & state.is_frontier
  if not cfg.retarget_when_explored:
    stale = jnp.bool_(False)
  retarget = (~state.active | goal_reached(state, pose, m, cfg)
              | goal_blocked(state, global_map, collision_map, cfg) | stale
              | (jnp.asarray(step) - state.since >= cfg.step_budget)
              | (failures >= cfg.max_failures))
  return retarget, failures


def frontier_goal(state: FrontierState, global_map, collision_map, pose: jax.Array,
                  step: jax.Array, key: jax.Array, cfg: FrontierConfig = FrontierConfig(),
                  plan_failed: jax.Array | bool = False, self_seen=None
                  ) -> tuple[jax.Array, FrontierState]:
  """The frontier baseline's goal for this step (one agent).

  Args:
    state: the current goal (`init_state()` at the episode start).
    global_map: stored global map (PackedMap or [M, M, 2]).
    collision_map: BitMap or [M, M] array.
    pose: [3] float32 map-frame pose.
    step: [] int32 env step.
    key: PRNG key (the random fallback goal).
    plan_failed: [] bool, the last plan towards state.goal failed.
    self_seen: optional cells counted as known (`nearest_frontier`).

  Returns:
    (goal [2] int32 global cell, new state).
  """
  retarget, failures = needs_retarget(state, global_map, collision_map, pose, step, cfg,
                                      plan_failed)
  cell, found, _ = nearest_frontier(global_map, collision_map, pose, cfg, self_seen)
  fallback = random_goal(key, global_map, cfg.fallback_region, cfg.planner,
                         window=cfg.planner.crop, pose=pose)
  new_goal = jnp.where(found, cell, fallback)
  goal = jnp.where(retarget, new_goal, state.goal)
  new = FrontierState(
      goal=goal.astype(jnp.int32),
      since=jnp.where(retarget, jnp.asarray(step, jnp.int32), state.since),
      failures=jnp.where(retarget, 0, failures).astype(jnp.int32),
      active=jnp.ones_like(state.active),
      is_frontier=jnp.where(retarget, found, state.is_frontier))
  return goal, new
