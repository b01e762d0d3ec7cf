"""`jaxplore train mapper`: the mapper + pose-estimator training job.

    from jaxplore.train import config as config_lib, mapper
    cfg = config_lib.load_config("configs/mapper/tiny.py", ["--config.total_steps=8"])
    summary = mapper.train(cfg, "runs/mapper-tiny")

One iteration = one jitted rollout of the scripted explorer (`mapping.data`: T steps x B
apartments, noise on) + one jitted update that shuffles the T*B samples on device and runs
T*B / batch_size Adam steps (`mapping.train.make_train_step`) in a `lax.scan`, state donated.

The host loop (`train`) is NOT jittable and is not meant to be: it moves only the per-step
metrics to the host, checks that the loss and the parameters are finite, logs (JSON lines +
TensorBoard), validates on val apartments, and checkpoints. Resume is automatic: rerunning
with the same workdir restores the latest checkpoint and continues at its step. What resume
restores exactly: parameters, optimiser state and step; the rollout restarts fresh episodes
(the env state is not checkpointed), seeded by (seed, step), so a resumed run is
deterministic but is not bit-identical to an uninterrupted one after the resume point.

A non-finite loss (or parameters) stops training with FloatingPointError; the bad state is
never saved, so the latest checkpoint is the last good one.
"""
from __future__ import annotations

import json
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from tqdm import tqdm

from jaxplore.mapping import data as data_lib
from jaxplore.mapping import mapper as mapper_lib
from jaxplore.mapping import metrics as metrics_lib
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping import train as train_lib
from jaxplore.mapping.projection import LocalMapConfig, project_depth
from jaxplore.report import curves
from jaxplore.sim.env import EnvConfig, NoiseConfig
from jaxplore.train import checkpoint as ckpt_lib
from jaxplore.train.logging import MetricWriter, StepRate


# ------------------------------------------------------------------------------------------
# Config -> component configs.


def build_configs(config: ml_collections.ConfigDict) -> dict[str, Any]:
  """The frozen dataclass configs of every component, validated (errors name the key)."""
  c = config
  env = EnvConfig(noise=NoiseConfig(scale=c.data.noise_scale))
  local = LocalMapConfig(size=c.local.size, cell_size=c.local.cell_size)
  mcfg = mapper_lib.MapperConfig(width=c.mapper.width,
                                 resnet_channels=tuple(c.mapper.resnet_channels),
                                 unet_channels=tuple(c.mapper.unet_channels),
                                 camera=env.camera, local=local, dtype=c.mapper.dtype)
  sm = c.pose.get("scan_match")
  scan_match = None
  if sm is not None and sm.enabled:
    scan_match = pose_lib.ScanMatchConfig(**{k: v for k, v in sm.items() if k != "enabled"})
  pcfg = pose_lib.PoseConfig(width=c.pose.width, channels=tuple(c.pose.channels),
                             hidden=c.pose.hidden, local=local, dtype=c.pose.dtype,
                             scan_match=scan_match,
                             learn_residual=c.pose.get("learn_residual", True))
  tcfg = train_lib.TrainConfig(
      learning_rate=c.optim.learning_rate, pose_weight=c.optim.pose_weight,
      pose_grad_to_mapper=c.optim.pose_grad_to_mapper,
      max_grad_norm=c.optim.max_grad_norm if c.optim.max_grad_norm > 0 else None,
      occupied_weight=c.optim.get("occupied_weight", 1.0))
  data = data_lib.DataConfig(family=c.data.family, split="train",
                             first_scene=c.data.first_scene, num_envs=c.data.num_envs,
                             rollout_steps=c.data.rollout_steps,
                             episode_length=c.data.episode_length,
                             prev_local=c.data.prev_local)
  val = data_lib.DataConfig(family=c.data.family, split="val", first_scene=c.val.first_scene,
                            num_envs=c.val.num_envs, rollout_steps=c.val.steps,
                            # one episode per val apartment: no reset inside the rollout
                            episode_length=c.val.steps + 1, prev_local=c.data.prev_local)
  samples = data.num_envs * data.rollout_steps
  if c.batch_size < 1 or samples % c.batch_size:
    raise ValueError(f"batch_size={c.batch_size} must divide data.num_envs * "
                     f"data.rollout_steps = {samples} (the samples of one rollout)")
  k = samples // c.batch_size
  for name in ("total_steps", "log_every", "eval_every", "checkpoint_every"):
    v = c[name]
    if v < 1 or v % k:
      raise ValueError(f"{name}={v} must be a positive multiple of the updates per rollout, "
                       f"data.num_envs * data.rollout_steps / batch_size = {k}")
  return dict(env=env, local=local, mapper=mcfg, pose=pcfg, train=tcfg, data=data, val=val,
              updates_per_rollout=k)


