"""The sharded-vs-unsharded checks, run in a subprocess that has 8 host CPU devices:

    XLA_FLAGS=--xla_force_host_platform_device_count=8 \
        python tests/parallel/sharded_checks.py CHECK [ARGS...]

(the flag must be set before jax starts, so the pytest process itself keeps its one device).
Each check prints one JSON line (its last line of stdout) that the tests assert on; arrays
go to .npz files where a test compares runs. `toy_job` also runs in the test process (one
device), for the checkpoints written on one device count and resumed on another.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir, os.pardir))
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)

from jaxplore import checkpoint as ckpt_lib  # noqa: E402
from jaxplore import parallel  # noqa: E402

COLLECTIVES = ("all-reduce", "all-gather", "reduce-scatter", "all-to-all",
               "collective-permute")


def collectives(compiled) -> dict[str, int]:
  """How many of each collective the compiled (SPMD-partitioned) program holds."""
  text = compiled.as_text()
  return {op: len(re.findall(rf"\b{op}(?:-start)?\(", text)) for op in COLLECTIVES}


def max_diff(a, b) -> float:
  """Largest |a - b| over two pytrees of the same structure (float leaves)."""
  out = 0.0
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    x, y = np.asarray(x), np.asarray(y)
    if x.size and np.issubdtype(x.dtype, np.floating):
      out = max(out, float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64)))))
    elif x.size:
      out = max(out, float(np.max(x != y)))
  return out


def sharding_of(x) -> dict:
  s = x.sharding
  return {"spec": str(getattr(s, "spec", None)), "devices": len(s.device_set)}


# ------------------------------------------------------------------------------------------
# A captioner XE step: sharded over 8 devices vs one device.


def captioner() -> dict:
  from flax import nnx
  from jaxplore.caption import captioner as cap
  from jaxplore.caption import train as ctrain
  from jaxplore.caption.infer import Features
  from jaxplore.train import captioner as job

  cfg = cap.tiny_test_config(vocab_size=24, feature_dim=8, max_len=6, dec_layers=1)
  graphdef, params = nnx.split(cap.make_captioner(cfg, seed=0))
  tx = ctrain.make_xe_optimizer(ctrain.XEConfig(warmup_steps=4), cfg.d_model)
  rng = np.random.default_rng(0)
  feats = Features(features=jnp.asarray(rng.normal(size=(5, 3, 8)), jnp.float32), mask=None,
                   boxes=None)
  owner = jnp.asarray(rng.integers(0, 5, 12), jnp.int32)
  tokens = jnp.asarray(np.concatenate([np.ones((12, 1)), rng.integers(3, 24, (12, 6))], 1),
                       jnp.int32)
  key = jax.random.key(3)
  runs = {}
  for name, mesh in (("ref", None), ("one", parallel.make_mesh(1)),
                     ("eight", parallel.make_mesh(8))):
    # (label smoothing would add a constant ~1e8: it gives the banned [PAD]/[BOS] logits,
    # -1e9, a share of the target)
    update = job.make_xe_update(graphdef, tx, batch_size=8, steps=2, label_smoothing=0.0,
                                mesh=mesh)
    p = jax.tree.map(jnp.copy, params)
    state = dict(params=p, opt_state=tx.init(p), step=jnp.int32(0))
    args = (feats, owner, tokens)
    if mesh is not None:
      state, args = parallel.replicate((state, args), mesh)
    compiled = update.lower(state, *args, key).compile()
    new, m = compiled(state, *args, key)
    runs[name] = (jax.tree.map(np.asarray, new["params"]), np.asarray(m["loss"]),
                  collectives(compiled), sharding_of(new["params"]["embed"]["embedding"]
                                                     if "embed" in new["params"] else
                                                     jax.tree.leaves(new["params"])[0]))
  ref, one, eight = runs["ref"], runs["one"], runs["eight"]
  return {"update_size": max_diff(ref[0], jax.tree.map(np.asarray, params)),
          "one_vs_ref_bit_equal": max_diff(one[0], ref[0]) == 0.0
          and np.array_equal(one[1], ref[1]),
          "eight_vs_ref_max_diff": max_diff(eight[0], ref[0]),
          "param_scale": max(float(np.max(np.abs(x))) for x in jax.tree.leaves(ref[0])),
          "loss_ref": ref[1].tolist(), "loss_eight": eight[1].tolist(),
          "collectives_eight": eight[2], "params_sharding_eight": eight[3]}


# ------------------------------------------------------------------------------------------
# The mapper's update: minibatches sharded over 8 devices vs one device.


def mapper() -> dict:
  from jaxplore.mapping import mapper as mapper_lib
  from jaxplore.mapping import pose, projection, train
  from jaxplore.train import mapper as job

  t, b, side, size = 2, 8, 16, 21
  cam = projection.CameraConfig(rows=side, width=side)
  local = projection.LocalMapConfig(size=size)
  rng = np.random.default_rng(0)
  depth = rng.uniform(0.5, 3.0, (t, b, side, side)).astype(np.float32)
  proj = jax.vmap(jax.vmap(lambda d: projection.project_depth(d, cam, local)))(depth)
  region = jax.vmap(jax.vmap(lambda d: projection.anticipation_region(d, cam, local)))(depth)
  gt = np.zeros((t, b, size, size, 2), np.float32)
  gt[..., 1] = 1.0
  gt[:, :, 3:6, :, 0] = 1.0
  gt = gt * np.asarray(region, np.float32)[..., None]
  samples = dict(rgb=rng.integers(0, 256, (t, b, side, side, 3), dtype=np.uint8),
                 depth=depth, gt_local=gt, gt_mask=np.asarray(region, np.float32),
                 prev_local=np.asarray(proj),
                 sensor_delta=np.tile(np.float32([0.25, 0, 0]), (t, b, 1)),
                 true_delta=np.tile(np.float32([0.22, 0.02, 0.03]), (t, b, 1)),
                 pose_valid=np.ones((t, b), np.float32))
  mcfg = mapper_lib.MapperConfig(width=0.125, unet_channels=(16, 32), camera=cam,
                                 local=local)
  pcfg = pose.PoseConfig(width=0.25, hidden=16, local=local)
  models, state0 = train.create(jax.random.key(0), mcfg, pcfg)
  runs = {}
  for name, mesh in (("ref", None), ("eight", parallel.make_mesh(8))):
    update = job.make_update(models, train.TrainConfig(), batch_size=8, mesh=mesh)
    state = jax.tree.map(jnp.copy, state0)
    s = jax.tree.map(jnp.asarray, samples)
    if mesh is not None:
      state = parallel.replicate(state, mesh)
      s = parallel.shard_batch(s, mesh, axis=1)
    compiled = update.lower(state, s, jax.random.key(1)).compile()
    new, m = compiled(state, s, jax.random.key(1))
    runs[name] = (jax.tree.map(np.asarray, new.params), np.asarray(m["loss"]),
                  collectives(compiled))
  ref, eight = runs["ref"], runs["eight"]
  return {"eight_vs_ref_max_diff": max_diff(eight[0], ref[0]),
          "update_size": max_diff(ref[0], jax.tree.map(np.asarray, state0.params)),
          "loss_ref": ref[1].tolist(), "loss_eight": eight[1].tolist(),
          "collectives_eight": eight[2]}


# ------------------------------------------------------------------------------------------
# The navigator's PPO iteration: envs and minibatches over 8 devices vs one device.

NAV_TINY = ("--config.num_envs=8", "--config.episode_length=25", "--config.camera_size=16",
            "--config.navigator.grid=8", "--config.navigator.crop=64",
            "--config.navigator.max_iterations=32", "--config.ppo_local.minibatches=5",
            "--config.num_scenes=2")


def navigator() -> dict:
  from jaxplore.train import config as config_lib
  from jaxplore.train import navigator as trainer

  cfg = config_lib.load_config(os.path.join(ROOT, "configs", "navigator", "tiny.py"),
                               list(NAV_TINY))
  parts, params = trainer.build(cfg)
  pool = trainer.scene_pool(cfg.family, cfg.num_scenes)
  runs = {}
  for name, mesh in (("one", parallel.make_mesh(1)), ("eight", parallel.make_mesh(8))):
    it = trainer.make_iteration(parts, pool, 0, mesh)
    state = parallel.replicate(trainer.init_state(parts, jax.tree.map(jnp.copy, params), 0),
                               mesh)
    compiled = it.lower(state, jnp.int32(0)).compile()
    new, loss, finite, metrics = compiled(state, jnp.int32(0))
    runs[name] = (jax.tree.map(np.asarray, {k: new[k] for k in ("global", "local")}),
                  float(loss), bool(finite), jax.tree.map(float, metrics),
                  collectives(compiled))
  one, eight = runs["one"], runs["eight"]
  moved = max_diff(one[0], jax.tree.map(np.asarray, params))
  return {"eight_vs_one_max_diff": max_diff(eight[0], one[0]), "update_size": moved,
          "loss_one": one[1], "loss_eight": eight[1], "finite": one[2] and eight[2],
          "area_one": one[3]["episode/area_seen_m2"],
          "area_eight": eight[3]["episode/area_seen_m2"], "collectives_eight": eight[4]}


# ------------------------------------------------------------------------------------------
# Errors.


def errors() -> dict:
  out = {}
  try:
    parallel.check_batch(6, parallel.make_mesh(8), "num_envs")
  except ValueError as err:
    out["check_batch"] = str(err)
  try:
    parallel.shard_batch(jnp.zeros((12, 3)), parallel.make_mesh(8), setting="--episodes")
  except ValueError as err:
    out["shard_batch"] = str(err)
  out["mesh_for_12"] = parallel.size(parallel.mesh_for(12))
  out["mesh_for_7"] = parallel.size(parallel.mesh_for(7))
  return out


# ------------------------------------------------------------------------------------------
# A small job through train.loop: a batch-sharded carry and replicated parameters.


def toy_init():
  return {"step": jnp.int32(0), "w": jnp.zeros((4,), jnp.float32),
          "carry": jnp.arange(24, dtype=jnp.float32).reshape(8, 3) / 10,
          "key": jax.random.split(jax.random.key(0), 8)}


def toy_job(workdir: str, total: int, seen: dict | None = None):
  """loop.Job over all devices: each step moves the carry (per env, keyed by env and step)
  and adds its mean (a reduction across the sharded envs) to w."""
  from jaxplore.train import loop

  mesh = parallel.make_mesh()
  rep, bat = parallel.replicated(mesh), parallel.batch_sharding(mesh)
  sh = {"step": rep, "w": rep, "carry": bat, "key": bat}

  @functools.partial(jax.jit, donate_argnums=0, in_shardings=(sh,),
                     out_shardings=(sh, rep))
  def step_fn(s):
    keys = jax.vmap(jax.random.fold_in, (0, None))(s["key"], s["step"])
    carry = 0.5 * s["carry"] + jax.vmap(lambda k: jax.random.normal(k, (3,)))(keys)
    w = s["w"] + jnp.sum(jnp.mean(carry, axis=0)) * jnp.arange(1.0, 5.0)
    return dict(s, step=s["step"] + 1, w=w, carry=carry), jnp.mean(carry ** 2)

  def train(state, step):
    if seen is not None and not seen:
      seen.update(carry=sharding_of(state["carry"]), w=sharding_of(state["w"]))
    state, loss = step_fn(state)
    return loop.Step(state=state, loss=loss[None], params_finite=jnp.bool_(True),
                     metrics={"toy/loss": loss})

  return loop.Job(name="toy", workdir=workdir, config=ml_collections.ConfigDict({"seed": 0}),
                  total_steps=total, log_every=1, eval_every=1000, checkpoint_every=1,
                  init=toy_init, train=train, step_of=lambda s: int(s["step"]),
                  sidecar=lambda s: {"kind": "toy"}, shardings=lambda s: sh,
                  tensorboard=False, progress=False)


def toy(workdir: str, total: str, out: str) -> dict:
  """Runs (or resumes) the toy job to `total` steps; its final checkpoint -> `out`.npz."""
  from jaxplore.train import loop

  seen: dict = {}
  summary = loop.run(toy_job(workdir, int(total), seen))
  ck = ckpt_lib.Checkpointer(workdir, create=False)
  final = ck.restore(jax.eval_shape(toy_init))
  ck.close()
  np.savez(out, w=np.asarray(final["w"]), carry=np.asarray(final["carry"]),
           step=np.asarray(final["step"]))
  return {"step": summary["step"], "devices": len(jax.devices()), "placed": seen}


def multi(workdir: str, total: str, out: str) -> dict:
  """One process of a multi-process run (jax.distributed over localhost, CPU collectives by
  gloo; the test sets JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID): host
  data by process ranges, then the toy job on the global mesh of every process's devices."""
  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  started = parallel.initialize()
  mine = list(parallel.process_range(10))
  pool = parallel.gather_hosts({"i": np.arange(10)[mine]}, 10)   # e.g. the scene pool
  mesh = parallel.make_mesh()
  envs = parallel.host_local_batch({"y": np.arange(8.0)[list(parallel.process_range(8))]},
                                   mesh, 8)                     # e.g. the mapper's robots
  result = toy(workdir, total, out)
  return {"started": started, "process": jax.process_index(), "processes": jax.process_count(),
          "local_devices": jax.local_device_count(), "mine": mine,
          "pool": pool["i"].tolist(), "envs": parallel.to_host(envs)["y"].tolist(),
          "envs_sharding": sharding_of(envs["y"]), **result}


CHECKS = {"captioner": captioner, "mapper": mapper, "navigator": navigator,
          "errors": errors, "toy": toy, "multi": multi}


if __name__ == "__main__":
  name, *args = sys.argv[1:]
  result = CHECKS[name](*args)
  print(json.dumps(result))
