"""`jaxplore bench planner`: plans/s of the jitted, vmapped planner against CPU planners.

The problems are the ground truth of generated apartments: each apartment's occupancy grid
(`scenes.generate`) is resampled into the global-map frame of its first start pose
(`registration.gt_occupancy_to_global`), obstacle = code 2, explored = inside the apartment
(codes 1 and 2; outside stays unknown, which the planner counts as free), stored uint8
[M, M, 2] (M = 961 small, 2001 large). Plan i uses apartment i mod S (S = `--scenes`
distinct apartments, the map stack is vmapped over S and the plans over B / S, so no
map is copied per plan) with the agent on a random free cell and the goal on a random
cell of the apartment (free or not, as a global policy's goal: goals on obstacles exercise
the fallback rule); the seed fixes them.

JAX: `jax.jit(jax.vmap(jax.vmap(planner.plan)))`, compile timed apart (lower + compile),
`--warmup` warm-up calls (1), then `--repeats` timed calls, each ending in `block_until_ready`. Each row
also gives the relaxation steps the batch ran (the while loop runs until its slowest plan
is done) and XLA's count of bytes accessed per cell by one wavefront step (or one sweep) at
this crop: what bounds a GPU is memory traffic.

Peers, on the same problems in the same call (`--peers`): scikit-fmm (`skfmm.distance` on
the masked traversable crop from the goal, the Active Neural SLAM planner) and pyastar2d
(`astar_path`, 8-connected, the OccAnt-style A*), each followed by the same local-goal pick,
on all host cores (`--peer-workers`, 0 = os.cpu_count(), a process pool). They get the
planner's own traversable crop and the goal it used (after its fallback rule) as input, so
their time is the search alone (favourable to them): dilation, cropping and the fallback
search are not counted.

Rows (CSV via `common.finish`): impl, family, batch, crop, plans_per_s, ms_per_batch,
compile_s, steps_max (relaxation steps of the slowest plan in the batch), steps_mean,
step_bytes_per_cell, goal_reachable_share (JAX: plans whose requested goal was used as it is; the
rest fell back by rule), solved_share (peers: problems with a path), device, host_load (the
1-minute load average when measured: a shared CPU machine's numbers are only as good as its
idle cores), speedup_vs_<peer> (JAX rows: plans/s over the peer's at the largest batch).
"""
from __future__ import annotations

import concurrent.futures as futures
import dataclasses
import math
import multiprocessing
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.bench import common
from jaxplore.mapping import registration
from jaxplore.nav import planner as P
from jaxplore.scenes import generate

METHODS = ("wavefront", "sweep")
PEERS = ("scikit-fmm", "pyastar2d")


def make_problems(family: str, batch: int, scenes: int, seed: int = 0):
  """Maps [S, M, M, 2] uint8, collision maps [S, M, M] bool, poses [S, B/S, 3] float32,
  goals [S, B/S, 2] int32 (module docstring)."""
  s = math.gcd(batch, max(1, scenes))
  m = registration.MAP_SIZE[family] if hasattr(registration, "MAP_SIZE") else (
      961 if family == "small" else 2001)
  gcfg = registration.GlobalMapConfig(size=m, storage="uint8")
  base = generate.generate_batch(family, "val", list(range(s)))
  occ = np.asarray(jax.jit(jax.vmap(lambda o, p: registration.gt_occupancy_to_global(
      o, p, gcfg)))(jnp.asarray(base.occupancy), jnp.asarray(base.start_pose[:, 0])))
  maps = np.stack([(occ == 2), (occ != 0)], -1).astype(np.uint8) * 255
  rng = np.random.default_rng(seed)
  per = batch // s
  poses = np.zeros((s, per, 3), np.float32)
  goals = np.zeros((s, per, 2), np.int32)
  c = m // 2
  for i in range(s):
    fi, fj = np.nonzero(occ[i] == 1)
    ai, aj = np.nonzero(occ[i] != 0)
    k = rng.integers(0, len(fi), per)
    poses[i, :, 0] = (fj[k] - c) * 0.05
    poses[i, :, 1] = (fi[k] - c) * 0.05
    poses[i, :, 2] = rng.uniform(-np.pi, np.pi, per)
    g = rng.integers(0, len(ai), per)
    goals[i, :, 0], goals[i, :, 1] = ai[g], aj[g]
  return maps, np.zeros(occ.shape, bool), poses, goals


def _planner(cfg: P.PlannerConfig):
  inner = jax.vmap(lambda mp, cm, p, g: P.plan(mp, cm, p, g, cfg), in_axes=(None, None, 0, 0))
  return jax.jit(jax.vmap(inner))


