"""Fuzzing the simulator: random actions from poses next to obstacles, every step checked.

Robots start where contacts happen (footprint 0-30 cm from an obstacle, random heading) in
many apartments and take random actions, `invalid_fraction` of them out of range (negative,
3, 7, the int32 extremes), the valid ones biased to forward so the robots keep driving into
walls and furniture. After EVERY step, on device, each robot's footprint (a disc of
`robot_radius` at the true pose) is measured against the exact signed distance to every
obstacle rectangle of its apartment (`ground_truth.obstacle_distance`), and the action rule
is checked: an invalid action is flagged, never collides, and does not drive the robot.

    cfg = FuzzConfig(family="small", batch=4096, steps=256)
    report = run(cfg)          # report["worst_penetration_m"], report["env_steps"], ...

Steps run in jitted chunks of `chunk` steps (`lax.scan`, state donated); each chunk returns
per-robot reductions only, so host traffic does not grow with the step count. The CPU test
(tests/sim/test_fuzz.py) keeps the trajectories and re-checks every step with numpy;
`scripts/fuzz_sim.py` is the long run.
"""
from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.scenes import generate, raster, types
from jaxplore.sim import ground_truth, wrappers
from jaxplore.sim.env import NUM_ACTIONS, EnvConfig, LocoBotEnv

# Out-of-range int32 actions drawn by the fuzz (dtype rules are unit-tested: tests/sim).
INVALID_ACTIONS = (-1, 3, 4, 7, -(2**31), 2**31 - 1)


@dataclasses.dataclass(frozen=True)
class FuzzConfig:
  """One fuzz run.

  Attributes:
    family, split: which apartments; `scenes` distinct ones of the family (indices
      0..scenes-1), tiled over the batch. family "both": `scenes` of each family, the small
      ones re-slotted to the large capacity (types.pad_scene: same geometry) so both run in
      one compiled program.
    batch: robots stepped together (one vmap); steps: actions per robot; chunk: steps per
      jitted call (a divisor is not needed: the last chunk is shorter).
    invalid_fraction: share of out-of-range actions; forward_fraction: share of forward
      among the valid ones (the rest turn left or right equally).
    near: (lo, hi) metres between the start footprint and the nearest obstacle.
    keep_trajectories: also return every step's pose and action (host memory: T x B).
    seed: start poses and actions are a function of it.
  """
  family: str = "small"
  split: types.Split = "train"
  scenes: int = 16
  batch: int = 16
  steps: int = 200
  chunk: int = 100
  invalid_fraction: float = 0.2
  forward_fraction: float = 0.6
  near: tuple[float, float] = (0.0, 0.3)
  keep_trajectories: bool = False
  seed: int = 0

  def __post_init__(self):
    for name in ("scenes", "batch", "steps", "chunk"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"FuzzConfig.{name}={getattr(self, name)} must be >= 1")
    if not 0.0 <= self.invalid_fraction <= 1.0 or not 0.0 <= self.forward_fraction <= 1.0:
      raise ValueError("FuzzConfig.invalid_fraction and forward_fraction must lie in [0, 1], "
                       f"got {self.invalid_fraction}, {self.forward_fraction}")
    if self.family not in ("small", "large", "both"):
      raise ValueError(f"FuzzConfig.family={self.family!r}: choose small, large or both")
    if not 0.0 <= self.near[0] < self.near[1]:
      raise ValueError(f"FuzzConfig.near={self.near} must be (lo, hi) with 0 <= lo < hi metres")


def _rect_distance_np(xy: np.ndarray, scene: types.Scene) -> np.ndarray:
  """[N] float64 signed distance, metres, from points xy [N, 2] to the nearest obstacle."""
  used = np.asarray(scene.obstacle_half)[:, 0] > 0
  c = np.asarray(scene.obstacle_center, np.float64)[used]
  h = np.asarray(scene.obstacle_half, np.float64)[used]
  yaw = np.asarray(scene.obstacle_yaw, np.float64)[used]
  d = xy[:, None, :] - c[None]
  co, si = np.cos(yaw), np.sin(yaw)
  qx = np.abs(co * d[..., 0] + si * d[..., 1]) - h[:, 0]
  qy = np.abs(-si * d[..., 0] + co * d[..., 1]) - h[:, 1]
  sd = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
  return sd.min(axis=1)


