"""`jaxplore train mapper`: the mapper + pose-estimator training job.

    from jaxplore.train import config as config_lib, mapper
    cfg = config_lib.load_config("configs/mapper/tiny.py", ["--config.total_steps=8"])
    summary = mapper.train(cfg, "runs/mapper-tiny")

One call = one jitted rollout of the scripted explorer (`train.mapper_data`: T steps x B
apartments, noise on) + one jitted update that shuffles the T*B samples on device and runs
T*B / batch_size Adam steps (`mapping.train.make_train_step`) in a `lax.scan`, state donated.
The host loop is `train.loop.run` (resume, cadences, logs, the non-finite stop, checkpoints).

The checkpointed state is {'step', 'params', 'opt_state', 'rollout'}: 'rollout' is the
rollout's carry (`MapperData.reset` / `.rollout`: env states mid-episode, policy states,
previous frames; an opaque pytree here), so a resumed run continues the same episodes. Every
key derives from (seed, step), so a run interrupted and resumed ends with the same
parameters, bit for bit on CPU, as one that ran through.

A non-finite loss (or parameters) stops training with FloatingPointError; the bad state is
never saved, so the latest checkpoint is the last good one. Setting optim.max_grad_norm
(the advice) keeps the optimiser state's structure, so that checkpoint resumes with it.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore.mapping import load as mapping_load
from jaxplore.mapping import mapper as mapper_lib
from jaxplore.mapping import metrics as metrics_lib
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping import train as train_lib
from jaxplore.mapping.projection import LocalMapConfig, project_depth
from jaxplore.sim.env import EnvConfig, NoiseConfig
from jaxplore.train import loop
from jaxplore.train import mapper_data as data_lib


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


def model_configs(config: ml_collections.ConfigDict) -> dict[str, dict]:
  """The sidecar's model entries of `config`: what a resumed checkpoint must match."""
  parts = build_configs(config)
  return {"mapper": ckpt_lib.config_to_json(parts["mapper"]),
          "pose": ckpt_lib.config_to_json(parts["pose"])}


def sidecar(parts: dict[str, Any]) -> dict:
  """The JSON sidecar: model configs (enough to rebuild the models without this job)."""
  return {"kind": mapping_load.KIND,
          "mapper": ckpt_lib.config_to_json(parts["mapper"]),
          "pose": ckpt_lib.config_to_json(parts["pose"]),
          "train": ckpt_lib.config_to_json(parts["train"])}


# ------------------------------------------------------------------------------------------
# Jitted pieces.


