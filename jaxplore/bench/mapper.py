"""`jaxplore bench mapper`: frames/s and MFU of the mapping pipeline and its training step.

Modes (each row one batch size B):
  geometric  depth projection + raw-odometry pose + registration (`navigator_maps.map_step`
             without weights): the classical pipeline (`jaxplore explore --mapper-checkpoint none`);
  scan-match depth projection + the parameter-free scan-matching pose estimator
             (`pose.scan_match_delta`, default `ScanMatchConfig`, against the global map) +
             registration (`--mapper-checkpoint scan-match`; the shipped mapper's pose estimator);
  neural     mapper + pose estimator + registration (randomly initialised weights of the
             shipped architecture at `--width`; speed does not depend on the values);
  train      `mapping.train.make_train_step` (mapper + pose estimator, forward + backward +
             Adam), B samples per step.
  neural-cnn, train-cnn
             the same with the pose estimator's CNN alone on the sensor delta
             (`PoseConfig(scan_match=None)`, the pose estimator before the scan matcher):
             what the scan-matching cost volume costs inside the neural pipeline.
Inference runs `--steps` steps of the agent rollout (`nav.rollout`, vmapped over B) in ONE
jitted `lax.scan`, with `ReplayEnv` (one rendered frame, replayed) in place of the
simulator, so the rows are the mapping pipeline's cost alone; training
runs `--steps` calls of the jitted, donated train step. Compilation is timed apart, one
warm-up run follows, then the timed run ends in `block_until_ready`.

FLOPs are XLA's (`jitted.lower(...).cost_analysis()['flops']`, see `common.xla_flops`) for ONE step of the
batch (cost analysis counts a while-loop body once; `_loop_trip_factor` checks it), / B.
MFU = achieved FLOP/s / peak dense bf16 FLOP/s of the device (`PEAK_BF16`); on a device not in
the table (CPU included) MFU is null and the row says why. In float32 the bf16 peak is not
reachable, so compare MFU between rows of the same dtype.

The observation is one rendered view of a validation apartment, the same for every robot;
each step perturbs it by the step index, so XLA cannot hoist the mapper out of the loop.

`--profile DIR` traces `--profile-calls` more calls of each point (`bench.profile`): the
device-time breakdown is printed and appended to DIR/kernels.csv, the trace kept in DIR.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.bench import common
from jaxplore.bench import profile as profile_lib
from jaxplore.mapping import mapper as mapper_lib
from jaxplore.mapping import navigator_maps
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping import registration
from jaxplore.mapping import train as train_lib
from jaxplore.nav import rollout

MODES = ("geometric", "scan-match", "neural", "train", "neural-cnn", "train-cnn")

# The peak table and XLA's FLOP count are shared with the other benches (bench.common).
PEAK_BF16 = common.PEAK_BF16
peak_flops = common.peak_flops
_flops = common.xla_flops


@functools.lru_cache(maxsize=None)
def _loop_trip_factor(steps: int) -> float:
  """How many times cost analysis counts a `steps`-long scan's body (1 or `steps`).

  Measured on a 64 x 64 matmul scan (milliseconds), so a later XLA that starts multiplying
  by the trip count does not silently inflate the FLOPs.
  """
  x = jnp.ones((64, 64), jnp.float32)
  def scan(n):
    f = jax.jit(lambda x: jax.lax.scan(lambda c, _: (c @ c, None), x, None, length=n)[0])
    return _flops(f.lower(x))
  one, many = scan(1), scan(max(steps, 2))
  if not one or not many:
    return 1.0
  return float(steps) if many > 1.5 * one else 1.0


def _observation(camera) -> dict:
  """One rendered view (rgb [H,W,3] uint8, depth [H,W] m) and its GT local map target."""
  from jaxplore.scenes import generate
  from jaxplore.sim.render import render
  scene = jax.tree.map(jnp.asarray, generate.generate_scene("small", "val", 0))
  pose = scene.start_pose[0]
  obs = jax.jit(render, static_argnums=2)(scene, pose, camera)
  gt_local, gt_mask = jax.jit(registration.crop_gt_local_map, static_argnums=2)(
      scene.occupancy, pose, navigator_maps.NavMapConfig().local)
  return dict(rgb=obs["rgb"], depth=obs["depth"], gt_local=gt_local, gt_mask=gt_mask)


def _tile(x: jax.Array, b: int) -> jax.Array:
  return jnp.broadcast_to(x, (b,) + x.shape)


def _models(width: float, dtype: str, key, scan_match: bool = True):
  mcfg = mapper_lib.MapperConfig(width=width, dtype=dtype)
  pcfg = pose_lib.PoseConfig(width=width, dtype=dtype,
                             scan_match=pose_lib.ScanMatchConfig() if scan_match else None)
  return train_lib.create(key, mcfg, pcfg)


def _time_compiled(compiled, args, steps_per_call: int, calls: int = 1):
  """Warm-up once, then `calls` timed calls; returns seconds per step."""
  jax.block_until_ready(compiled(*args))
  t = time.perf_counter()
  for _ in range(calls):
    out = compiled(*args)
  jax.block_until_ready(out)
  return (time.perf_counter() - t) / (steps_per_call * calls)


@struct.dataclass
class ReplayState:
  """The fields of `sim.env.State` the agent rollout reads, for `ReplayEnv`."""
  obs: dict
  odometry: jax.Array
  pose: jax.Array
  collided: jax.Array
  step: jax.Array
  done: jax.Array


class ReplayEnv:
  """A stand-in env for one robot that replays one rendered frame, moving 5 cm and 0.17 rad
  per step (registration moves every time): the mapping pipeline's cost inside the agent
  rollout (`nav.rollout`), without the simulator's. Step t perturbs the frame by t, so XLA
  cannot hoist the mapper out of the loop."""

  def __init__(self, obs: dict):
    self.obs = {"rgb": obs["rgb"], "depth": obs["depth"]}

  def reset(self, key, scene=None) -> ReplayState:
    z = jnp.zeros(3, jnp.float32)
    return ReplayState(obs=self.obs, odometry=z, pose=z, collided=jnp.bool_(False),
                       step=jnp.int32(0), done=jnp.bool_(False))

  def step(self, state: ReplayState, action) -> ReplayState:
    t = state.step
    obs = dict(rgb=self.obs["rgb"] ^ (t & 1).astype(jnp.uint8),
               depth=self.obs["depth"] * (1.0 + 1e-4 * t.astype(jnp.float32)))
    odometry = state.odometry + jnp.array([0.05, 0.0, 0.17], jnp.float32)
    return state.replace(obs=obs, odometry=odometry, pose=odometry, step=t + 1)


def _forward(policy_state, observation, key):
  return jnp.int32(0), policy_state


def measure_inference(mode: str, batch: int, steps: int, width: float, dtype: str,
                      obs: dict, models=None, params=None, profile=None) -> dict:
  """One row: frames/s of `steps` agent-rollout steps (`ReplayEnv`, mapping `mode`) in one
  jitted scan at batch `batch`.

  profile: None, or `profile(run)` (`profile.point_profiler`) given one more call.
  """
  cfg = navigator_maps.NavMapConfig()
  map_fn = pose_fn = None
  if mode in ("neural", "neural-cnn"):
    map_fn, pose_fn = train_lib.make_apply(models)
  elif mode == "scan-match":
    pose_fn = pose_lib.scan_match_pose_fn(cfg.local)
    params = {"pose": None}   # no parameters: only switches the pose estimator on
  else:
    params = None
  agent = rollout.Agent(env=ReplayEnv(obs), policy=_forward, policy_init=lambda: (),
                        mapping=rollout.Mapping(cfg, map_fn, pose_fn))
  keys = jax.random.split(jax.random.key(0), batch)
  state = jax.jit(rollout.batched(lambda k_env, k, p: rollout.reset(agent, k_env, k, None, p),
                                  shared=(2,)))(keys, keys, params)
  run = rollout.batched(functools.partial(rollout.rollout, agent, steps=steps), shared=(1,))

  def run_state(state, params):
    state, _ = run(state, params)
    return state   # the whole state, so XLA cannot drop any of the work as dead code

  t0 = time.perf_counter()
  lowered = jax.jit(run_state).lower(state, params)
  compiled = lowered.compile()
  compile_s = time.perf_counter() - t0
  # XLA's cost analysis (jax 0.10 / CPU) counts a while-loop body once, so the compiled
  # scan's FLOPs are one step's; `_loop_trip_factor` checks that on this backend.
  flops = _flops(lowered)
  if flops is not None and steps > 1:
    flops /= _loop_trip_factor(steps)
  sec = _time_compiled(compiled, (state, params), steps)
  if profile is not None:
    profile(lambda: compiled(state, params))
  return _row(mode, batch, steps, width, dtype, sec, compile_s, flops,
              registration.global_map_bytes(cfg.global_))


def measure_train(batch: int, steps: int, width: float, dtype: str, obs: dict,
                  models, state, mode: str = "train", profile=None) -> dict:
  """One row: samples/s of the jitted mapper + pose train step at batch `batch`.

  `state` (train_lib.TrainState) is copied first: the step donates its input.
  """
  state = jax.tree.map(jnp.copy, state)
  b = {
      "rgb": _tile(obs["rgb"], batch), "depth": _tile(obs["depth"], batch),
      "gt_local": _tile(obs["gt_local"], batch), "gt_mask": _tile(obs["gt_mask"], batch),
      "prev_local": _tile(obs["gt_local"], batch),
      "sensor_delta": jnp.tile(jnp.array([0.24, 0.01, 0.0], jnp.float32), (batch, 1)),
      "true_delta": jnp.tile(jnp.array([0.25, 0.0, 0.0], jnp.float32), (batch, 1)),
  }
  b = jax.tree.map(jnp.array, b)  # materialise the broadcasts (a real batch is dense)
  train_step = train_lib.make_train_step(models)
  t0 = time.perf_counter()
  lowered = train_step.lower(state, b)
  compiled = lowered.compile()
  compile_s = time.perf_counter() - t0
  flops = _flops(lowered)
  state, m = compiled(state, b)  # warm-up (the state is donated: thread it through)
  jax.block_until_ready(m)
  t = time.perf_counter()
  for _ in range(steps):
    state, m = compiled(state, b)
  jax.block_until_ready((state, m))
  sec = (time.perf_counter() - t) / steps
  if profile is not None:
    def one_step():
      nonlocal state
      state, out = compiled(state, b)
      return out
    profile(one_step)
  if not math.isfinite(float(m["loss"])):
    raise FloatingPointError(f"train step at batch {batch}: non-finite loss {m['loss']}")
  return _row(mode, batch, steps, width, dtype, sec, compile_s, flops, None)


def _row(mode, batch, steps, width, dtype, sec_per_step, compile_s, flops, map_bytes) -> dict:
  device = jax.devices()[0].device_kind
  fps = batch / sec_per_step
  per_frame = flops / batch if flops is not None else None
  achieved = per_frame * fps if per_frame is not None else None
  peak, mfu, note = common.mfu(achieved, device, dtype)
  return dict(impl="jax", mode=mode, batch=batch, steps=steps, width=width, dtype=dtype,
              frames_per_s=fps, step_ms=1e3 * sec_per_step, compile_s=compile_s,
              flops_per_frame=per_frame, achieved_flops_per_s=achieved, peak_flops_per_s=peak,
              mfu=mfu, mfu_note=note, map_bytes_per_env=map_bytes, device=device)


DTYPES = ("float32", "bfloat16")


@dataclasses.dataclass(frozen=True)
class Options:
  """The flags of `jaxplore bench mapper` (same names and defaults).

  Attributes:
    batch: comma-separated batch sizes (robots per step, samples per train step).
    steps: timed steps per measurement (rollout steps in one scan, or train steps).
    width: model channel multiplier (1.0 = the paper's sizes), > 0.
    modes: comma-separated subset of MODES (geometric, scan-match, neural, train,
      neural-cnn, train-cnn).
    dtype: mapper / pose compute dtype, 'float32' or 'bfloat16'.
    csv: append the rows to this CSV file (None: no file).
    json: print the rows as JSON.
    profile: trace each point into this folder and print its device-time breakdown
      (None: no trace).
    profile_calls: traced calls per point (>= 1 with profile).
  """
  batch: str = "1,16,256"
  steps: int = 20
  width: float = 1.0
  modes: str = "geometric,scan-match,neural,train"
  dtype: str = "float32"
  csv: str | None = None
  json: bool = False
  profile: str | None = None
  profile_calls: int = 3

  def __post_init__(self):
    common.batch_sizes(self.batch, example="1,16,256")
    if self.steps < 1:
      raise ValueError(f"--steps={self.steps} must be >= 1")
    if not self.width > 0:
      raise ValueError(f"--width={self.width} must be > 0 (1.0 = the paper's sizes)")
    if self.profile and self.profile_calls < 1:
      raise ValueError(f"--profile-calls={self.profile_calls} must be >= 1")
    bad = [m for m in self.mode_list if m not in MODES]
    if bad:
      raise ValueError(f"--modes: unknown {bad}; choose from {','.join(MODES)}")
    if self.dtype not in DTYPES:
      raise ValueError(f"--dtype={self.dtype!r} must be one of {', '.join(DTYPES)}")

  @property
  def batches(self) -> list[int]:
    """The batch sizes of `batch`, [int]."""
    return common.batch_sizes(self.batch)

  @property
  def mode_list(self) -> list[str]:
    """The modes of `modes`, in the order given."""
    return common.comma_list(self.modes)


def main(opts: Options) -> list[dict]:
  """Runs `jaxplore bench mapper`; returns the rows (also appended to opts.csv)."""
  batches, modes, dtype = opts.batches, opts.mode_list, opts.dtype
  obs = _observation(navigator_maps.NavMapConfig().camera)
  built = {}  # scan_match -> (models, state), built once (init compiles are not free on CPU)
  def models_for(mode):
    scan_match = not mode.endswith("-cnn")
    if scan_match not in built:
      built[scan_match] = _models(opts.width, dtype, jax.random.key(0), scan_match)
    return built[scan_match]

  def measure(mode, b):
    prof = profile_lib.point_profiler(opts.profile, opts.profile_calls, bench="mapper",
                                      mode=mode, batch=b, config=f"width={opts.width} {dtype}")
    if mode in ("geometric", "scan-match"):
      return measure_inference(mode, b, opts.steps, opts.width, dtype, obs, profile=prof)
    models, state = models_for(mode)
    if mode.startswith("train"):
      return measure_train(b, opts.steps, opts.width, dtype, obs, models, state, mode, prof)
    return measure_inference(mode, b, opts.steps, opts.width, dtype, obs, models, state.params,
                             prof)

  def line(r):
    gf = None if r["flops_per_frame"] is None else r["flops_per_frame"] / 1e9
    tf = None if r["achieved_flops_per_s"] is None else r["achieved_flops_per_s"] / 1e12
    return (f"{r['mode']:>10} {r['batch']:>5} {r['frames_per_s']:>12,.1f} {r['step_ms']:>9.2f} "
            f"{r['compile_s']:>9.1f} {common.fmt(gf, '11.3f')} {common.fmt(tf, '8.3f')} "
            f"{common.fmt(r['mfu'], '7.2%')}")

  rows = common.sweep(modes, batches, measure, line,
                      f"{'mode':>10} {'B':>5} {'frames/s':>12} {'ms/step':>9} {'compile s':>9} "
                      f"{'GFLOP/frame':>11} {'TFLOP/s':>8} {'MFU':>7}")
  command = common.command("mapper", opts, ("batch", "steps", "width", "modes", "dtype"))
  return common.finish(rows, command, opts.csv, opts.json)