def step_bytes(cfg: P.PlannerConfig) -> float | None:
  """XLA's bytes accessed per cell by one wavefront step (or one sweep) on a crop x crop
  field (the CPU client's count of the compiled program; each stencil read counted)."""
  n = cfg.crop
  d = jax.ShapeDtypeStruct((n, n), jnp.float32)
  free = jax.ShapeDtypeStruct((n, n), jnp.bool_)
  step = P._sweep if cfg.method == "sweep" else P._wavefront_step
  try:
    ca = jax.jit(lambda x, f: step(x, f, cfg.connectivity)).lower(d, free).compile(
        ).cost_analysis()
  except Exception:  # a backend without cost analysis: null, never guessed
    return None
  ca = ca[0] if isinstance(ca, (list, tuple)) and ca else ca
  b = ca.get("bytes accessed") if ca else None
  return float(b) / (n * n) if b else None


def measure_jax(cfg: P.PlannerConfig, problems, repeats: int, warmup: int = 1
                ) -> tuple[dict, dict]:
  """One row of the JAX planner at this batch, and the plans' outputs (numpy)."""
  maps, colls, poses, goals = (jnp.asarray(x) for x in problems)
  f = _planner(cfg)
  t = time.perf_counter()
  compiled = f.lower(maps, colls, poses, goals).compile()
  compile_s = time.perf_counter() - t
  for _ in range(warmup):   # allocations; on a CPU it may be skipped to save minutes
    out = jax.block_until_ready(compiled(maps, colls, poses, goals))
  times = []
  for _ in range(repeats):
    t = time.perf_counter()
    out = jax.block_until_ready(compiled(maps, colls, poses, goals))
    times.append(time.perf_counter() - t)
  run_s = float(np.mean(times))
  b = poses.shape[0] * poses.shape[1]
  steps = np.asarray(out.iterations)
  row = dict(impl=f"jax {cfg.method} (unroll {cfg.unroll})" if cfg.method == "wavefront"
             else f"jax {cfg.method}", batch=b, crop=cfg.crop, plans_per_s=b / run_s,
             ms_per_batch=1e3 * run_s, compile_s=compile_s, steps_max=int(steps.max()),
             steps_mean=float(steps.mean()), step_bytes_per_cell=step_bytes(cfg),
             goal_reachable_share=float(np.mean(np.asarray(out.reachable))),
             device=jax.devices()[0].device_kind)
  return row, jax.tree.map(np.asarray, out)


def peer_inputs(cfg: P.PlannerConfig, problems):
  """The planner's traversable crops [B, N, N] bool, agent and goal-used crop cells [B, 2]."""
  maps, colls, poses, goals = (jnp.asarray(x) for x in problems)
  m = maps.shape[1]

  def one(mp, cm, pose, goal):
    agent = P.agent_cell(pose, m, cfg.cell_size)
    origin, g, _ = P.crop_window(agent, goal, m, cfg)
    free = P.crop_traversable(mp, cm, origin, agent, cfg)
    return free, agent - origin, origin

  f = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, None, 0, 0))))
  free, agent, origin = f(maps, colls, poses, goals)
  n = cfg.crop
  return (np.asarray(free).reshape(-1, n, n), np.asarray(agent).reshape(-1, 2),
          np.asarray(origin).reshape(-1, 2))


# Process-pool workers: the problems arrive once per worker (initializer), tasks are ranges.
_PEER = {}


def _peer_init(free, agent, goal, local_steps):
  _PEER.update(free=free, agent=agent, goal=goal, local_steps=local_steps)


def _local_goal_from_path(path, local_steps):
  """The last path cell within local_steps cells along the path (as the JAX planner)."""
  if path is None or len(path) == 0:
    return None
  seg = np.hypot(*np.diff(path, axis=0).T) if len(path) > 1 else np.zeros(0)
  along = np.concatenate([[0.0], np.cumsum(seg)])
  return path[int(np.max(np.nonzero(along <= local_steps + 1e-4)[0]))]