def make_update(models: train_lib.Models, tcfg: train_lib.TrainConfig, batch_size: int,
                mesh=None):
  """update(state, samples [T, B, ...], key) -> (state, metrics {name: [K]}); jitted, donated.

  Shuffles the T*B samples on device and scans K = T*B / batch_size train steps. Also returns
  'params_finite' [K] (bool) so the host never saves parameters an update turned non-finite.

  mesh: a 'data' mesh (`jaxplore.parallel`): the samples come sharded over B, each step's
  batch is sharded over the devices and the state replicated (XLA averages the gradients).
  """
  step = train_lib.make_train_step(models, tcfg)

  def update(state, samples, key):
    flat = data_lib.flatten_and_shuffle(samples, key)
    n = jax.tree.leaves(flat)[0].shape[0]
    batches = jax.tree.map(lambda x: x.reshape((n // batch_size, batch_size) + x.shape[1:]),
                           flat)
    batches = parallel.constrain(batches, mesh, axis=1)   # [K, batch_size(sharded), ...]

    def body(st, batch):
      st, m = step(st, batch)
      m["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                              for x in jax.tree.leaves(st.params)]))
      return st, m

    return jax.lax.scan(body, state, batches)

  if mesh is None:
    return jax.jit(update, donate_argnums=0)
  rep = parallel.replicated(mesh)
  return jax.jit(update, donate_argnums=0, out_shardings=rep,
                 in_shardings=(rep, parallel.batch_sharding(mesh, axis=1), rep))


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
# The job.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) the mapper and the pose estimator; returns a summary dict.

  Not jittable: host code around two jitted programs (module docstring).

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
    checkpoint.StorageError: workdir cannot be written or read (one line: path and fix).
  """
  ckpt_lib.check_writable(workdir)   # before minutes of compilation, not after
  parts = build_configs(config)
  k_init, k_data, k_loop, k_val = jax.random.split(jax.random.key(config.seed), 4)
  models, _ = mapping_load.abstract_models(parts["mapper"], parts["pose"])
  map_fn, _ = train_lib.make_apply(models)
  mesh = parallel.make_mesh()   # every device: robots and minibatches sharded over them
  parallel.check_batch(config.data.num_envs, mesh, "data.num_envs")
  parallel.check_batch(config.batch_size, mesh, "batch_size")
  # Validation shards its robots too where they divide the devices, else runs replicated.
  val_mesh = mesh if config.val.num_envs % parallel.size(mesh) == 0 else None
  update = make_update(models, parts["train"], config.batch_size, mesh)
  evaluate = make_evaluate(models, parts["local"], parts["env"].camera, config.val.chunk)
  mapper_mode = parts["data"].prev_local == "mapper"
  built: dict[str, data_lib.MapperData] = {}

  def data(split: str) -> data_lib.MapperData:
    # Built on first use (apartments generated, env checked), so that a resume the loop
    # refuses is refused before any of that.
    if split not in built:
      built[split] = data_lib.MapperData(parts[split], parts["local"], parts["env"], map_fn,
                                         mesh=mesh if split == "data" else val_mesh)
    return built[split]

  def init():
    _, ts = train_lib.create(k_init, parts["mapper"], parts["pose"], parts["train"])
    carry = data("data").reset(jax.random.fold_in(k_data, 0),
                               ts.params["mapper"] if mapper_mode else None)
    return {"step": ts.step, "params": ts.params, "opt_state": ts.opt_state,
            "rollout": carry}

  def train_call(state, step):
    k_roll, k_shuffle = jax.random.split(jax.random.fold_in(k_loop, step))
    carry, samples = data("data").rollout(state["rollout"], k_roll,
                                          state["params"]["mapper"] if mapper_mode else None)
    ts, m = update(train_lib.TrainState(step=state["step"], params=state["params"],
                                        opt_state=state["opt_state"]), samples, k_shuffle)
    finite = m.pop("params_finite")
    return loop.Step(state={"step": ts.step, "params": ts.params, "opt_state": ts.opt_state,
                            "rollout": carry},
                     loss=m["loss"], params_finite=finite,
                     metrics={f"train/{k}": v for k, v in m.items()})

  def val_metrics(state):
    # The val rollout is the same every time (fixed key), so numbers are comparable.
    p = state["params"]["mapper"] if mapper_mode else None
    k1, k2 = jax.random.split(k_val)
    val = data("val")
    _, samples = val.rollout(val.reset(k1, p), k2, p)
    return {k: float(v) for k, v in jax.device_get(evaluate(state["params"], samples)).items()}

  def like(side):
    data("data")   # outside the trace: its apartments are constants, not tracers
    return jax.eval_shape(init)

  def shardings(state):
    # The rollout carry (robots mid-episode) over the devices, the rest replicated.
    rep = parallel.replicated(mesh)
    return {k: parallel.batch_shardings(v, mesh) if k == "rollout" else
            jax.tree.map(lambda _: rep, v) for k, v in state.items()}

  side = sidecar(parts)
  return loop.run(loop.Job(
      name="mapper", workdir=workdir, config=config, total_steps=config.total_steps,
      log_every=config.log_every, eval_every=config.eval_every,
      checkpoint_every=config.checkpoint_every, init=init, train=train_call,
      step_of=lambda s: int(s["step"]), sidecar=lambda s: side, models=model_configs,
      evaluate=val_metrics, like=like, shardings=shardings,
      max_seconds=float(config.get("max_seconds", 0.0)),
      max_to_keep=config.max_to_keep, tensorboard=config.tensorboard, progress=progress,
      advice="lower optim.learning_rate or set optim.max_grad_norm (e.g. "
             "--config.optim.max_grad_norm=1.0)"))
