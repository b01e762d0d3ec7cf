"""One jitted training step for the mapper and the pose estimator, trained jointly.

Data (built by the caller from the simulator; B samples, one step of one agent each):
  batch = {
    'rgb':          [B, H, W, 3] uint8 observation at t,
    'depth':        [B, H, W] float32 z-depth at t, metres, 0 = no return,
    'gt_local':     [B, L, L, 2] float32 target at t (`registration.anticipation_target`:
                    true occupancy at the TRUE pose on the anticipation region R of the
                    depth at t; (1, 1) obstacle, (0, 1) free, (1, 0) outside the
                    apartment, (0, 0) outside R),
    'gt_mask':      [B, L, L] float32 R, where the target is defined (same function),
    'prev_local':   [B, L, L, 2] float32 l_{t-1} probabilities (the mapper's output stored
                    by the rollout, or the geometric projection of the depth at t-1),
    'sensor_delta': [B, 3] float32 Delta'_t = relative(omega'_{t-1}, omega'_t) from the
                    noisy pose sensor (forward m, left m, turn rad),
    'true_delta':   [B, 3] float32 relative(true omega_{t-1}, true omega_t),
    'pose_valid':   optional [B] float32, 0 where t is an episode's first step,
  }
Loss = mapper_loss(mapper(rgb, depth), gt_local, gt_mask, occupied_weight)
       + pose_weight * pose_loss(pose(prev_local, sigmoid(logits), sensor_delta), true_delta).
l_t enters the pose estimator through stop_gradient unless `pose_grad_to_mapper`, so the
pose loss does not pull the map away from its own target. Adam, lr 1e-3 (the paper).
The step returns the loss in its metrics: the caller must check it is finite (and stop,
keeping the last good checkpoint) — the step itself never raises inside jit.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from jaxplore.mapping import mapper as mapper_lib
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping import metrics as metrics_lib
from jaxplore.mapping import registration


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  learning_rate: float = 1e-3
  pose_weight: float = 1.0
  pose_grad_to_mapper: bool = False
  max_grad_norm: float | None = None   # global-norm clipping if set (None: off)
  occupied_weight: float = 1.0   # obstacle-target cells' weight in the BCE (mapper_loss)

  def __post_init__(self):
    if not self.occupied_weight > 0:
      raise ValueError(f"occupied_weight = {self.occupied_weight}: it weights obstacle cells "
                       "in the mapper's BCE and must be > 0 (1 = unweighted)")


@struct.dataclass
class TrainState:
  """Everything that changes between steps; a pytree (donatable)."""
  step: jax.Array        # [] int32
  params: Any            # {'mapper': nnx.State, 'pose': nnx.State}
  opt_state: Any         # optax state of `params`


@dataclasses.dataclass(frozen=True)
class Models:
  """Static halves of the split models (hashable graph definitions)."""
  mapper: Any
  pose: Any


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
  """Global-norm clipping (at max_grad_norm; inf when None) then Adam.

  The clipping stays in the chain when it is off, so turning it on or off keeps the
  optimiser state's structure: a checkpoint written either way resumes the other way (the
  non-finite-loss advice is to set max_grad_norm and resume). Clipping at inf is exact: the
  gradients pass through `jnp.where` unscaled.
  """
  limit = float("inf") if cfg.max_grad_norm is None else cfg.max_grad_norm
  return optax.chain(optax.clip_by_global_norm(limit), optax.adam(cfg.learning_rate))


def create(key: jax.Array, mapper_cfg: mapper_lib.MapperConfig, pose_cfg: pose_lib.PoseConfig,
           cfg: TrainConfig = TrainConfig()) -> tuple[Models, TrainState]:
  """Builds both models, splits them once and initialises Adam."""
  if mapper_cfg.local != pose_cfg.local:
    raise ValueError("MapperConfig.local and PoseConfig.local differ: the pose estimator "
                     "reads the mapper's local maps, give both the same LocalMapConfig")
  k_map, k_pose = jax.random.split(key)
  m_def, m_params = mapper_lib.init_mapper(k_map, mapper_cfg)
  p_def, p_params = pose_lib.init_pose_estimator(k_pose, pose_cfg)
  params = {"mapper": m_params, "pose": p_params}
  state = TrainState(step=jnp.zeros((), jnp.int32), params=params,
                     opt_state=make_optimizer(cfg).init(params))
  return Models(m_def, p_def), state


def loss_fn(params: Any, models: Models, batch: dict[str, jax.Array],
            cfg: TrainConfig) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Joint loss and its parts (module docstring); pure, differentiable in `params`."""
  mapper = nnx.merge(models.mapper, params["mapper"])
  pose_net = nnx.merge(models.pose, params["pose"])
  logits = mapper(batch["rgb"], batch["depth"])
  m_loss, m_aux = mapper_lib.mapper_loss(logits, batch["gt_local"], batch["gt_mask"],
                                         cfg.occupied_weight)
  local = jax.nn.sigmoid(logits)
  if not cfg.pose_grad_to_mapper:
    local = jax.lax.stop_gradient(local)
  delta = pose_net(batch["prev_local"], local, batch["sensor_delta"])
  valid = batch.get("pose_valid")
  cell = mapper.cfg.local.cell_size
  p_loss = pose_lib.pose_loss(delta, batch["true_delta"], cell, valid)
  loss = m_loss + cfg.pose_weight * p_loss

  # Local map quality on R against the target, as a training signal to watch: IoU over the
  # apartment cells of R, and the area called free beyond the walls in R.
  gt_codes = registration.target_codes(batch["gt_local"], batch["gt_mask"])
  q = metrics_lib.map_quality(local, gt_codes, cell, valid=batch["gt_mask"] > 0.5)
  out = {
      "loss": loss,
      "mapper/loss": m_loss,
      "mapper/occ_bce": m_aux["occ_bce"],
      "mapper/exp_bce": m_aux["exp_bce"],
      "mapper/local_iou": jnp.mean(q["iou"]),
      "mapper/local_outside_free_m2": jnp.mean(q["outside_free_m2"]),
      "pose/loss": p_loss,
      "pose/trans_err_m": jnp.mean(pose_lib.translation_error(delta, batch["true_delta"])),
      "pose/rot_err_deg": jnp.mean(pose_lib.rotation_error(delta, batch["true_delta"])),
      "pose/sensor_trans_err_m": jnp.mean(
          pose_lib.translation_error(batch["sensor_delta"], batch["true_delta"])),
  }
  return loss, out