def _solve_fmm(i):
  import skfmm
  free, a, g = _PEER["free"][i], _PEER["agent"][i], _PEER["goal"][i]
  phi = np.ones(free.shape)
  phi[g[0], g[1]] = -1.0
  dist = skfmm.distance(np.ma.MaskedArray(phi, ~free), dx=1.0)
  dd = np.ma.filled(dist, np.inf)
  # Steepest descent from the agent to the local goal (as the ANS planner's short-term goal).
  p = np.array(a)
  path = [p.copy()]
  n = free.shape[0]
  for _ in range(_PEER["local_steps"] + 1):
    i0, i1 = max(p[0] - 1, 0), min(p[0] + 2, n)
    j0, j1 = max(p[1] - 1, 0), min(p[1] + 2, n)
    win = dd[i0:i1, j0:j1]
    k = np.unravel_index(np.argmin(win), win.shape)
    q = np.array([i0 + k[0], j0 + k[1]])
    if win[k] >= dd[p[0], p[1]]:
      break
    p = q
    path.append(p.copy())
  return _local_goal_from_path(np.array(path), _PEER["local_steps"])


def _solve_astar(i):
  import pyastar2d
  free, a, g = _PEER["free"][i], _PEER["agent"][i], _PEER["goal"][i]
  weights = np.where(free, 1.0, np.inf).astype(np.float32)
  path = pyastar2d.astar_path(weights, tuple(int(x) for x in a), tuple(int(x) for x in g),
                              allow_diagonal=True)
  return _local_goal_from_path(path, _PEER["local_steps"])


def _peer_chunk(args):
  name, lo, hi = args
  fn = _solve_fmm if name == "scikit-fmm" else _solve_astar
  return [fn(i) for i in range(lo, hi)]