def sidecar(config: ml_collections.ConfigDict, parts: dict[str, Any]) -> dict:
  """The JSON sidecar: model configs (enough to rebuild the models) and the run config."""
  return {"kind": "jaxplore.mapper+pose",
          "mapper": ckpt_lib.config_to_json(parts["mapper"]),
          "pose": ckpt_lib.config_to_json(parts["pose"]),
          "train": ckpt_lib.config_to_json(parts["train"]),
          "config": json.loads(config.to_json())}


# ------------------------------------------------------------------------------------------
# Jitted pieces.


def make_update(models: train_lib.Models, tcfg: train_lib.TrainConfig, batch_size: int):
  """update(state, samples [T, B, ...], key) -> (state, metrics {name: [K]}); jitted, donated.

  Shuffles the T*B samples on device and scans K = T*B / batch_size train steps. Also returns
  'params_finite' [K] (bool) so the host never saves parameters an update turned non-finite.
  """
  step = train_lib.make_train_step(models, tcfg)

  def update(state, samples, key):
    flat = data_lib.flatten_and_shuffle(samples, key)
    n = jax.tree.leaves(flat)[0].shape[0]
    batches = jax.tree.map(lambda x: x.reshape((n // batch_size, batch_size) + x.shape[1:]),
                           flat)

    def body(st, batch):
      st, m = step(st, batch)
      m["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                              for x in jax.tree.leaves(st.params)]))
      return st, m

    return jax.lax.scan(body, state, batches)

  return jax.jit(update, donate_argnums=0)


def make_evaluate(models: train_lib.Models, local: LocalMapConfig, camera, chunk: int):
  """evaluate(params, samples [T, B, ...]) -> {'val/...': []} map and pose quality. Jitted.

  Map quality (`mapping.metrics.map_quality`, over the L x L window against the GT local
  map at the true pose, inside-apartment cells): the neural mapper vs. the geometric
  projection of the same depth. Pose: per-step delta errors of the pose estimator vs. the raw
  odometry delta, over steps with pose_valid (cm and degrees).
  """
  map_fn, pose_fn = train_lib.make_apply(models)
  cell = local.cell_size

  def evaluate(params, samples):
    s = data_lib.flatten_and_shuffle(samples, None)
    probs = jax.lax.map(lambda x: map_fn(params["mapper"], x[0], x[1]),
                        (s["rgb"], s["depth"]), batch_size=chunk)
    geo = jax.vmap(project_depth, in_axes=(0, None, None))(s["depth"], camera, local)
    codes = jnp.where(s["gt_mask"] > 0.5, jnp.where(s["gt_local"][..., 0] > 0.5, 2, 1),
                      0).astype(jnp.uint8)
    qn = metrics_lib.map_quality(probs, codes, cell)
    qg = metrics_lib.map_quality(geo, codes, cell)
    delta = jax.lax.map(lambda x: pose_fn(params["pose"], *x),
                        (s["prev_local"], probs, s["sensor_delta"]), batch_size=chunk)
    valid = s["pose_valid"]

    def vmean(x):
      return jnp.sum(x * valid) / jnp.maximum(jnp.sum(valid), 1.0)

    true = s["true_delta"]
    return {
        "val/mapper_iou": jnp.mean(qn["iou"]),
        "val/mapper_acc_m2": jnp.mean(qn["acc_m2"]),
        "val/projection_iou": jnp.mean(qg["iou"]),
        "val/projection_acc_m2": jnp.mean(qg["acc_m2"]),
        "val/pose_trans_err_cm": 100 * vmean(pose_lib.translation_error(delta, true)),
        "val/pose_rot_err_deg": vmean(pose_lib.rotation_error(delta, true)),
        "val/odometry_trans_err_cm": 100 * vmean(
            pose_lib.translation_error(s["sensor_delta"], true)),
        "val/odometry_rot_err_deg": vmean(pose_lib.rotation_error(s["sensor_delta"], true)),
    }

  return jax.jit(evaluate)


# ------------------------------------------------------------------------------------------
# The host loop.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) the mapper and the pose estimator; returns a summary dict.

  Not jittable: this is the host loop (module docstring).

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
  """
  parts = build_configs(config)
  k_updates = parts["updates_per_rollout"]
  root = jax.random.key(config.seed)
  k_init, k_data, k_loop, k_val = jax.random.split(root, 4)
  models, state = train_lib.create(k_init, parts["mapper"], parts["pose"], parts["train"])

  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=config.max_to_keep)
  writer = MetricWriter(workdir, tensorboard=config.tensorboard)
  side = sidecar(config, parts)
  try:
    start = ckpt.latest_step()
    if start is not None:
      state = ckpt.restore(state, start)
      state = jax.tree.map(jnp.asarray, state)
    start = int(state.step)
    if start > config.total_steps:
      raise ValueError(f"workdir {workdir} holds step {start} > total_steps="
                       f"{config.total_steps}; raise total_steps or use a fresh workdir")

    map_fn, _ = train_lib.make_apply(models)
    data = data_lib.MapperData(parts["data"], parts["local"], parts["env"], map_fn)
    val = data_lib.MapperData(parts["val"], parts["local"], parts["env"], map_fn)
    update = make_update(models, parts["train"], config.batch_size)
    evaluate = make_evaluate(models, parts["local"], parts["env"].camera, config.val.chunk)
    mapper_mode = parts["data"].prev_local == "mapper"

    def val_metrics(params):
      # The val rollout is the same every time (fixed key), so numbers are comparable.
      p = params["mapper"] if mapper_mode else None
      k1, k2 = jax.random.split(k_val)
      _, samples = val.rollout(val.reset(k1, p), k2, p)
      return jax.device_get(evaluate(params, samples))

    carry = data.reset(jax.random.fold_in(k_data, start),
                       state.params["mapper"] if mapper_mode else None)
    step, last, last_val = start, {}, {}
    max_seconds = float(config.get("max_seconds", 0.0))
    t0 = time.time()
    rate = StepRate()   # a rollout and its updates are one training call
    bar = tqdm(total=config.total_steps, initial=start, desc="train mapper", unit="step",
               disable=not progress)
    while step < config.total_steps:
      t_call = time.perf_counter()
      k_roll, k_shuffle = jax.random.split(jax.random.fold_in(k_loop, step))
      carry, samples = data.rollout(carry, k_roll,
                                    state.params["mapper"] if mapper_mode else None)
      state, metrics = update(state, samples, k_shuffle)
      metrics = jax.device_get(metrics)
      rate.add(k_updates, time.perf_counter() - t_call)
      loss = np.asarray(metrics["loss"])
      if not (np.all(np.isfinite(loss)) and np.all(metrics["params_finite"])):
        bad = step + 1 + int(np.argmax(~np.isfinite(loss) | ~metrics["params_finite"]))
        good = ckpt.latest_step()
        raise FloatingPointError(
            f"non-finite loss or parameters at step {bad} (losses of this rollout: "
            f"{loss.tolist()}); training stopped and this state was NOT saved. Last good "
            f"checkpoint: {'none' if good is None else ckpt.step_dir(good)}. Fix: lower "
            "optim.learning_rate or set optim.max_grad_norm, then rerun with the same "
            "--workdir to resume from it.")
      step = int(state.step)
      bar.update(k_updates)
      last = {f"train/{k}": float(np.mean(v)) for k, v in metrics.items()
              if k != "params_finite"}
      bar.set_postfix(loss=f"{last['train/loss']:.3f}")
      if step % config.log_every == 0:
        writer.write(step, {**last, **rate.metrics()})
      # A wall-clock budget (max_seconds > 0) ends the run like total_steps does: validate,
      # save, return; rerunning with the same workdir resumes from here.
      out_of_time = 0 < max_seconds < time.time() - t0
      final = step == config.total_steps or out_of_time
      if step % config.eval_every == 0 or final:
        last_val = {k: float(v) for k, v in val_metrics(state.params).items()}
        writer.write(step, last_val)
      if step % config.checkpoint_every == 0 or final:
        ckpt.save(step, state, side)
      if out_of_time:
        break
    bar.close()
    if ckpt.latest_step() != step:  # e.g. resumed at total_steps: make sure it is on disk
      ckpt.save(step, state, side)
    return {"step": step, "workdir": os.path.abspath(workdir),
            "checkpoint": ckpt.step_dir(step), **last, **rate.metrics(), **last_val,
            "wall_seconds": round(time.time() - t0, 2),
            "device": jax.devices()[0].device_kind}
  finally:
    writer.close()
    ckpt.close()
    curves.write_run_curves(workdir)   # <workdir>/curves.png, also after a NaN stop
