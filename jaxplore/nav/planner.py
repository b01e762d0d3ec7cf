"""The navigator's planner on the accelerator: geodesic distance fields on the obstacle map.

One agent per call (the caller vmaps); no data-dependent shapes, so a batch of B plans is one
program. The pieces, in the order `plan` uses them:

Traversability (`traversable`). A cell is an obstacle when its occupied probability exceeds
`obstacle_threshold` AND its explored probability exceeds `explored_threshold` (0.6 and 0.6,
the authors' code); unknown cells count as free. Obstacles are dilated by `robot_radius`: a
cell is blocked when an obstacle cell's centre lies within robot_radius of its centre (a disc
of 37 cells at 0.18 m / 5 cm). Cells stamped in the collision map are blocked, undilated (the
stamp already has the robot's width; `stamp_collision`). So that the robot can always leave
the spot it stands on, cells within `agent_free_radius` of the agent's cell that are blocked
only by dilation count as free (raw obstacle and collision cells stay blocked), and the agent's
own cell is always free.

Graph. 8-connected (or 4-connected: `connectivity`) grid of the traversable cells, straight
moves 1 cell, diagonal moves sqrt(2) cells; a diagonal move needs both cells it passes between
to be traversable (no corner cutting: a diagonal gap between two blocked cells is closed).
Distances are computed in cells and reported in metres (x cell_size).

Crop (`crop_window`). The field is computed on a static crop x crop window of the map. Rule:
the goal is clipped into the map, then, if it is farther than R = crop - 1 - 2 * crop_margin
cells from the agent along a row or column, moved along the agent->goal line to the point
agent + round(t * (goal - agent)) with |.|_inf = R (`Plan.clamped`); the window is centred on
the agent and that goal (per axis, the spare cells crop - 1 - |goal - agent| split evenly, so
both are >= crop_margin cells from its edges) and then shifted inside the map. Cells outside
the window are blocked (the search never leaves it).

Distance field, from the AGENT: the wavefront (`method="wavefront"`, the default). d_0 = 0 at
the agent's cell, inf elsewhere; one relaxation step is the 8-neighbour min-plus update
d_{k+1}(v) = min(d_k(v), min_u d_k(u) + w(u, v)), so d_k(v) is exactly the shortest path that
uses at most k moves. Every move is >= 1 cell long, so a path of more than k moves is longer
than k + 1 cells: once d_k(goal) <= k + 1 it is exact (a certificate, checked every `unroll`
steps), and so is the field on every cell of a shortest path to the goal (each is nearer).
The loop (`lax.while_loop`) stops there, or when a step changes nothing (converged), or at
`max_iterations`. The steps to the certificate are d(agent, goal) / cell, between 1x and
1.41x the moves of the shortest path; under vmap the batch runs until its last plan is done.
The alternative (`method="sweep"`): one iteration is 8 directional sweeps (rows, columns and
both diagonals, each way), each a `lax.associative_scan` of the min-plus recurrence
x_j = min(x_{j-1} + w_j, c_j) with w = inf across blocked cells, so a straight run of any
length settles in one sweep and the sweeps needed are the turns of the path; it stops when a
sweep changes nothing (it has no certificate: it must converge).

Why from the agent (the brief said from the goal, as Active Neural SLAM does). The
unreachable-goal rule needs the agent's connected component. From the goal, an unreachable
goal costs three floods in a row (the goal's component, to learn that it misses the agent;
the agent's component; the fallback goal's field), and under vmap the whole batch waits for
its worst plan: 768 steps for 64 apartment plans whose reachable plans needed <= 330. From
the agent one field serves reachability, the fallback and the distance, so a batch costs
max(d(agent, goal) / cell, the agent component's eccentricity) steps. And the iteration cap
degrades gracefully: a capped plan heads for the reached cell nearest to the goal instead
of standing still. The path is then the goal's chain of predecessors, read backwards; it
is found by pointer doubling (`_path`), ~11 full-array gathers, not a walk of its length.

Why the wavefront is the default. On a GPU both methods are bound by memory traffic at
B = 1024. A wavefront step is one elementwise stencil (3 fusions in XLA's CPU program) that
reads the float32 field and the loop-invariant free mask and writes the field: ~9 bytes of
traffic per cell, the 9 reads of its stencil coming from cache. A sweep is 8 associative
scans of ~2 log2(crop) strided passes over (weight, value) pairs plus the skews that turn
diagonals into columns: 245 fusions at crop 256, and XLA's count of bytes accessed is 40x a
wavefront step's (2,177 vs 55 bytes per cell, both counted the same way, each stencil read
counted). On the 64 apartment plans of `jaxplore bench planner` (crop 256) the batch needed
14 sweeps against 328 wavefront steps, so a sweep would have to cost < 23 wavefront steps
to win; it costs ~40 (more, counting the wavefront's cached stencil reads as the one read
they are), and it cannot stop at the goal's certificate. On the CPU it is 3.4x slower at
batch 64 and 8x at batch 1 (benchmarks/results/planner.csv).

Cost per plan (wavefront): iterations x crop^2 cell updates, iterations ~ d(agent, goal) /
cell_size rounded up to `unroll` (a 5 m path: ~100 steps; crop 256: 65,536 cells, ~9 bytes
each per step, ~59 MB of memory traffic per plan). A batch runs its slowest plan's steps:
328 for 64 and 360 for 1,024 plans at crop 256 in the small apartments (bench; means 150
and 142), so B = 1024 moves ~217 GB, an estimated ~70 ms (~15,000 plans/s) at an H100's
~3 TB/s: an estimate, no GPU ran this code. Plus once per plan: the dilation (a 37-cell
disc over a (crop + 6)^2 bool window), two argmins over the crop (goal snapping,
fallback), the predecessor pass, ~11 doubling gathers, a path_cells-step walk, and the
local-goal field (local_window^2 cells, ~100 steps: 1/16 of a crop-256 step each). So the
navigator cannot re-plan every step at 20,000 frames/s with B = 1024 (a step has ~51 ms for
everything): re-planning every k = 25 steps (with each new global goal) costs ~3 ms a step,
with `advance` moving the local goal along the stored 160-cell path in between (a
local-window field each step). A lower `max_iterations` bounds a batch's cost outright.
CPU rows: benchmarks/results/planner.csv (`jaxplore bench planner`).

Goals that cannot be reached (rule, tested). The goal g (after the crop rule) is first
snapped to the traversable cell of the crop nearest to it in Euclidean distance (g itself if
traversable). If the field reaches that cell, it is the goal used: when it is reachable it is
also the reachable cell nearest to g. Otherwise (the field converged without it) the goal
used is the reached cell nearest to g (Euclidean; ties to the lowest row, then column): the
reachable cell nearest to g. `reachable` says whether g itself was reachable and used. If
`max_iterations` stops the field first, the same rule picks among the cells reached so far.

Path and local goal. `path` holds the first `path_cells` cells of a shortest path (agent
first), -1 after the goal. The local goal is the last path cell whose distance along the
path from the agent is <= local_goal_distance (1.25 m, the paper; the authors' code 0.5 m),
or the goal if it is nearer: a point of the shortest path within that distance.

Local-policy reward. `Plan.local_field` holds the geodesic distance to the local goal over
a `local_window`^2 window around it (converged there); the caller reads d(t) with
`geodesic_distance_to(plan.local_field, agent_cell, plan.local_origin)` and rewards
d(t-1) - d(t) (inf once the agent leaves the window: clip it).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxplore.mapping import registration

INF = float("inf")
SQRT2 = float(np.float32(math.sqrt(2.0)))
BLOCKED = -1.0  # field value of a blocked cell (any negative value means blocked)

# Neighbour order of the descent (ties go to the first): straight moves, then diagonals.
_STRAIGHT = ((-1, 0), (1, 0), (0, -1), (0, 1))
_DIAGONAL = ((-1, -1), (-1, 1), (1, -1), (1, 1))

Method = Literal["wavefront", "sweep"]


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
  """Planner settings (module docstring). Lengths in metres, sizes in cells."""
  obstacle_threshold: float = 0.6    # occupied prob above which an explored cell is obstacle
  explored_threshold: float = 0.6    # explored prob above which a cell is known
  robot_radius: float = 0.18         # m; obstacles are dilated by it
  agent_free_radius: float = 0.18    # m; dilation-only cells this near the agent stay free
  cell_size: float = 0.05            # m per cell, the global map's
  crop: int = 256                    # side of the planning window, cells (static)
  crop_margin: int = 20              # cells kept between agent/goal and the window edge
  connectivity: int = 8              # 4 or 8
  method: Method = "wavefront"
  max_iterations: int = 1024         # wavefront steps (method sweep: sweeps) per field
  unroll: int = 8                    # wavefront steps between two stopping checks
  local_goal_distance: float = 1.25  # m along the path (paper 1.25; authors' code 0.5)
  path_cells: int = 160              # path cells returned (>= local goal steps + 1; 160
                                     # lets `advance` serve 25 steps of 0.25 m)
  local_window: int = 64             # side of the local-goal field's window, cells
  # Collision stamp, robot frame: forward in [near, far], lateral in [-half_width, half_width].
  collision_near: float = 0.10
  collision_far: float = 0.30
  collision_half_width: float = 0.10

  def __post_init__(self):
    def need(ok, name, expected):
      if not ok:
        raise ValueError(f"PlannerConfig.{name} must be {expected}; got {getattr(self, name)!r}")
    need(0.0 <= self.obstacle_threshold < 1.0, "obstacle_threshold", "in [0, 1)")
    need(0.0 <= self.explored_threshold < 1.0, "explored_threshold", "in [0, 1)")
    need(self.cell_size > 0.0, "cell_size", "> 0")
    need(self.robot_radius >= 0.0, "robot_radius", ">= 0")
    need(self.agent_free_radius >= 0.0, "agent_free_radius", ">= 0")
    need(isinstance(self.crop, int) and self.crop >= 8, "crop", "an int >= 8")
    need(isinstance(self.crop_margin, int) and 1 <= self.crop_margin
         and self.crop - 1 - 2 * self.crop_margin >= 1, "crop_margin",
         f"an int in [1, {(self.crop - 2) // 2}] for crop {self.crop}")
    need(self.connectivity in (4, 8), "connectivity", "4 or 8")
    need(self.method in ("wavefront", "sweep"), "method", "'wavefront' or 'sweep'")
    need(isinstance(self.max_iterations, int) and self.max_iterations >= 1, "max_iterations",
         "an int >= 1")
    need(isinstance(self.unroll, int) and self.unroll >= 1, "unroll", "an int >= 1")
    need(self.local_goal_distance >= 0.0, "local_goal_distance", ">= 0")
    need(isinstance(self.path_cells, int) and self.path_cells >= self.local_goal_steps + 1,
         "path_cells", f"an int >= {self.local_goal_steps + 1} (local_goal_distance / "
         "cell_size + 1: the local goal must lie on the returned path)")
    need(isinstance(self.local_window, int)
         and 2 * self.local_goal_steps + 3 <= self.local_window <= self.crop, "local_window",
         f"an int in [{2 * self.local_goal_steps + 3}, crop = {self.crop}] (it must hold the "
         "local goal's neighbourhood of local_goal_distance)")
    need(0.0 <= self.collision_near < self.collision_far, "collision_near",
         f">= 0 and < collision_far ({self.collision_far})")
    need(self.collision_half_width >= 0.0, "collision_half_width", ">= 0")

  @property
  def local_goal_steps(self) -> int:
    """Most moves a path can make within local_goal_distance (all straight)."""
    return int(math.floor(self.local_goal_distance / self.cell_size + 1e-6))

  @property
  def dilation_cells(self) -> int:
    """Halo of the dilation disc, cells (3 for 0.18 m at 5 cm)."""
    return int(math.floor(self.robot_radius / self.cell_size + 1e-6))


@struct.dataclass
class Plan:
  """One agent's plan. Cells are global-map (row, col) int32; metres in the map frame.

  Attributes:
    local_goal: [2] float32 (x, y) m of the local goal's cell centre.
    local_goal_cell: [2] int32.
    path: [P, 2] int32, P = cfg.path_cells: the shortest path from the agent's cell (first)
      towards the goal, -1 after the goal (or truncated at P cells).
    path_length: [] int32 valid cells of `path`.
    distance: [] float32 m, geodesic distance agent -> goal used.
    reachable: [] bool, the goal after the crop rule is reachable and was used as it is.
    goal: [2] int32 the goal used (after the crop rule and the unreachable-goal rule).
    clamped: [] bool, the requested goal was moved into the crop.
    converged: [] bool, the goal's distance was certified or the field converged (False:
      the iteration cap stopped it; the goal is then the reached cell nearest to it).
    iterations: [] int32 relaxation steps (method sweep: sweeps) taken.
    field: [crop, crop] float32 m, geodesic distance from the AGENT (inf: blocked or not
      reached; exact up to the goal's distance when converged).
    origin: [2] int32 global cell of field[0, 0].
    local_field: [W, W] float32 m, W = cfg.local_window: geodesic distance to the local
      goal (converged over the window; inf outside it, blocked or cut off) for the local
      policy's reward d(t-1) - d(t) (`geodesic_distance_to`).
    local_origin: [2] int32 global cell of local_field[0, 0].
    free: [crop, crop] bool, the traversable cells the plan used (for `advance`).
  """
  local_goal: jax.Array
  local_goal_cell: jax.Array
  path: jax.Array
  path_length: jax.Array
  distance: jax.Array
  reachable: jax.Array
  goal: jax.Array
  clamped: jax.Array
  converged: jax.Array
  iterations: jax.Array
  field: jax.Array
  origin: jax.Array
  local_field: jax.Array
  local_origin: jax.Array
  free: jax.Array


# ------------------------------------------------------------------------------------------
# Cells and frames.


def agent_cell(pose: jax.Array, map_size: int, cell_size: float = 0.05) -> jax.Array:
  """(row, col) int32 [2] of the cell holding a map-frame pose (x m, y m, ...), clipped into
  the map; a non-finite pose reads as the map centre."""
  xy = jnp.nan_to_num(jnp.asarray(pose, jnp.float32)[:2], nan=0.0, posinf=0.0, neginf=0.0)
  q = jnp.clip(xy / cell_size, -map_size, map_size)   # far-off poses must not overflow int32
  c = map_size // 2
  col = jnp.floor(q[0] + 0.5).astype(jnp.int32) + c
  row = jnp.floor(q[1] + 0.5).astype(jnp.int32) + c
  return jnp.clip(jnp.stack([row, col]), 0, map_size - 1)


def cell_to_xy(cell: jax.Array, map_size: int, cell_size: float = 0.05) -> jax.Array:
  """Map-frame (x, y) float32 [2] metres of a (row, col) cell centre."""
  c = map_size // 2
  cell = jnp.asarray(cell)
  return jnp.stack([(cell[1] - c), (cell[0] - c)]).astype(jnp.float32) * cell_size


def crop_window(agent: jax.Array, goal: jax.Array, map_size: int,
                cfg: PlannerConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The crop rule (module docstring).

  Args:
    agent: [2] int32 agent cell (inside the map).
    goal: [2] int32 requested goal cell (anywhere; clipped into the map first).

  Returns:
    origin: [2] int32 global cell of the window's [0, 0] (window inside the map).
    goal_in: [2] int32 goal after clipping into the map and clamping along the line.
    clamped: [] bool, goal_in differs from the requested goal.
  """
  n = cfg.crop
  agent = jnp.asarray(agent, jnp.int32)
  req = jnp.asarray(goal, jnp.int32)
  g = jnp.clip(req, 0, map_size - 1)
  reach = n - 1 - 2 * cfg.crop_margin
  delta = g - agent
  span = jnp.max(jnp.abs(delta))
  t = jnp.minimum(1.0, reach / jnp.maximum(span, 1).astype(jnp.float32))
  step = jnp.round(t * delta.astype(jnp.float32)).astype(jnp.int32)
  step = jnp.clip(step, -reach, reach)   # float round-off never crosses the bound
  g = agent + step
  lo = jnp.minimum(agent, g)
  slack = n - 1 - jnp.abs(step)            # >= 2 * crop_margin
  origin = jnp.clip(lo - slack // 2, 0, map_size - n)
  return origin, g, jnp.any(g != req)


# ------------------------------------------------------------------------------------------
# Traversability.


def _obstacle_probs(m: jax.Array, cfg: PlannerConfig) -> jax.Array:
  """[..., H, W] bool obstacle from a [H, W, 2] map (any storage) or [H, W] probabilities."""
  if m.dtype == jnp.bool_:
    return m if m.ndim == 2 else m[..., 0] & m[..., 1]
  p = m.astype(jnp.float32) / 255.0 if m.dtype == jnp.uint8 else m.astype(jnp.float32)
  if m.ndim == 3:
    return (p[..., 0] > cfg.obstacle_threshold) & (p[..., 1] > cfg.explored_threshold)
  return p > cfg.obstacle_threshold


def _disc_offsets(radius_cells: float) -> list[tuple[int, int]]:
  """Integer offsets (di, dj) with di^2 + dj^2 <= radius^2 (cell centres within radius)."""
  h = int(math.floor(radius_cells + 1e-6))
  r2 = radius_cells * radius_cells + 1e-6
  return [(di, dj) for di in range(-h, h + 1) for dj in range(-h, h + 1)
          if di * di + dj * dj <= r2]


def dilate(obstacle: jax.Array, radius_cells: float) -> jax.Array:
  """[H, W] bool: cells with an obstacle cell centre within radius_cells (beyond the edge:
  no obstacle). A disc is the union of its rows, so each row's span is one horizontal OR
  (shared between rows of equal span) shifted vertically."""
  h = int(math.floor(radius_cells + 1e-6))
  if h == 0:
    return obstacle
  rows, cols = obstacle.shape
  p = jnp.pad(obstacle, h)
  spans = {}
  for di, dj in _disc_offsets(radius_cells):
    spans[di] = max(spans.get(di, 0), abs(dj))
  horiz = {}
  for w in sorted(set(spans.values())):
    acc = p[:, h - w:h - w + cols]
    for dj in range(-w + 1, w + 1):
      acc = acc | p[:, h + dj:h + dj + cols]
    horiz[w] = acc                                  # [rows + 2h, cols]
  out = jnp.zeros((rows, cols), bool)
  for di, w in spans.items():
    out = out | horiz[w][h + di:h + di + rows]
  return out


def _free_near(shape, centre: jax.Array, radius_cells: float) -> jax.Array:
  """[H, W] bool: cells whose centre is within radius_cells of cell `centre` (and it)."""
  i = jnp.arange(shape[0])[:, None] - centre[0]
  j = jnp.arange(shape[1])[None, :] - centre[1]
  return (i * i + j * j).astype(jnp.float32) <= radius_cells * radius_cells + 1e-6


def traversable(global_map_or_obstacle_probs: jax.Array, collision_map: jax.Array | None,
                cfg: PlannerConfig = PlannerConfig(),
                agent: jax.Array | None = None) -> jax.Array:
  """Cells the robot centre may occupy (module docstring, "Traversability").

  Args:
    global_map_or_obstacle_probs: [H, W, 2] map (uint8 p * 255, or float / bf16 probs;
      channels obstacle, explored), or [H, W] obstacle probabilities (all taken as explored),
      or [H, W] bool obstacles. Any window of the map (beyond its edge: no obstacle).
    collision_map: [H, W] bool / uint8 (nonzero = stamped), or None.
    cfg: thresholds, robot radius, agent_free_radius.
    agent: optional [2] int32 agent cell in this array's coordinates: applies the agent rule.

  Returns:
    [H, W] bool, True = traversable.
  """
  obstacle = _obstacle_probs(jnp.asarray(global_map_or_obstacle_probs), cfg)
  if obstacle.ndim != 2:
    raise ValueError(f"traversable: global_map_or_obstacle_probs must be [H, W, 2] or [H, W]; "
                     f"got shape {tuple(jnp.shape(global_map_or_obstacle_probs))}")
  blocked_raw = obstacle
  if collision_map is not None:
    if collision_map.shape != obstacle.shape:
      raise ValueError(f"traversable: collision_map must be {obstacle.shape}; got "
                       f"{collision_map.shape}")
    blocked_raw = blocked_raw | (jnp.asarray(collision_map) != 0)
  blocked = dilate(obstacle, cfg.robot_radius / cfg.cell_size) | blocked_raw
  if agent is not None:
    agent = jnp.asarray(agent, jnp.int32)
    near = _free_near(obstacle.shape, agent, cfg.agent_free_radius / cfg.cell_size)
    blocked = jnp.where(near & ~blocked_raw, False, blocked)
    here = _free_near(obstacle.shape, agent, 0.0)
    blocked = blocked & ~here
  return ~blocked


def stamp_collision(collision_map: jax.Array, pose: jax.Array,
                    cfg: PlannerConfig = PlannerConfig(),
                    collided: jax.Array | bool = True) -> jax.Array:
  """Marks the cells just in front of a robot that failed to move.

  The rectangle, in the robot frame at `pose`: forward in [collision_near, collision_far]
  (0.10-0.30 m: where the 0.25 m step would have taken the body's front), lateral in
  [-collision_half_width, collision_half_width] (+-0.10 m). A cell is stamped when its centre
  lies in it. Only a small window around the robot is read and written.

  Args:
    collision_map: a `registration.BitMap` or [M, M] bool / uint8 (nonzero = stamped), the
      global map's indexing.
    pose: [3] float32 map-frame pose (x m, y m, yaw rad); non-finite: nothing is stamped.
    collided: [] bool, stamp only if True (so the caller need not select whole maps).

  Returns:
    the map, same type and dtype, with the stamp added (cells are never cleared).
  """
  m = map_size_of(collision_map)
  pose = jnp.asarray(pose, jnp.float32)
  ok = jnp.all(jnp.isfinite(pose)) & jnp.asarray(collided)
  pose = jnp.where(jnp.isfinite(pose), pose, 0.0)
  reach = math.hypot(cfg.collision_far, cfg.collision_half_width) / cfg.cell_size
  half = int(math.ceil(reach)) + 1
  w = min(2 * half + 1, m)
  centre = agent_cell(pose, m, cfg.cell_size)
  start = jnp.clip(centre - w // 2, 0, m - w)
  c = m // 2
  idx = jnp.arange(w)
  y = (start[0] + idx - c).astype(jnp.float32)[:, None] * cfg.cell_size - pose[1]
  x = (start[1] + idx - c).astype(jnp.float32)[None, :] * cfg.cell_size - pose[0]
  cos, sin = jnp.cos(pose[2]), jnp.sin(pose[2])
  fwd = cos * x + sin * y
  lat = -sin * x + cos * y
  eps = 1e-4  # cells exactly on the rectangle's edge count as inside despite round-off
  inside = ((fwd >= cfg.collision_near - eps) & (fwd <= cfg.collision_far + eps)
            & (jnp.abs(lat) <= cfg.collision_half_width + eps) & ok)
  if is_bitmap(collision_map):
    old = registration.bitmap_read_window(collision_map, start, w)
    return registration.bitmap_write_window(collision_map, start, old | inside)
  old = jax.lax.dynamic_slice(collision_map, (start[0], start[1]), (w, w))
  new = jnp.where(inside, jnp.ones_like(old), old)
  return jax.lax.dynamic_update_slice(collision_map, new, (start[0], start[1]))


# ------------------------------------------------------------------------------------------
# Distance fields (in cells; blocked cells hold BLOCKED, unreached free cells inf).


def init_field(free: jax.Array, source: jax.Array) -> jax.Array:
  """[H, W] float32: 0 at `source` (if traversable), inf on free cells, BLOCKED elsewhere."""
  d = jnp.where(free, INF, BLOCKED).astype(jnp.float32)
  at = d[source[0], source[1]]
  return d.at[source[0], source[1]].set(jnp.where(at < 0, at, 0.0))


def _reached(x):
  """BLOCKED (negative) -> inf: the encoding inside the relaxation loop."""
  return jnp.where(x < 0, INF, x)


def _wavefront_step(d: jax.Array, free: jax.Array, connectivity: int) -> jax.Array:
  """One min-plus relaxation of every cell from its neighbours (one elementwise stencil).

  d: [H, W] float32 cells, inf where blocked or unreached; free: [H, W] bool, the loop
  invariant. The step reads d only through its values (blocked cells are inf, so their
  candidates are inf), never through a mask derived from d.
  """
  rows, cols = d.shape
  p = jnp.pad(d, 1, constant_values=INF)

  def tap(di, dj):
    return p[1 + di:1 + di + rows, 1 + dj:1 + dj + cols]

  cand = tap(*_STRAIGHT[0])
  for di, dj in _STRAIGHT[1:]:
    cand = jnp.minimum(cand, tap(di, dj))
  cand = cand + 1.0
  if connectivity == 8:
    pf = jnp.pad(free, 1)
    for di, dj in _DIAGONAL:
      ok = pf[1 + di:1 + di + rows, 1:1 + cols] & pf[1:1 + rows, 1 + dj:1 + dj + cols]
      cand = jnp.minimum(cand, jnp.where(ok, tap(di, dj), INF) + SQRT2)
  return jnp.where(free, jnp.minimum(d, cand), INF)


def _skew(x: jax.Array, fill) -> jax.Array:
  """[N, N] -> [N, 2N-1]: out[i, i + j] = x[i, j] (anti-diagonals become columns)."""
  n = x.shape[0]
  flat = jnp.pad(x, ((0, 0), (0, n)), constant_values=fill).reshape(-1)
  return flat[:n * (2 * n - 1)].reshape(n, 2 * n - 1)


def _unskew(y: jax.Array) -> jax.Array:
  n = y.shape[0]
  flat = jnp.pad(y.reshape(-1), (0, n))
  return flat.reshape(n, 2 * n)[:, :n]


def _minplus(a, b):
  """Composition of x -> min(x + a, b) maps: first (a1, b1), then (a2, b2)."""
  (a1, b1), (a2, b2) = a, b
  return a1 + a2, jnp.minimum(b1 + a2, b2)


def _line_sweep(value: jax.Array, weight: jax.Array, axis: int, reverse: bool) -> jax.Array:
  """x_j = min(x_{j-1} + weight_j, value_j) along `axis` (from the far end if reverse)."""
  _, x = jax.lax.associative_scan(_minplus, (weight, value), axis=axis, reverse=reverse)
  return x


def _sweep(d: jax.Array, free: jax.Array, connectivity: int) -> jax.Array:
  """One iteration of method 'sweep': rows, columns and both diagonals, both ways (d and
  free as in `_wavefront_step`)."""
  n = d.shape[0]
  v = d
  pf = jnp.pad(free, 1)

  def fr(di, dj):
    return pf[1 + di:1 + di + n, 1 + dj:1 + dj + n]

  def into(di, dj, length):
    """Cost of the move from v - (di, dj) into v (inf where not allowed)."""
    ok = free & fr(-di, -dj)
    if di and dj:
      ok = ok & fr(-di, 0) & fr(0, -dj)
    return jnp.where(ok, length, INF).astype(jnp.float32)

  for axis, (di, dj) in ((1, (0, 1)), (0, (1, 0))):
    v = _line_sweep(v, into(di, dj, 1.0), axis, False)     # left -> right / top -> bottom
    v = _line_sweep(v, into(-di, -dj, 1.0), axis, True)
  if connectivity == 8:
    # (i + 1, j - 1) moves keep i + j: skewed columns. Flipping columns first turns the
    # (i + 1, j + 1) diagonals into such anti-diagonals.
    for flip in (False, True):
      dj = 1 if flip else -1
      w_fwd, w_bwd = into(1, dj, SQRT2), into(-1, -dj, SQRT2)
      vv = v[:, ::-1] if flip else v
      if flip:
        w_fwd, w_bwd = w_fwd[:, ::-1], w_bwd[:, ::-1]
      y = _skew(vv, INF)
      y = _line_sweep(y, _skew(w_fwd, INF), 0, False)
      y = _line_sweep(y, _skew(w_bwd, INF), 0, True)
      vv = _unskew(y)
      v = vv[:, ::-1] if flip else vv
  return jnp.where(free, v, INF)


def _relax(d: jax.Array, free: jax.Array, cfg: PlannerConfig) -> tuple[jax.Array, int]:
  """One unit of work between stopping checks (d: inf-blocked cells), and its step count."""
  if cfg.method == "sweep":
    return _sweep(d, free, cfg.connectivity), 1
  # An inner loop, not Python unrolling: unrolled, XLA fuses each step into the next and
  # recomputes the previous steps' centre values there (CPU count: 85 instead of 22
  # flops per cell and step at 8 steps); a loop carry is materialised once per step.
  d = jax.lax.fori_loop(0, cfg.unroll, lambda _, x: _wavefront_step(x, free, cfg.connectivity),
                        d)
  return d, cfg.unroll


def _nearest(mask: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Cell of `mask` nearest to `target` (Euclidean; ties: lowest row, then column), found."""
  rows, cols = mask.shape
  i = jnp.arange(rows, dtype=jnp.int32)[:, None] - target[0]
  j = jnp.arange(cols, dtype=jnp.int32)[None, :] - target[1]
  d2 = jnp.where(mask, i * i + j * j, jnp.iinfo(jnp.int32).max)
  k = jnp.argmin(d2.reshape(-1))
  return jnp.stack([k // cols, k % cols]).astype(jnp.int32), jnp.any(mask)


def relax_until(d0: jax.Array, cfg: PlannerConfig, stop=None
                ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Relaxes a field in cells until it converges, `stop(d, k)` holds, or max_iterations.

  Args:
    d0: [H, W] float32 field in cells (`init_field`: 0 at sources, inf free, BLOCKED).
    stop: optional (field [H, W] in cells, inf where blocked or unreached; steps so far
      [] int32) -> [] bool, checked every unit of work (`unroll` wavefront steps or one
      sweep), e.g. a certificate.

  Returns:
    (field in cells [H, W], steps [] int32, stopped [] bool: converged or stop held).
  """
  # Inside the loop blocked cells are inf and the free mask is a separate loop invariant
  # (`_wavefront_step`); `stop` sees that encoding (no negative values).
  free = d0 >= 0

  def cond(s):
    return ~s[2] & (s[1] < cfg.max_iterations)

  def body(s):
    d, k, _ = s
    new, u = _relax(d, free, cfg)
    done = ~jnp.any(new != d)
    if stop is not None:
      done = done | stop(new, k + u)
    return new, k + u, done

  d, k, done = jax.lax.while_loop(cond, body,
                                  (_reached(d0), jnp.int32(0), jnp.bool_(False)))
  return jnp.where(free, d, BLOCKED), k, done


def distance_field(free: jax.Array, source: jax.Array, cfg: PlannerConfig = PlannerConfig(),
                   target: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Geodesic distance from one source cell over a traversable grid (one agent).

  Runs to convergence, or (wavefront, when `target` is given) until the target's distance is
  certified exact (module docstring), or max_iterations.

  Args:
    free: [H, W] bool traversable cells (a crop; beyond its edge is blocked). Method 'sweep'
      needs H == W.
    source: [2] int32 cell (a blocked source gives an all-inf field).
    target: optional [2] int32 cell to certify.

  Returns:
    field: [H, W] float32 metres (inf where blocked or unreachable).
    iterations: [] int32 relaxation steps (sweeps for method 'sweep').
    converged: [] bool, converged or target certified.
  """
  if cfg.method == "sweep" and free.shape[0] != free.shape[1]:
    raise ValueError(f"distance_field: method 'sweep' needs a square grid; got {free.shape}")
  source = jnp.asarray(source, jnp.int32)
  stop = None
  if target is not None and cfg.method == "wavefront":
    target = jnp.asarray(target, jnp.int32)

    def stop(d, k):
      dt = d[target[0], target[1]]
      return (dt >= 0) & (dt <= k + 1)

  d, k, done = relax_until(init_field(free, source), cfg, stop)
  return to_metres(d, cfg), k, done


def to_metres(d: jax.Array, cfg: PlannerConfig) -> jax.Array:
  """Field in cells (BLOCKED = negative) -> metres, inf where blocked or unreached."""
  return jnp.where(d < 0, INF, d * cfg.cell_size)


def _solve(free: jax.Array, agent: jax.Array, goal: jax.Array, cfg: PlannerConfig):
  """The field from the agent and the goal used (module docstring). Crop coordinates.

  Returns (field in cells [N, N], goal used [2], reachable, converged, iterations).
  """
  snapped, _ = _nearest(free, goal)   # the agent's cell is free, so one exists

  def stop(d, k):
    """The hop-count certificate at the snapped goal (wavefront only; sweeps converge)."""
    if cfg.method != "wavefront":
      return jnp.bool_(False)
    dg = d[snapped[0], snapped[1]]
    return (dg >= 0) & (dg <= k + 1)

  d, iterations, converged = relax_until(init_field(free, agent), cfg, stop)
  dg = d[snapped[0], snapped[1]]
  hit = (dg >= 0) & (dg < INF)
  # Otherwise: the reached cell nearest to the goal (the agent's own cell is always reached).
  fallback, _ = _nearest((d >= 0) & (d < INF), goal)
  used = jnp.where(hit, snapped, fallback)
  reachable = hit & jnp.all(snapped == goal)
  return d, used, reachable, converged, iterations


def _moves(connectivity: int):
  moves = list(_STRAIGHT) + (list(_DIAGONAL) if connectivity == 8 else [])
  return moves, [1.0 if 0 in m else SQRT2 for m in moves]


def _parents(d: jax.Array, cfg: PlannerConfig) -> jax.Array:
  """[N * N] int32 flat index of each cell's predecessor towards the source: the neighbour u
  minimising d(u) + w (ties: the first move of _STRAIGHT + _DIAGONAL); the cell itself for
  the source, blocked and unreached cells. One stencil pass."""
  rows, cols = d.shape
  p = jnp.pad(d, 1, constant_values=BLOCKED)

  def tap(di, dj):
    return p[1 + di:1 + di + rows, 1 + dj:1 + dj + cols]

  best = jnp.full(d.shape, INF, jnp.float32)
  arg = jnp.zeros(d.shape, jnp.int32)
  moves, lengths = _moves(cfg.connectivity)
  for k, ((di, dj), w) in enumerate(zip(moves, lengths)):
    nb = tap(di, dj)
    ok = nb >= 0
    if di and dj:
      ok = ok & (tap(di, 0) >= 0) & (tap(0, dj) >= 0)
    score = jnp.where(ok, nb, INF) + w
    better = score < best
    best = jnp.where(better, score, best)
    arg = jnp.where(better, k, arg)
  di = jnp.array([m[0] for m in moves], jnp.int32)[arg]
  dj = jnp.array([m[1] for m in moves], jnp.int32)[arg]
  idx = jnp.arange(rows * cols, dtype=jnp.int32).reshape(rows, cols)
  has = (d > 0) & (d < INF) & (best < INF)
  return jnp.where(has, idx + di * cols + dj, idx).reshape(-1)


def _doubling_rounds(n: int, cfg: PlannerConfig) -> int:
  """Pointer-doubling rounds that cover any parent chain: hops <= d / cell, and d <= k + 1
  (certified) or <= sqrt(2) k (converged after k steps) for the wavefront; N^2 bounds all."""
  hops = n * n
  if cfg.method == "wavefront":
    hops = min(hops, int(math.ceil(SQRT2 * cfg.max_iterations)) + 2)
  return max(1, int(math.ceil(math.log2(hops + 1))))


def _path(d: jax.Array, agent: jax.Array, goal: jax.Array, cfg: PlannerConfig):
  """The first `path_cells` cells of the shortest path agent -> goal on a field from the agent.

  The path is the goal's parent chain, reversed. Its part within path_cells - 1 cells of the
  agent (field value <= path_cells - 1, which holds at most that many moves) is found
  without walking the chain: pointers that stop at such cells are doubled (ptr <- ptr[ptr],
  `_doubling_rounds` full-array gathers), which jumps from the goal to the chain's first
  cell within reach (the anchor); the path_cells-step walk from the anchor back to the agent
  is then reversed.

  Returns (cells [P, 2] int32 crop coordinates from the agent, -1 padded; valid [P] bool).
  """
  n = d.shape[1]
  parent = _parents(d, cfg)
  idx = jnp.arange(d.size, dtype=jnp.int32)
  flat = d.reshape(-1)
  reach = cfg.path_cells - 1
  ptr = jnp.where((flat >= 0) & (flat <= reach), idx, parent)
  ptr = jax.lax.fori_loop(0, _doubling_rounds(n, cfg), lambda _, q: q[q], ptr)
  anchor = ptr[goal[0] * n + goal[1]]
  a_flat = agent[0] * n + agent[1]

  def step(c, _):
    nxt = parent[c]
    return nxt, c

  _, back = jax.lax.scan(step, anchor, None, length=cfg.path_cells)   # anchor ... agent
  at_agent = back == a_flat
  count = jnp.where(jnp.any(at_agent), jnp.argmax(at_agent) + 1, 0)  # cells anchor..agent
  i = jnp.arange(cfg.path_cells)
  fwd = back[jnp.clip(count - 1 - i, 0, cfg.path_cells - 1)]
  valid = i < count
  # A chain that does not reach the agent (cannot happen on a relaxed field): stay.
  valid = jnp.where(count > 0, valid, i == 0)
  fwd = jnp.where(count > 0, fwd, a_flat)
  cells = jnp.stack([fwd // n, fwd % n], axis=-1).astype(jnp.int32)
  return jnp.where(valid[:, None], cells, -1), valid


# The packed storages of `registration` (PackedMap, BitMap); looked up by name so that this
# module also runs against a registration without them.
_PACKED_TYPES = tuple(t for t in (getattr(registration, "PackedMap", None),) if t is not None)
_BITMAP_TYPES = tuple(t for t in (getattr(registration, "BitMap", None),) if t is not None)


def is_packed(m) -> bool:
  """A `registration.PackedMap`."""
  return isinstance(m, _PACKED_TYPES)


def is_bitmap(m) -> bool:
  """A `registration.BitMap`."""
  return isinstance(m, _BITMAP_TYPES)


def map_size_of(m) -> int:
  """M of a stored map (PackedMap, BitMap, or an [M, M, ...] array)."""
  return int(m.size) if (is_packed(m) or is_bitmap(m)) else int(m.shape[0])


def read_map_window(m, start: jax.Array, w: int) -> jax.Array:
  """Cells [start, start + w) of any stored map (start + w <= M): float32 [w, w, 2] from a
  PackedMap, else the raw slice ([w, w, 2] or [w, w], the map's dtype)."""
  if is_packed(m):
    return registration.read_window(m, start, w)
  if m.ndim == 3:
    return jax.lax.dynamic_slice(m, (start[0], start[1], 0), (w, w, m.shape[2]))
  return jax.lax.dynamic_slice(m, (start[0], start[1]), (w, w))


def read_bits_window(m, start: jax.Array, w: int) -> jax.Array:
  """bool [w, w] of a collision map (BitMap or [M, M] array, nonzero = stamped)."""
  if is_bitmap(m):
    return registration.bitmap_read_window(m, start, w)
  return jax.lax.dynamic_slice(m, (start[0], start[1]), (w, w)) != 0


def crop_traversable(global_map, collision_map, origin: jax.Array, agent: jax.Array,
                     cfg: PlannerConfig) -> jax.Array:
  """[crop, crop] bool `traversable` cells of the window at global cell `origin` (inside the
  map), obstacles beyond the window read through a dilation halo; agent: [2] int32 global
  cell for the agent rule."""
  m = map_size_of(global_map)
  n, h = cfg.crop, cfg.dilation_cells
  w = n + 2 * h
  start = jnp.clip(origin - h, 0, m - w)
  off = origin - start                       # where the crop sits in the haloed window
  win = read_map_window(global_map, start, w)
  coll = read_bits_window(collision_map, start, w)
  free = traversable(win, coll, cfg, agent - start)
  return jax.lax.dynamic_slice(free, (off[0], off[1]), (n, n))


def plan(global_map: jax.Array, collision_map: jax.Array, pose: jax.Array, goal: jax.Array,
         cfg: PlannerConfig = PlannerConfig()) -> Plan:
  """Plans from the agent's pose to a goal cell on the global map (one agent; vmap it).

  Args:
    global_map: the stored global map: a `registration.PackedMap`, or [M, M, 2] (uint8
      p * 255, bf16 or float32; channels obstacle, explored), or [M, M] obstacle
      probabilities or bool obstacles. Only the crop (plus the dilation halo) is read.
    collision_map: a `registration.BitMap`, or [M, M] bool / uint8, nonzero = stamped
      (`stamp_collision`).
    pose: [3] float32 map-frame pose (x m, y m, yaw rad).
    goal: [2] int32 requested goal cell (row, col), e.g. the global policy's.
    cfg: planner settings (static).

  Returns:
    A `Plan` (module docstring for every rule).
  """
  m = map_size_of(global_map)
  if not is_packed(global_map) and (
      global_map.ndim not in (2, 3) or global_map.shape[:2] != (m, m)
      or (global_map.ndim == 3 and global_map.shape[2] != 2)):
    raise ValueError(f"plan: global_map must be a PackedMap, [M, M, 2] or [M, M]; got shape "
                     f"{global_map.shape}")
  cm = map_size_of(collision_map)
  if cm != m or (not is_bitmap(collision_map) and collision_map.shape != (m, m)):
    raise ValueError(f"plan: collision_map must cover the {m} x {m} map (BitMap or array); "
                     f"got {collision_map.size if is_bitmap(collision_map) else collision_map.shape}")
  if m < cfg.crop + 2 * cfg.dilation_cells:
    raise ValueError(f"plan: a {m}-cell map is smaller than the crop of {cfg.crop} cells plus "
                     f"the {cfg.dilation_cells}-cell dilation halo on each side; lower "
                     "PlannerConfig.crop")
  agent = agent_cell(pose, m, cfg.cell_size)
  origin, goal_in, clamped = crop_window(agent, goal, m, cfg)
  free = crop_traversable(global_map, collision_map, origin, agent, cfg)
  a, g = agent - origin, goal_in - origin
  d, used, reachable, converged, iterations = _solve(free, a, g, cfg)
  cells, valid = _path(d, a, used, cfg)
  lg = cells[_local_goal_index(cells, valid, 0, cfg)]
  local_field, local_origin = _local_field(free, lg, cfg)
  return Plan(local_goal=cell_to_xy(lg + origin, m, cfg.cell_size),
              local_goal_cell=lg + origin,
              path=jnp.where(valid[:, None], cells + origin, -1),
              path_length=jnp.sum(valid).astype(jnp.int32),
              distance=d[used[0], used[1]] * cfg.cell_size, reachable=reachable,
              goal=used + origin, clamped=clamped, converged=converged,
              iterations=iterations, field=to_metres(d, cfg), origin=origin,
              local_field=local_field, local_origin=local_origin + origin, free=free)


def _local_goal_index(cells: jax.Array, valid: jax.Array, start: jax.Array,
                      cfg: PlannerConfig) -> jax.Array:
  """Index of the last valid path cell within local_goal_distance along the path from
  cells[start] (start itself if none further is)."""
  steps = jnp.where(valid[1:, None] & valid[:-1, None], cells[1:] - cells[:-1], 0)
  along = jnp.concatenate([jnp.zeros((1,), jnp.float32), jnp.cumsum(
      jnp.sqrt(jnp.sum(steps * steps, -1).astype(jnp.float32)))])
  i = jnp.arange(cells.shape[0])
  within = valid & (i >= start) & (
      along - along[start] <= cfg.local_goal_distance / cfg.cell_size + 1e-4)
  return jnp.max(jnp.where(within, i, start))


def _local_field(free: jax.Array, lg: jax.Array, cfg: PlannerConfig):
  """Field in metres to crop cell lg over the local_window^2 window around it, and the
  window's crop-coordinate origin."""
  w = cfg.local_window
  start = jnp.clip(lg - w // 2, 0, cfg.crop - w)
  window = jax.lax.dynamic_slice(free, (start[0], start[1]), (w, w))
  ld, _, _ = relax_until(init_field(window, lg - start), cfg)
  return to_metres(ld, cfg), start


def advance(stored: Plan, pose: jax.Array, map_size: int,
            cfg: PlannerConfig = PlannerConfig()) -> Plan:
  """Moves the local goal along a stored plan's path, for the steps between two `plan`s.

  From the path cell nearest to the agent (Euclidean; ties: the earliest), the local goal
  becomes the last path cell within local_goal_distance along the path, and its field is
  recomputed on the stored traversable crop (local_window^2 cells, no crop-size field).
  The path must reach far enough: with a re-plan every k steps of <= 0.25 m, path_cells >=
  local_goal_distance / cell + k * 0.25 / cell (160 for k = 25 at 5 cm). Obstacles seen
  since the plan are not avoided until the next `plan`. For the reward, read the new local
  field at the previous and the current cell (the goal changed between them).

  Args:
    stored: a `Plan` from `plan` with the same cfg.
    pose: [3] float32 map-frame pose now.
    map_size: M of the global map (static).

  Returns:
    the Plan with local_goal, local_goal_cell, local_field and local_origin replaced.
  """
  agent = agent_cell(pose, map_size, cfg.cell_size)
  valid = jnp.arange(cfg.path_cells) < stored.path_length
  rel = stored.path - agent
  d2 = jnp.where(valid, jnp.sum(rel * rel, -1), jnp.iinfo(jnp.int32).max)
  cells = stored.path - stored.origin
  lg = cells[_local_goal_index(cells, valid, jnp.argmin(d2), cfg)]
  local_field, local_origin = _local_field(stored.free, lg, cfg)
  return stored.replace(local_goal=cell_to_xy(lg + stored.origin, map_size, cfg.cell_size),
                        local_goal_cell=lg + stored.origin, local_field=local_field,
                        local_origin=local_origin + stored.origin)


def geodesic_distance_to(field: jax.Array, cell: jax.Array,
                         origin: jax.Array | None = None) -> jax.Array:
  """[] float32 m: a field's value at a global cell (inf outside the field's window).

  Args:
    field: [H, W] float32 metres (`Plan.field`, or `distance_field`'s).
    cell: [2] int32 (row, col) global cell.
    origin: [2] int32 global cell of field[0, 0] (`Plan.origin`); None = (0, 0).
  """
  cell = jnp.asarray(cell, jnp.int32)
  rel = cell if origin is None else cell - jnp.asarray(origin, jnp.int32)
  inside = (rel[0] >= 0) & (rel[0] < field.shape[0]) & (rel[1] >= 0) & (rel[1] < field.shape[1])
  r = jnp.clip(rel, 0, jnp.array(field.shape[:2]) - 1)
  return jnp.where(inside, field[r[0], r[1]], INF)
