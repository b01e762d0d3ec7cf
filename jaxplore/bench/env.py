"""`jaxplore bench env`: env-steps/s of physics only, rendering only and the full step.

Each measurement compiles first (timed apart), then runs `--steps` steps inside one jitted
`lax.scan` and blocks on the result: the physics-only and full rows through the agent
rollout (`nav.rollout`, uniformly random actions, no mapping), the render-only rows on
jittered start poses. Peers (`--peers`), on the same apartments, actions and
substeps: MuJoCo C physics through `mujoco.rollout` on all cores (open-loop wheel commands of
the same magnitude: the same contact work per substep), and MuJoCo's OpenGL renderer
(`mujoco.Renderer`) for the same 128x128 camera, RGB + depth + segmentation, with one GL
context per process (`sim.mujoco_renderer`: threads share one context's driver and
serialise). Each renderer row's `device` holds the GL_VENDOR | GL_RENDERER its processes
read; a software rasteriser (llvmpipe, softpipe, swrast, OSMesa) is marked
"software renderer" in `impl` and never used as the GPU peer. The full-step peer is
1 / (1 / rollout + 1 / renderer) env-steps/s from the fastest hardware renderer row; the
printed ratio is the largest JAX full-step row over it (none without a hardware renderer).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.bench import common
from jaxplore.nav import rollout as nav_rollout
from jaxplore.nav import scripted
from jaxplore.scenes import generate
from jaxplore.sim import mjcf, mujoco_renderer, wrappers
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv
from jaxplore.sim.render import render

DISTINCT_SCENES = 16  # distinct apartments, tiled over the batch


def _scenes(family: str, batch: int):
  n = min(batch, DISTINCT_SCENES)
  base = generate.generate_batch(family, "val", list(range(n)))
  return jax.tree.map(lambda x: np.resize(x, (batch,) + x.shape[1:]), base), base


def _bytes(tree) -> int:
  return int(sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def _time(fn, *args):
  t = time.perf_counter()
  compiled = fn.lower(*args).compile()
  compile_s = time.perf_counter() - t
  jax.block_until_ready(compiled(*args))  # warm-up (allocations)
  t = time.perf_counter()
  jax.block_until_ready(compiled(*args))
  run_s = time.perf_counter() - t
  mem = compiled.memory_analysis()
  temp = getattr(mem, "temp_size_in_bytes", 0) if mem is not None else 0
  return compile_s, run_s, temp


class _PhysicsOnly(wrappers.Wrapper):
  """Steps without rendering: the physics-only rows."""

  def step(self, state, action):
    return self.env.move(state, action)


def measure_jax(family: str, batch: int, steps: int, config: EnvConfig = EnvConfig()):
  """Rows for physics-only, render-only and full-step throughput at one batch size."""
  env = LocoBotEnv(config)
  scenes, _ = _scenes(family, batch)
  scenes = jax.device_put(scenes)
  keys = jax.random.split(jax.random.PRNGKey(0), batch)

  def agent(env):   # uniformly random actions, no mapping: the env's cost alone
    return nav_rollout.Agent(env=env, policy=scripted.uniform_random, policy_init=lambda: ())

  full, physics = agent(env), agent(_PhysicsOnly(env))
  reset = nav_rollout.batched(functools.partial(nav_rollout.reset, full))
  state = jax.jit(reset)(keys, keys, scenes)
  jax.block_until_ready(state)
  state_bytes = _bytes(state.env) // batch

  def rollout(agent, state):
    run = nav_rollout.batched(functools.partial(nav_rollout.rollout, agent, steps=steps))
    s, _ = run(state, None)
    return s  # the whole state, so XLA cannot drop any of the work as dead code

  def render_only(scenes, poses, key):
    def body(p, k):
      p = p + jax.random.normal(k, p.shape) * jnp.array([0.0, 0.0, 0.1])
      out = jax.vmap(functools.partial(render, camera=config.camera))(scenes, p)
      # A checksum of every output, so none of them is dead code.
      check = sum(jnp.sum(v.astype(jnp.float32), axis=(1, 2) if v.ndim == 3 else (1, 2, 3))
                  for v in out.values())
      return p, check
    _, d = jax.lax.scan(body, poses, jax.random.split(key, steps))
    return d

  key = jax.random.PRNGKey(1)
  device = jax.devices()[0].device_kind
  rows = []
  for mode, fn, args in [
      ("physics", jax.jit(lambda s: rollout(physics, s).env.pose), (state,)),
      ("render", jax.jit(render_only), (scenes, state.env.pose, key)),
      ("full", jax.jit(functools.partial(rollout, full)), (state,))]:
    compile_s, run_s, temp = _time(fn, *args)
    rows.append(dict(impl=f"jax (box budget {config.camera.box_budget or 'all'})", mode=mode, family=family, batch=batch, steps=steps,
                     env_steps_per_s=batch * steps / run_s, compile_s=compile_s,
                     bytes_per_env=state_bytes + temp // batch, device=device))
  return rows


def measure_rollout_peer(family: str, batch: int, steps: int, config: EnvConfig, threads: int):
  """MuJoCo C physics (mujoco.rollout, `threads` threads) for the same apartments."""
  import mujoco
  from mujoco import rollout
  _, base = _scenes(family, batch)
  models = []
  for i in range(min(batch, DISTINCT_SCENES)):
    scene = jax.tree.map(lambda x: x[i], base)
    xml = mjcf.apartment_xml(scene, render_geoms=False, robot=config.robot_kwargs(),
                             all_obstacle_slots=True)
    models.append(mujoco.MjModel.from_xml_string(xml))
  models = [models[i % len(models)] for i in range(batch)]
  nstate = mujoco.mj_stateSize(models[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
  init = np.zeros((batch, nstate))
  for i in range(batch):
    d = mujoco.MjData(models[i])
    d.qpos[:] = base.start_pose[i % len(base.start_pose)][0]
    mujoco.mj_getState(models[i], d, init[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
  rng = np.random.default_rng(0)
  actions = rng.integers(0, 3, (batch, steps))
  v = config.forward_step / config.action_seconds
  w = np.radians(config.turn_step_deg) / config.action_seconds
  per_action = np.array([[v, 0, 0], [0, 0, w], [0, 0, -w]])
  per_step = config.substeps + config.settle_substeps   # drive, then wheels stopped
  drive = np.repeat(per_action[actions][:, :, None], config.substeps, axis=2)
  settle = np.zeros((batch, steps, config.settle_substeps, 3))
  ctrl = np.concatenate([drive, settle], 2).reshape(batch, steps * per_step, 3)
  threads = threads or os.cpu_count()
  datas = [mujoco.MjData(models[0]) for _ in range(threads)]
  nsub = steps * per_step
  with rollout.Rollout(nthread=threads) as r:
    r.rollout(models, datas, init, ctrl[:, :per_step], nstep=per_step)
    t = time.perf_counter()
    r.rollout(models, datas, init, ctrl, nstep=nsub)
    run_s = time.perf_counter() - t
  return dict(impl=f"mujoco.rollout x{threads} threads", mode="physics", family=family,
              batch=batch, steps=steps, env_steps_per_s=batch * steps / run_s, compile_s=0.0,
              bytes_per_env=0, device=f"cpu x{threads}")


SOFTWARE_MARK = "software renderer"


def measure_renderer_peer(family: str, frames_per_context: int, config: EnvConfig,
                          contexts: int, gl: str | None = None):
  """mujoco.Renderer, one GL context per process (EGL on a headless GPU machine): RGB +
  depth + segmentation of the same camera. The row's device is GL_VENDOR | GL_RENDERER;
  a software rasteriser is marked SOFTWARE_MARK in impl (module docstring)."""
  _, base = _scenes(family, 1)
  scene = jax.tree.map(lambda x: x[0], base)
  cam = config.camera
  xml = mjcf.apartment_xml(scene, collision_geoms=False, robot=config.robot_kwargs(),
                           offscreen_size=(cam.width, cam.rows))
  r = mujoco_renderer.measure(xml, np.asarray(scene.start_pose[0]), cam.rows, cam.width,
                              frames_per_context, contexts, gl=gl)
  mark = f", {SOFTWARE_MARK}" if r["software"] else ""
  return dict(impl=f"mujoco.Renderer x{contexts} processes ({r['gl']}{mark})", mode="render",
              family=family, batch=contexts, steps=frames_per_context,
              env_steps_per_s=r["frames_per_s"], compile_s=0.0, bytes_per_env=0,
              device=f"{r['vendor']} | {r['renderer']}")


def full_step_peer(rows: list[dict]) -> dict | None:
  """The MuJoCo C full-step peer row, 1 / (1/rollout + 1/renderer), from the rollout row and
  the fastest renderer row that is not a software rasteriser; None without both."""
  rollout = [r for r in rows if r["impl"].startswith("mujoco.rollout")]
  gpu = [r for r in rows if r["impl"].startswith("mujoco.Renderer") and
         SOFTWARE_MARK not in r["impl"]]
  if not rollout or not gpu:
    return None
  phys, ren = rollout[0], max(gpu, key=lambda r: r["env_steps_per_s"])
  rate = 1.0 / (1.0 / phys["env_steps_per_s"] + 1.0 / ren["env_steps_per_s"])
  return dict(impl=f"MuJoCo C full step: {phys['impl']} + {ren['impl']}", mode="full",
              family=phys["family"], batch=ren["batch"], steps=phys["steps"],
              env_steps_per_s=rate, compile_s=0.0, bytes_per_env=0,
              device=f"{phys['device']} + {ren['device']}")


FAMILIES = ("small", "large")


@dataclasses.dataclass(frozen=True)
class Options:
  """The flags of `jaxplore bench env` (same names and defaults).

  Attributes:
    batch: comma-separated batch sizes (envs per call), e.g. '1,16,256'.
    steps: timed env steps per measurement (one jitted scan).
    family: apartment family, 'small' or 'large'.
    peers: also time the MuJoCo C peers (mujoco.rollout physics, mujoco.Renderer).
    box_budget: render only the K nearest hittable boxes per frame (0 = all, exact).
    peer_threads: mujoco.rollout threads (0 = all cores).
    csv: append the rows to this CSV file (None: no file).
    json: print the rows as JSON.
  """
  batch: str = "1,16,256"
  steps: int = 20
  family: str = "small"
  peers: bool = False
  box_budget: int = 0
  peer_threads: int = 0
  csv: str | None = None
  json: bool = False

  def __post_init__(self):
    common.batch_sizes(self.batch, example="1,64,1024")
    if self.steps < 1:
      raise ValueError(f"--steps={self.steps} must be >= 1")
    if self.family not in FAMILIES:
      raise ValueError(f"--family={self.family!r} must be one of {', '.join(FAMILIES)}")
    if self.box_budget < 0:
      raise ValueError(f"--box-budget={self.box_budget} must be >= 0")
    if self.peer_threads < 0:
      raise ValueError(f"--peer-threads={self.peer_threads} must be >= 0 (0 = all cores)")

  @property
  def batches(self) -> list[int]:
    """The batch sizes of `batch`, [int]."""
    return common.batch_sizes(self.batch)


def main(opts: Options) -> list[dict]:
  """Runs `jaxplore bench env`; returns the rows (also appended to opts.csv)."""
  batches = opts.batches
  config = EnvConfig(camera=CameraConfig(box_budget=opts.box_budget))
  rows = []
  for b in batches:
    try:
      new = measure_jax(opts.family, b, opts.steps, config)
    except Exception as err:  # e.g. out of device memory at a large batch: report, go on
      print(f"batch {b}: failed: {type(err).__name__}: {str(err)[:300]}", flush=True)
      continue
    rows += new
    for r in new:
      print(f"{r['impl']:>5} {r['mode']:>8} B={b:>5}: {r['env_steps_per_s']:>12,.0f} env-steps/s"
            f"  compile {r['compile_s']:.1f}s  {r['bytes_per_env'] / 1e6:.2f} MB/env", flush=True)
  if opts.peers:
    peer_b = max(batches)
    rows.append(measure_rollout_peer(opts.family, min(peer_b, 1024), opts.steps, config,
                                     opts.peer_threads))
    print(rows[-1], flush=True)
    for contexts in (1, 4, 16):
      try:
        rows.append(measure_renderer_peer(opts.family, 48, config, contexts))
        print(rows[-1], flush=True)
      except Exception as err:  # no OpenGL here: say so, never invent a number
        print(f"mujoco.Renderer peer unavailable with {contexts} processes: {err}", flush=True)
        break
    peer = full_step_peer(rows)
    full = [r for r in rows if r["mode"] == "full" and r["impl"].startswith("jax")]
    if peer is None:
      print("full-step ratio: not reported (no hardware-GL renderer row; a software "
            "rasteriser is not the GPU peer)", flush=True)
    else:
      rows.append(peer)
      print(rows[-1], flush=True)
      if full:
        best = max(full, key=lambda r: r["env_steps_per_s"])
        print(f"full-step ratio: JAX {best['env_steps_per_s']:,.0f} (B={best['batch']}) / "
              f"MuJoCo C {peer['env_steps_per_s']:,.0f} = "
              f"{best['env_steps_per_s'] / peer['env_steps_per_s']:,.1f}x", flush=True)
  # --box_budget with an underscore: the format env.csv's rows have always had.
  command = common.command("env", opts, ("batch", "steps", "family", "peers", "box_budget"),
                           dashes=False)
  return common.finish(rows, command, opts.csv, opts.json)
