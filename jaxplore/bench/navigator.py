"""`jaxplore bench navigator`: end-to-end navigator training frames/s, by stage.

    jaxplore bench navigator --batch 64,256 --steps 100 [--mapper auto] [--csv FILE]

Modes (each a row per batch size B; T = --steps env steps per call, a multiple of 25):
  env       the env alone: uniformly random actions, no mapping (`nav.rollout`);
  mapping   the env + the mapping pipeline (--mapper: the shipped mapper and pose
            estimator by default) under the scripted explorer;
  eval      the navigator's evaluation rollout: decide (global policy, planner) every 25
            steps, local policy every step, mapping, the oracle map (`eval.navigator`);
  collect   the training rollout: the same plus the reward hook (exploration + local
            rewards) and the recorded PPO samples, bootstrap values (`train.navigator`);
  train     one whole PPO iteration: collect + GAE + PPO epochs for both policies (the
            number that training runs at).
Each mode compiles first (timed apart), runs once to warm up, then `--calls` timed calls
ending in `block_until_ready`. The stage costs are the differences of the per-step times of
successive modes (env, +mapping, +navigator (eval - mapping), +rewards/recording
(collect - eval), +PPO (train - collect)), written in the `stage_ms_per_step` column.
`state_bytes_per_env` is the navigating agent's state (env, maps, navigator, reward) per env;
`map_bytes_per_env` the maps it carries (the agent's global map, the pose map, the visited,
self-seen and collision bit maps).
"""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.bench import common
from jaxplore.bench import scaling
from jaxplore.eval import navigator as nav_eval
from jaxplore.nav import rollout, scripted
from jaxplore.train import config as config_lib
from jaxplore.train import navigator as trainer

MODES = ("env", "mapping", "eval", "collect", "train")
DEFAULT_CONFIG = "configs/navigator/default.py"

# Published end-to-end training rates of this family's navigators, frames/s per GPU
# (../shared/REFERENCE.md): Active Neural SLAM ~116 frames/s on 8 V100s; OccAnt / Focus on
# Impact users report 15-30 frames/s per GPU.
PEERS_PER_GPU = {"ANS (8 V100s)": 116.0 / 8, "OccAnt (per GPU, users' reports)": 30.0}


def _time(fn, args, calls: int) -> tuple[float, float, Any]:
  """(compile s, seconds per call, the last output); fn jitted; args not donated."""
  t0 = time.perf_counter()
  compiled = fn.lower(*args).compile()
  compile_s = time.perf_counter() - t0
  out = jax.block_until_ready(compiled(*args))
  t = time.perf_counter()
  for _ in range(calls):
    out = compiled(*args)
  jax.block_until_ready(out)
  return compile_s, (time.perf_counter() - t) / calls, out



def _bytes(tree) -> int:
  def size(x):
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
      x = jax.random.key_data(x)
    return int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize
  return sum(size(x) for x in jax.tree.leaves(tree))


def measure(config, batch: int, steps: int, modes: list[str], calls: int) -> list[dict]:
  """The rows of one batch size."""
  config = config_lib.apply_overrides(config.unlock(), [
      f"--config.num_envs={batch}", f"--config.episode_length={steps}",
      f"--config.num_scenes={min(batch, 64)}"]).lock()
  parts, params = trainer.build(config)
  pool = trainer.scene_pool(config.family, config.num_scenes)
  scenes = jax.tree.map(lambda x: x[jnp.arange(batch) % config.num_scenes], pool)
  keys = jax.random.split(jax.random.key(0), batch)
  p = parts.pipeline
  device = jax.devices()[0].device_kind
  rows, per_step = [], {}

  def agent_rollout(agent, nav=None, nav_params=None):
    """(state, map params) -> state after `steps` steps (decide every 25 if nav)."""
    reset = rollout.batched(functools.partial(rollout.reset, agent), shared=(3,))
    if nav is None:
      run = rollout.batched(functools.partial(rollout.rollout, agent, steps=steps),
                            shared=(1,))
      body = lambda s, mp: run(s, mp)[0]
    else:
      window = nav_eval.window_fn(agent, nav, nav_params, nav.cfg.goal_every)

      def body(s, mp):
        return jax.lax.fori_loop(0, steps // nav.cfg.goal_every,
                                 lambda i, s: window(s, mp)[0], s)
    state = jax.jit(reset)(keys, keys, scenes, p.params)
    return jax.jit(body), (state, p.params), state

  for mode in modes:
    if mode == "env":
      agent = rollout.Agent(env=parts.env, policy=scripted.uniform_random,
                            policy_init=lambda: ())
      fn, args, state = agent_rollout(agent)
    elif mode == "mapping":
      agent = rollout.Agent(env=parts.env, policy=scripted.make_policy(parts.camera),
                            policy_init=scripted.init,
                            mapping=rollout.Mapping(p.cfg, p.map_fn, p.pose_fn))
      fn, args, state = agent_rollout(agent)
    elif mode == "eval":
      agent = nav_eval.navigator_agent(parts.env, p, parts.nav, params, oracle=True)
      fn, args, state = agent_rollout(agent, parts.nav, params)
    elif mode == "collect":
      collect = jax.jit(trainer.make_collect(parts, pool, 0))
      fn, args = collect, (trainer.init_state(parts, params, 0), jnp.int32(0))
      state = None
    else:
      it = trainer.make_iteration(parts, pool, 0)
      fn = jax.jit(it.__wrapped__)   # not donated: the same state is timed again
      args = (trainer.init_state(parts, params, 0), jnp.int32(0))
      state = None
    compile_s, sec, out = _time(fn, args, calls)
    per_step[mode] = sec / steps
    row = dict(mode=mode, batch=batch, steps=steps, frames_per_s=batch * steps / sec,
               ms_per_step=1e3 * sec / steps, compile_s=compile_s,
               mapper=p.name, grid=parts.nav.cfg.global_policy.grid,
               reward=config.reward.name, device=device)
    if mode == "collect":
      final = out["final"]
      row["state_bytes_per_env"] = _bytes(final) // batch
      maps = [final.maps.global_map, final.maps.pose_map, final.policy.visited,
              final.policy.self_seen, final.policy.collision]
      row["map_bytes_per_env"] = _bytes([m for m in maps if m is not None]) // batch
    rows.append(row)
  order = [m for m in MODES if m in per_step]
  for a, b in zip(order, order[1:]):
    for r in rows:
      if r["mode"] == b:
        r["stage_ms_per_step"] = 1e3 * (per_step[b] - per_step[a])
  for r in rows:
    if r["mode"] == "train":
      for name, peer in PEERS_PER_GPU.items():
        r[f"x_{name.split()[0]}"] = r["frames_per_s"] / peer
  return rows