def hazard_starts(scene: types.Scene, n: int, rng: np.random.Generator, radius: float,
                  near: tuple[float, float]) -> np.ndarray:
  """[n, 3] float32 poses whose footprint clears every obstacle by a distance in `near`.

  Candidates are free cells whose grid clearance is within `near` (plus a cell of slack) of
  the footprint; each is accepted only after the exact distance test, so every start is a
  valid state (footprint outside all obstacles), random heading.
  """
  occ = np.asarray(scene.occupancy)
  clear = raster.clearance(occ)
  cs = types.CELL_SIZE
  lo, hi = radius + near[0], radius + near[1]
  cells = np.flatnonzero(((clear >= lo) & (clear <= hi + cs)).ravel())
  if cells.size == 0:
    raise ValueError(f"no free cell {near} m from an obstacle in this apartment")
  out = np.zeros((0, 3))
  g = occ.shape[0]
  for _ in range(100):
    pick = cells[rng.integers(cells.size, size=4 * n)]
    xy = np.stack([(pick % g + 0.5) * cs, (pick // g + 0.5) * cs], -1)
    xy = xy + rng.uniform(-cs / 2, cs / 2, xy.shape)
    d = _rect_distance_np(xy, scene)
    ok = (d >= lo + 1e-3) & (d <= hi)
    yaw = rng.uniform(-np.pi, np.pi, ok.sum())
    out = np.concatenate([out, np.concatenate([xy[ok], yaw[:, None]], -1)])
    if len(out) >= n:
      return out[:n].astype(np.float32)
  raise ValueError(f"could not place {n} starts {near} m from obstacles")


def random_actions(key: jax.Array, shape: tuple, cfg: FuzzConfig) -> jax.Array:
  """int32 actions of `shape`: invalid ones from INVALID_ACTIONS, else 0 / 1 / 2."""
  k_kind, k_valid, k_bad = jax.random.split(key, 3)
  f = cfg.forward_fraction
  valid = jax.random.choice(k_valid, NUM_ACTIONS, shape,
                            p=jnp.array([f, (1 - f) / 2, (1 - f) / 2]))
  bad = jax.random.choice(k_bad, jnp.array(INVALID_ACTIONS, jnp.int32), shape)
  return jnp.where(jax.random.uniform(k_kind, shape) < cfg.invalid_fraction, bad,
                   valid).astype(jnp.int32)


def _chunk(env: LocoBotEnv, cfg: FuzzConfig, steps: int, state, key):
  """`steps` random actions for the batch; per-robot reductions (and trajectories)."""
  batched = wrappers.Batched(env)
  radius = env.config.robot_radius
  distance = jax.vmap(ground_truth.obstacle_distance)

  def body(s, k):
    a = random_actions(k, s.step.shape, cfg)
    n = batched.move(s, a)
    valid = (a >= 0) & (a < NUM_ACTIONS)
    moved = jnp.linalg.norm(n.pose[:, :2] - s.pose[:, :2], axis=-1)
    out = dict(penetration=radius - distance(n.scene, n.pose[:, :2]),
               flag_wrong=n.invalid_action == valid,
               noop_collided=~valid & n.collided,
               noop_moved=jnp.where(valid, 0.0, moved),
               finite=jnp.all(jnp.isfinite(n.pose), -1),
               collided=n.collided, invalid=~valid)
    if cfg.keep_trajectories:
      out.update(pose=n.pose, action=a)
    return n, out

  state, out = jax.lax.scan(body, state, jax.random.split(key, steps))
  summary = dict(worst=out["penetration"].max(0), worst_t=out["penetration"].argmax(0),
                 over_1cm=(out["penetration"] > 0.01).sum(0),
                 flag_wrong=out["flag_wrong"].sum(0), noop_collided=out["noop_collided"].sum(0),
                 noop_moved=out["noop_moved"].max(0), finite=out["finite"].all(0),
                 collided=out["collided"].sum(0), invalid=out["invalid"].sum(0))
  traj = {k: out[k] for k in ("pose", "action", "penetration")} if cfg.keep_trajectories \
      else None
  return state, summary, traj


def apartments(cfg: FuzzConfig) -> list[str]:
  """Names family/split/index of the run's apartments; robot b drives apartment b % len."""
  families = ("small", "large") if cfg.family == "both" else (cfg.family,)
  return [f"{f}/{cfg.split}/{i}" for f in families for i in range(cfg.scenes)]


def setup(cfg: FuzzConfig, env_config: EnvConfig | None = None):
  """(env, initial batched State, host Scene batch [B, ...]) for `cfg`."""
  env_config = env_config or EnvConfig()
  env = LocoBotEnv(env_config)
  names = apartments(cfg)
  base = [generate.generate_scene(*n.split("/")[:2], int(n.split("/")[2])) for n in names]
  if cfg.family == "both":
    base = [types.pad_scene(s, types.CAPACITY["large"]) for s in base]
  rng = np.random.default_rng(cfg.seed)
  n = len(base)
  per_scene = -(-cfg.batch // n)
  starts = [hazard_starts(s, per_scene, rng, env_config.robot_radius, cfg.near) for s in base]
  index = np.arange(cfg.batch) % n
  poses = np.stack([starts[i][b // n] for b, i in enumerate(index)])
  scenes = types.stack_scenes([base[i] for i in index])
  keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.batch)
  state = jax.jit(wrappers.Batched(env).start)(keys, scenes)
  poses = jnp.asarray(poses)
  state = state.replace(pose=poses, odometry=poses, data=state.data.replace(qpos=poses))
  # One buffer per leaf: the chunks donate the state, and a buffer may be donated only once.
  return env, jax.tree.map(jnp.copy, state), scenes


def run(cfg: FuzzConfig, env_config: EnvConfig | None = None) -> dict:
  """Runs the fuzz; returns the report (module docstring), times excluding the first chunk's
  compilation where more than one chunk runs."""
  env, state, scenes = setup(cfg, env_config)
  fns = {}
  key = jax.random.PRNGKey(cfg.seed + 1)
  reports, trajs, compile_s, t_run, done = [], [], 0.0, 0.0, 0
  while done < cfg.steps:
    n = min(cfg.chunk, cfg.steps - done)
    if n not in fns:
      t = time.perf_counter()
      fns[n] = jax.jit(functools.partial(_chunk, env, cfg, n), donate_argnums=0).lower(
          state, key).compile()
      compile_s += time.perf_counter() - t
    t = time.perf_counter()
    state, summary, traj = fns[n](state, jax.random.fold_in(key, done))
    summary = jax.device_get(summary)
    t_run += time.perf_counter() - t
    summary["worst_t"] = summary["worst_t"] + done
    reports.append(summary)
    if traj is not None:
      trajs.append(jax.device_get(traj))
    done += n
  worst = np.stack([r["worst"] for r in reports])                      # [chunks, B]
  c, b = np.unravel_index(int(worst.argmax()), worst.shape)
  total = cfg.steps * cfg.batch
  names = apartments(cfg)
  out = dict(
      family=cfg.family, split=cfg.split, scenes=len(names), batch=cfg.batch, steps=cfg.steps,
      env_steps=total, worst_penetration_m=float(worst.max()),
      worst_at=dict(robot=int(b), scene=names[b % len(names)],
                    step=int(reports[c]["worst_t"][b])),
      steps_over_1cm=int(sum(r["over_1cm"].sum() for r in reports)),
      flag_wrong=int(sum(r["flag_wrong"].sum() for r in reports)),
      noop_collided=int(sum(r["noop_collided"].sum() for r in reports)),
      noop_moved_max_m=float(max(r["noop_moved"].max() for r in reports)),
      all_finite=bool(all(r["finite"].all() for r in reports)),
      collided_fraction=float(sum(r["collided"].sum() for r in reports)) / total,
      invalid_fraction=float(sum(r["invalid"].sum() for r in reports)) / total,
      compile_s=compile_s, run_s=t_run, env_steps_per_s=total / max(t_run, 1e-9),
      device=jax.devices()[0].device_kind)
  if trajs:
    out["trajectories"] = {k: np.concatenate([t[k] for t in trajs]) for k in trajs[0]}
    out["scenes_batch"] = scenes
  return out