def measure_peer(name: str, free, agent, goal, cfg: P.PlannerConfig, workers: int) -> dict:
  """plans/s of a CPU planner on `workers` processes over the same problems."""
  b = free.shape[0]
  workers = workers or os.cpu_count() or 1
  chunks = [(name, lo, min(lo + max(1, b // (4 * workers)), b))
            for lo in range(0, b, max(1, b // (4 * workers)))]
  # spawn, not fork: forking a process that runs JAX's threads can deadlock.
  with futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_peer_init,
                                   initargs=(free, agent, goal, cfg.local_goal_steps)) as pool:
    list(pool.map(_peer_chunk, [(name, 0, 1)] * workers))      # start and import everywhere
    t = time.perf_counter()
    results = [r for chunk in pool.map(_peer_chunk, chunks) for r in chunk]
    run_s = time.perf_counter() - t
  return dict(impl=f"{name} x{workers} processes", batch=b, crop=cfg.crop, plans_per_s=b / run_s,
              ms_per_batch=1e3 * run_s, compile_s=0.0, steps_max=None, steps_mean=None,
              step_bytes_per_cell=None, solved_share=float(np.mean([r is not None for r in results])),
              device=f"cpu x{workers}")


FAMILIES = ("small", "large")
# The flags the CSV's command records, in the CLI's order (an empty value is left out).
COMMAND_FLAGS = ("batch", "crop", "family", "methods", "unroll", "peers", "peer_workers",
                 "scenes", "repeats", "warmup", "seed")


@dataclasses.dataclass(frozen=True)
class Options:
  """The flags of `jaxplore bench planner` (same names and defaults).

  Attributes:
    batch: comma-separated batch sizes, plans per call.
    crop: planning window side, cells (PlannerConfig validates it).
    family: apartment family, 'small' or 'large'.
    methods: comma-separated subset of METHODS (wavefront, sweep): distance-field methods.
    unroll: wavefront steps between stop checks.
    peers: comma-separated CPU planners of PEERS timed on the same problems ('' = none).
    peer_workers: peer processes (0 = all cores).
    scenes: distinct apartments over the batch, >= 1.
    repeats: timed calls per point, >= 1.
    warmup: untimed calls after compiling, >= 0.
    seed: seed of the agent and goal cells.
    csv: append the rows to this CSV file (None: no file).
    json: print the rows as JSON.
  """
  batch: str = "1,64,1024"
  crop: int = 256
  family: str = "small"
  methods: str = "wavefront"
  unroll: int = 8
  peers: str = "scikit-fmm,pyastar2d"
  peer_workers: int = 0
  scenes: int = 16
  repeats: int = 3
  warmup: int = 1
  seed: int = 0
  csv: str | None = None
  json: bool = False

  def __post_init__(self):
    common.batch_sizes(self.batch, example="1,64,1024")
    bad = [m for m in self.method_list if m not in METHODS]
    if bad or not self.method_list:
      raise ValueError(f"--methods={self.methods!r}: choose from {','.join(METHODS)}")
    if self.family not in FAMILIES:
      raise ValueError(f"--family={self.family!r} must be small or large")
    if self.repeats < 1:
      raise ValueError(f"--repeats={self.repeats} must be >= 1")
    if self.warmup < 0:
      raise ValueError(f"--warmup={self.warmup} must be >= 0")
    if self.scenes < 1:
      raise ValueError(f"--scenes={self.scenes} must be >= 1")
    bad = [p for p in self.peer_list if p not in PEERS]
    if bad:
      raise ValueError(f"--peers={self.peers!r}: choose from {','.join(PEERS)} ('' = none)")
    if self.peer_workers < 0:
      raise ValueError(f"--peer-workers={self.peer_workers} must be >= 0 (0 = all cores)")

  @property
  def batches(self) -> list[int]:
    """The batch sizes of `batch`, [int]."""
    return common.batch_sizes(self.batch)

  @property
  def method_list(self) -> list[str]:
    """The methods of `methods`, in the order given."""
    return common.comma_list(self.methods)

  @property
  def peer_list(self) -> list[str]:
    """The peers of `peers`, in the order given ([] for '')."""
    return common.comma_list(self.peers or "")


def main(opts: Options) -> list[dict]:
  """Runs `jaxplore bench planner`; returns the rows (also appended to opts.csv)."""
  batches, methods, peers = opts.batches, opts.method_list, opts.peer_list
  repeats, warmup, scenes, seed = opts.repeats, opts.warmup, opts.scenes, opts.seed
  # The default margin (20 cells), or crop / 8 for small crops; PlannerConfig validates crop
  # and unroll with named errors.
  margin = min(P.PlannerConfig.crop_margin, max(1, int(opts.crop) // 8))
  cfgs = {m: P.PlannerConfig(crop=opts.crop, crop_margin=margin, method=m,
                             unroll=opts.unroll) for m in methods}
  print(f"{'impl':>28} {'B':>5} {'plans/s':>12} {'ms/batch':>10} {'compile s':>9} "
        f"{'steps max':>9} {'mean':>7}", flush=True)

  def line(r):
    return (f"{r['impl']:>28} {r['batch']:>5} {r['plans_per_s']:>12,.1f} "
            f"{r['ms_per_batch']:>10.1f} {r['compile_s']:>9.1f} "
            f"{common.fmt(r['steps_max'], '9d')} {common.fmt(r['steps_mean'], '7.1f')}")

  rows, jax_rows, outs = [], [], {}
  for b in batches:
    problems = make_problems(opts.family, b, scenes, seed)
    for m in methods:
      try:
        row, out = measure_jax(cfgs[m], problems, repeats, warmup)
      except Exception as err:  # e.g. out of memory at a large batch: report, go on
        print(f"{m} batch {b}: failed: {type(err).__name__}: {str(err)[:300]}", flush=True)
        continue
      outs[b, m] = out
      row.update(family=opts.family, host_load=os.getloadavg()[0])
      rows.append(row)
      jax_rows.append(row)
      print(line(row), flush=True)
  if peers:
    b = max(batches)
    cfg = cfgs[methods[0]]
    problems = make_problems(opts.family, b, scenes, seed)
    out = outs.get((b, methods[0]))
    if out is None:   # the JAX point failed: the peers still get the planner's inputs
      out = jax.tree.map(np.asarray, _planner(cfg)(*(jnp.asarray(x) for x in problems)))
    free, agent, origin = peer_inputs(cfg, problems)
    goal = np.asarray(out.goal).reshape(-1, 2) - origin
    for name in peers:
      try:
        row = measure_peer(name, free, agent, goal, cfg, opts.peer_workers)
      except Exception as err:  # a peer that is not installed: say so, never invent a number
        print(f"{name}: unavailable: {type(err).__name__}: {err}", flush=True)
        continue
      row.update(family=opts.family, host_load=os.getloadavg()[0])
      rows.append(row)
      print(line(row), flush=True)
      key = "speedup_vs_" + name.replace("-", "_")
      for r in jax_rows:
        r[key] = r["plans_per_s"] / row["plans_per_s"]
    for r in jax_rows:
      print(f"{r['impl']} B={r['batch']}: " + ", ".join(
          f"{k[len('speedup_vs_'):]} x{v:.2f}" for k, v in r.items()
          if k.startswith("speedup_vs_")), flush=True)
  keys = []
  for r in rows:
    keys += [k for k in r if k not in keys]
  rows = [{k: r.get(k) for k in keys} for r in rows]   # one CSV header for every row
  command = common.command("planner", opts, COMMAND_FLAGS, omit=lambda k, v: v in (None, ""))
  return common.finish(rows, command, opts.csv, opts.json)