@dataclasses.dataclass(frozen=True)
class Options:
  """The flags of `jaxplore bench navigator` (same names and defaults).

  Attributes:
    batch: comma-separated batch sizes, envs per call (per device with `devices`).
    steps: env steps per call, a positive multiple of 25 (the goal period).
    modes: comma-separated subset of env,mapping,eval,collect,train (MODES).
    mapper: mapping pipeline: 'auto' (weights/mapper), 'scan-match', 'none' or a folder.
    config: navigator config file (its reward, grid, planner, PPO settings).
    calls: timed calls per point.
    devices: '' (one device), or the scaling mode's comma-separated device counts,
      e.g. '1,2,4,8' (`bench.scaling`; rows go to benchmarks/results/scaling.csv or csv).
    profile: scaling mode: trace each point into this folder (None: no trace).
    profile_calls: traced calls per point (>= 1 with profile).
    csv: append the rows to this CSV file (None: no file; the scaling mode's default).
    json: print the rows as JSON.
    overrides: '--config.KEY=VALUE' strings applied to `config` after its
      mapping_checkpoint is set from `mapper`.
  """
  batch: str = "16,64"
  steps: int = 100
  modes: str = ",".join(MODES)
  mapper: str = "auto"
  config: str = DEFAULT_CONFIG
  calls: int = 2
  devices: str = ""
  profile: str | None = None
  profile_calls: int = 1
  csv: str | None = None
  json: bool = False
  overrides: tuple[str, ...] = ()

  def __post_init__(self):
    common.batch_sizes(self.batch, example="64,256")
    if self.steps < 25 or self.steps % 25:
      raise ValueError(f"--steps={self.steps} must be a positive multiple of 25 "
                       "(the goal period)")
    modes = self.mode_list
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
      raise ValueError(f"--modes={self.modes!r}: unknown {bad}; choose from "
                       f"{','.join(MODES)}")
    if self.calls < 1:
      raise ValueError(f"--calls={self.calls} must be >= 1")
    if self.devices:
      scaling.parse_devices(self.devices)
    if self.profile and self.profile_calls < 1:
      raise ValueError(f"--profile-calls={self.profile_calls} must be >= 1")
    if isinstance(self.overrides, (str, bytes)) or any(
        not (isinstance(o, str) and o.startswith("--config.") and "=" in o)
        for o in self.overrides):
      raise ValueError(f"overrides={self.overrides!r} must be a tuple of "
                       "'--config.KEY=VALUE' strings")
    object.__setattr__(self, "overrides", tuple(self.overrides))  # a list, hashable

  @property
  def batches(self) -> list[int]:
    """The batch sizes of `batch`, [int]."""
    return common.batch_sizes(self.batch)

  @property
  def mode_list(self) -> list[str]:
    """The modes of `modes`, in the order given."""
    return common.comma_list(self.modes)


def main(opts: Options) -> list[dict]:
  """Runs `jaxplore bench navigator` (the scaling mode with opts.devices); returns the rows
  (also appended to opts.csv)."""
  if opts.devices:   # the scaling mode: 1..N devices, --batch per device
    return scaling.navigator(opts)
  modes = opts.mode_list
  config = config_lib.load_config(opts.config, [f"--config.mapping_checkpoint={opts.mapper}",
                                                *opts.overrides])
  rows = []
  for b in opts.batches:
    try:
      new = measure(config, b, opts.steps, modes, opts.calls)
    except Exception as err:  # e.g. out of device memory at a large batch: report, go on
      print(f"batch {b}: failed: {type(err).__name__}: {str(err)[:300]}", flush=True)
      continue
    for r in new:
      stage = r.get("stage_ms_per_step")
      print(f"{r['mode']:>8} B={b:>5}: {r['frames_per_s']:>10,.0f} frames/s "
            f"{r['ms_per_step']:>8.2f} ms/step"
            + (f" (+{stage:.2f} ms)" if stage is not None else "")
            + f"  compile {r['compile_s']:.1f}s", flush=True)
    rows += new
  command = common.command("navigator", opts,
                           ("batch", "steps", "modes", "mapper", "config", "calls"))
  return common.finish(rows, command, opts.csv, opts.json)
