"""Data-parallel scaling: the same training step on 1, 2, 4, 8 devices of one host.

    jaxplore bench navigator --devices 1,2,4,8 --batch 128 --steps 100 [--profile DIR]
    jaxplore bench captioner --devices 1,2,4,8 --batch 256 --size base --dtype bfloat16

`--devices` turns `bench navigator` and `bench captioner` into this scaling mode. For each
device count d (the first d of `jax.devices()`, one 'data' mesh each, `jaxplore.parallel`)
and each `--batch` b, the step runs on a global batch of b x d (weak scaling: b is the batch
PER DEVICE, the load each device carries stays the same):
  navigator  one whole PPO iteration (`train.navigator.make_iteration`: rollout of b x d
             envs for --steps steps, GAE, PPO epochs of both policies), the envs and the
             minibatches sharded, the policies replicated; frames/s = b x d x steps / s;
  captioner  one XE step (`caption.train.xe_train_step`) on b x d captions of max_len
             tokens, the batch sharded, parameters and optimiser state replicated;
             tokens/s = b x d x max_len / s.
Compilation is timed apart (`lower().compile()`), one warm-up call follows, then the timed
calls end in `block_until_ready`; the donated state threads through the calls.
speedup = rate(d) / rate(d0) and efficiency = speedup / (d / d0), with d0 the smallest
device count measured in the same call (1 when listed), at the same b. Device counts larger
than the host has are reported as not available (printed, no row: nothing is estimated).
Rows are appended to `--csv` (default benchmarks/results/scaling.csv).

`--profile DIR`: after a point is timed, `--profile-calls` more calls run under the JAX
profiler (`bench.profile`): the device-time breakdown (busy fraction, matmul share, the
longest kernels, collectives among them) says what bounds a point that scales short.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from jaxplore import parallel
from jaxplore.bench import common
from jaxplore.bench import profile as profile_lib

if TYPE_CHECKING:   # the benches import this module: their Options only name types here
  from jaxplore.bench import captioner as cap_bench
  from jaxplore.bench import navigator as nav_bench

DEFAULT_CSV = "benchmarks/results/scaling.csv"


def parse_devices(text: str) -> list[int]:
  """'1,2,4,8' -> [1, 2, 4, 8] (sorted, distinct).

  Raises:
    ValueError: not a list of positive integers.
  """
  try:
    counts = sorted({int(x) for x in str(text).split(",") if x.strip()})
  except ValueError:
    counts = []
  if not counts or counts[0] < 1:
    raise ValueError(f"--devices={text!r} must list positive device counts, e.g. 1,2,4,8")
  return counts


def available(counts: list[int]) -> tuple[list[int], list[str]]:
  """(the counts this host can run, a line for each it cannot).

  Raises:
    ValueError: several processes (the scaling mode measures the devices of one host).
  """
  if jax.process_count() > 1:
    raise ValueError("--devices measures the devices of one host; run it as one process "
                     f"(this is process {jax.process_index()} of {jax.process_count()})")
  n = len(jax.devices())
  kind = jax.devices()[0].device_kind
  ok = [d for d in counts if d <= n]
  missing = [f"devices={d}: not available (this host has {n} {kind} device"
             f"{'s' if n > 1 else ''})" for d in counts if d > n]
  return ok, missing


def row(bench: str, unit: str, devices: int, batch_per_device: int, steps: int,
        units_per_call: int, seconds: float, compile_s: float, loss: float,
        model: str) -> dict:
  """One CSV row; the navigator's and the captioner's share the columns (one file)."""
  rate = units_per_call / seconds
  return dict(bench=bench, mode="train", devices=devices, batch_per_device=batch_per_device,
              batch=batch_per_device * devices, steps=steps, unit=unit, rate=rate,
              rate_per_device=rate / devices, speedup=None, efficiency=None,
              baseline_devices=None, ms_per_call=1e3 * seconds, compile_s=compile_s,
              loss=loss, model=model, device=jax.devices()[0].device_kind,
              devices_available=len(jax.devices()))


def add_efficiency(rows: list[dict]) -> None:
  """speedup / efficiency of each row against the smallest device count at its batch."""
  for b in {r["batch_per_device"] for r in rows}:
    same = sorted((r for r in rows if r["batch_per_device"] == b), key=lambda r: r["devices"])
    base = same[0]
    for r in same:
      r["baseline_devices"] = base["devices"]
      r["speedup"] = r["rate"] / base["rate"]
      r["efficiency"] = r["speedup"] / (r["devices"] / base["devices"])


def _time(compiled, state, args, calls: int):
  """(seconds per call, state, last output) of `compiled(state, *args) -> (state, ...)`."""
  out = compiled(state, *args)                   # warm-up (donated state threads on)
  state = out[0]
  jax.block_until_ready(out)
  t = time.perf_counter()
  for _ in range(calls):
    out = compiled(state, *args)
    state = out[0]
  jax.block_until_ready(out)
  return (time.perf_counter() - t) / calls, state, out


def _report(rows: list[dict], missing: list[str]) -> None:
  add_efficiency(rows)
  for r in rows:
    print(f"{r['bench']} d={r['devices']:>2} b/dev={r['batch_per_device']:>5} "
          f"B={r['batch']:>6}: {r['rate']:>12,.0f} {r['unit']}/s "
          f"({r['rate_per_device']:>10,.0f} per device) speedup {r['speedup']:5.2f} "
          f"efficiency {r['efficiency']:6.1%}  compile {r['compile_s']:.1f}s", flush=True)
  for line in missing:
    print(line, flush=True)


# ------------------------------------------------------------------------------------------
# Navigator.


def navigator(opts: nav_bench.Options) -> list[dict]:
  """`jaxplore bench navigator --devices ...` (module docstring).

  Args:
    opts: `bench.navigator.Options` with `devices` set (validated there; batch is per
      device).
  """
  from jaxplore.train import config as config_lib
  from jaxplore.train import navigator as trainer

  counts, missing = available(parse_devices(opts.devices))
  batches = opts.batches
  base = config_lib.load_config(opts.config, [
      f"--config.mapping_checkpoint={opts.mapper}", *opts.overrides])
  rows = []
  for b in batches:
    for d in counts:
      mesh = parallel.make_mesh(d)
      n = b * d
      config = config_lib.apply_overrides(base.copy_and_resolve_references().unlock(), [
          f"--config.num_envs={n}", f"--config.episode_length={opts.steps}",
          f"--config.num_scenes={min(n, 64)}"]).lock()
      try:
        parts, params = trainer.build(config)
        pool = trainer.scene_pool(config.family, config.num_scenes)
        it = trainer.make_iteration(parts, pool, 0, mesh)
        state = parallel.replicate(trainer.init_state(parts, params, 0), mesh)
        step = jnp.int32(0)
        t0 = time.perf_counter()
        compiled = it.lower(state, step).compile()
        compile_s = time.perf_counter() - t0
        sec, state, out = _time(compiled, state, (step,), opts.calls)
      except Exception as err:  # e.g. out of memory at a large batch: report, go on
        print(f"devices={d} batch/device={b}: failed: {type(err).__name__}: "
              f"{str(err)[:300]}", flush=True)
        continue
      prof = profile_lib.point_profiler(
          opts.profile, opts.profile_calls, bench="navigator-scaling", mode=f"train-d{d}",
          batch=n,
          config=f"reward={config.reward.name} grid={parts.nav.cfg.global_policy.grid}")
      if prof is not None:
        holder = [state]

        def one_call():
          o = compiled(holder[0], step)
          holder[0] = o[0]
          return o
        prof(one_call)
      rows.append(row("navigator", "frames", d, b, opts.steps, n * opts.steps, sec, compile_s,
                      float(out[1]), f"mapper={parts.pipeline.name} reward="
                      f"{config.reward.name} grid={parts.nav.cfg.global_policy.grid}"))
  _report(rows, missing)
  command = common.command("navigator", opts,
                           ("devices", "batch", "steps", "mapper", "config", "calls"))
  return common.finish(rows, command, opts.csv or DEFAULT_CSV, opts.json)


# ------------------------------------------------------------------------------------------
# Captioner.


def captioner(opts: cap_bench.Options) -> list[dict]:
  """`jaxplore bench captioner --devices ...` (module docstring).

  Args:
    opts: `bench.captioner.Options` with `devices` set (validated there; batch is per
      device).
  """
  from jaxplore.bench import captioner as cap_bench
  from jaxplore.caption import train as ctrain

  counts, missing = available(parse_devices(opts.devices))
  batches = opts.batches
  graphdef, params0, cfg = cap_bench.make_model(
      opts.size, opts.vocab, opts.feature_dim, opts.max_len, opts.dtype, opts.d_model,
      opts.heads, opts.layers)
  tx = ctrain.make_xe_optimizer(ctrain.XEConfig(), cfg.d_model)
  rows = []
  for b in batches:
    for d in counts:
      mesh = parallel.make_mesh(d)
      n = b * d
      try:
        params = parallel.replicate(jax.tree.map(jnp.copy, params0), mesh)
        opt_state = parallel.replicate(tx.init(params), mesh)
        feats, caps = cap_bench._inputs(cfg, n, opts.tokens, jax.random.key(1))
        batch = parallel.shard_batch(ctrain.CaptionBatch(feats, caps), mesh, setting="--batch")
        t0 = time.perf_counter()
        compiled = ctrain.xe_train_step.lower(graphdef, tx, params, opt_state,
                                              batch).compile()
        compile_s = time.perf_counter() - t0

        def call(state, batch):
          p, o, m = compiled(*state, batch)
          return (p, o), m
        sec, state, out = _time(call, (params, opt_state), (batch,), opts.steps)
      except Exception as err:  # e.g. out of memory at a large batch: report, go on
        print(f"devices={d} batch/device={b}: failed: {type(err).__name__}: "
              f"{str(err)[:300]}", flush=True)
        continue
      m = out[1]
      if int(m["tokens"]) != n * cfg.max_len:
        raise AssertionError(f"{int(m['tokens'])} target tokens, expected {n * cfg.max_len}")
      prof = profile_lib.point_profiler(
          opts.profile, opts.profile_calls, bench="captioner-scaling", mode=f"train-d{d}",
          batch=n,
          config=f"size={cap_bench._size_name(cfg)} d={cfg.d_model} {cfg.dtype}")
      if prof is not None:
        holder = [state]

        def one_call():
          s, o = call(holder[0], batch)
          holder[0] = s
          return o
        prof(one_call)
      rows.append(row("captioner", "tokens", d, b, opts.steps, n * cfg.max_len, sec, compile_s,
                      float(m["loss"]), f"size={cap_bench._size_name(cfg)} d={cfg.d_model} "
                      f"L={cfg.max_len} {cfg.dtype}"))
  _report(rows, missing)
  command = common.command(
      "captioner", opts, ("devices", "batch", "steps", "size", "dtype", "tokens",
                          "feature_dim", "max_len", "vocab", *cap_bench.PRESET_OVERRIDES),
      omit=lambda k, v: k in cap_bench.PRESET_OVERRIDES and not v)
  return common.finish(rows, command, opts.csv or DEFAULT_CSV, opts.json)