def make_train_step(models: Models, cfg: TrainConfig = TrainConfig()
                    ) -> Callable[[TrainState, dict[str, jax.Array]],
                                  tuple[TrainState, dict[str, jax.Array]]]:
  """Returns train_step(state, batch) -> (state, metrics), jitted, state donated.

  metrics: dict of [] float32 ('loss', 'mapper/*', 'pose/*', 'grad_norm'); check
  jnp.isfinite(metrics['loss']) on the host.
  """
  tx = make_optimizer(cfg)

  def train_step(state: TrainState, batch: dict[str, jax.Array]):
    grads, metrics = jax.grad(loss_fn, has_aux=True)(state.params, models, batch, cfg)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics["grad_norm"] = optax.tree.norm(grads)
    return TrainState(step=state.step + 1, params=params, opt_state=opt_state), metrics

  return jax.jit(train_step, donate_argnums=0)


def make_apply(models: Models):
  """Inference helpers for the rollout (pure; close over the static graph definitions).

  Returns (map_fn, pose_fn):
    map_fn(mapper_params, rgb, depth) -> [.., L, L, 2] float32 probabilities;
    pose_fn(pose_params, prev_local, local, sensor_delta) -> [.., 3] corrected delta.
  Both accept one agent (no batch axis) or a batch; call them inside your jit / vmap.
  """
  def map_fn(params, rgb, depth):
    return jax.nn.sigmoid(nnx.merge(models.mapper, params)(rgb, depth))

  def pose_fn(params, prev_local, local, sensor_delta):
    return nnx.merge(models.pose, params)(prev_local, local, sensor_delta)

  return map_fn, pose_fn
