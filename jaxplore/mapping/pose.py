"""The pose estimator (paper, Navigator/Pose Estimator) and pose error measures.

omega'_t are pose-sensor readings, omega_t the estimated poses, both (x m, y m, yaw rad) in
the global-map frame. Per step:
  1. Delta'_t = geometry.relative(omega'_{t-1}, omega'_t): the sensor's motion estimate in the
     agent frame at t-1 (forward m, left m, turn rad). (The paper writes omega'_t -
     omega'_{t-1}; expressing it in the agent frame is what makes it composable, Eq. 1.)
  2. l_{t-1} is rototranslated into the frame at t with Delta'_t
     (`registration.warp_local_to_frame`), concatenated with l_t (both [L, L, 2]
     probabilities) and fed to a CNN that outputs a correction;
     Delta_t = Delta'_t + correction. The last layer is zero-initialised, so an untrained
     estimator returns the sensor delta exactly (a safe prior).
  3. omega_t = geometry.compose(omega_{t-1}, Delta_t)   (Eq. 1), omega_0 = (0, 0, 0).
Training target: the true delta, geometry.relative(true omega_{t-1}, true omega_t).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.mapping import geometry
from jaxplore.mapping.mapper import ConvNormAct, init_functional
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.mapping.registration import warp_local_to_frame


@dataclasses.dataclass(frozen=True)
class PoseConfig:
  """Pose-estimator sizes. `width` scales channel counts."""
  width: float = 1.0
  channels: tuple[int, ...] = (32, 64, 128, 128)  # 3x3 stride-2 conv stages
  hidden: int = 256
  local: LocalMapConfig = LocalMapConfig()
  dtype: str = "float32"

  def scaled(self, n: int) -> int:
    return max(4, int(round(n * self.width)))


class PoseEstimator(nnx.Module):
  """(l_{t-1}, l_t, Delta'_t) -> corrected Delta_t (module docstring)."""

  def __init__(self, cfg: PoseConfig, *, rngs: nnx.Rngs):
    self.cfg = cfg
    dtype = jnp.dtype(cfg.dtype)
    convs = []
    cin = 4
    for c in cfg.channels:
      convs.append(ConvNormAct(cin, cfg.scaled(c), 3, 2, dtype=dtype, rngs=rngs))
      cin = cfg.scaled(c)
    self.convs = nnx.List(convs)
    side = cfg.local.size
    for _ in cfg.channels:
      side = (side + 1) // 2  # SAME padding, stride 2
    # Flatten, not global pooling: the translation is *where* the two maps disagree.
    hidden = cfg.scaled(cfg.hidden)
    self.fc = nnx.Linear(side * side * cin + 3, hidden, dtype=dtype, rngs=rngs)
    self.out = nnx.Linear(hidden, 3, kernel_init=nnx.initializers.zeros,
                          bias_init=nnx.initializers.zeros, rngs=rngs)

  def __call__(self, prev_local: jax.Array, local: jax.Array,
               sensor_delta: jax.Array) -> jax.Array:
    """Corrected motion.

    Args:
      prev_local: [B, L, L, 2] float32 l_{t-1} probabilities (or [L, L, 2]).
      local: [B, L, L, 2] float32 l_t probabilities.
      sensor_delta: [B, 3] float32 Delta'_t (forward m, left m, turn rad).

    Returns:
      [B, 3] float32 Delta_t in the same units ([3] for unbatched inputs).
    """
    single = local.ndim == 3
    if single:
      prev_local, local, sensor_delta = prev_local[None], local[None], sensor_delta[None]
    cfg = self.cfg
    warped = jax.vmap(warp_local_to_frame, in_axes=(0, 0, None))(
        prev_local, sensor_delta, cfg.local)
    x = jnp.concatenate([warped, local.astype(jnp.float32)], axis=-1)
    for conv in self.convs:
      x = conv(x)
    x = x.reshape(x.shape[0], -1)
    # The sensor delta in cells / degrees keeps the input features O(1).
    scale = jnp.array([cfg.local.cell_size, cfg.local.cell_size, math.radians(1.0)])
    x = jnp.concatenate([x, (sensor_delta / scale).astype(x.dtype)], axis=-1)
    x = nnx.relu(self.fc(x))
    correction = self.out(x).astype(jnp.float32) * scale
    delta = sensor_delta + correction
    delta = delta.at[:, 2].set(geometry.wrap_angle(delta[:, 2]))
    return delta[0] if single else delta


def pose_loss(pred_delta: jax.Array, true_delta: jax.Array, cell_size: float = 0.05,
              valid: jax.Array | None = None) -> jax.Array:
  """L1 pose loss in map cells and degrees: |dx| / cell + |dy| / cell + |dyaw|_deg.

  The units make a 1-cell (5 cm) and a 1-degree error cost the same, both O(1) for Adam.

  Args:
    pred_delta, true_delta: [B, 3] float32 (forward m, left m, turn rad).
    cell_size: metres per cell.
    valid: [B] float32 in {0, 1} (e.g. 0 at the first step of an episode); None = all.

  Returns:
    [] float32 mean over valid rows (0 if none).
  """
  d = pred_delta - true_delta
  err = (jnp.abs(d[..., 0]) + jnp.abs(d[..., 1])) / cell_size + jnp.abs(
      jnp.degrees(geometry.wrap_angle(d[..., 2])))
  if valid is None:
    return jnp.mean(err)
  valid = valid.astype(jnp.float32)
  return jnp.sum(err * valid) / jnp.maximum(jnp.sum(valid), 1.0)


def integrate(deltas: jax.Array, pose0: jax.Array | None = None) -> jax.Array:
  """Eq. 1 over a sequence: omega_t = compose(omega_{t-1}, Delta_t), t = 1..T.

  Args:
    deltas: [T, 3] float32 per-step deltas (agent frame of the previous step).
    pose0: [3] float32 omega_0; default (0, 0, 0), the global-map centre.

  Returns:
    [T, 3] float32 poses omega_1 .. omega_T.
  """
  if pose0 is None:
    pose0 = jnp.zeros(3, jnp.float32)

  def step(pose, delta):
    pose = geometry.compose(pose, delta)
    return pose, pose

  _, poses = jax.lax.scan(step, pose0.astype(jnp.float32), deltas.astype(jnp.float32))
  return poses


def translation_error(pred: jax.Array, true: jax.Array) -> jax.Array:
  """Euclidean position error, metres: ||pred.xy - true.xy|| over [..., 3] poses or deltas."""
  return jnp.linalg.norm(pred[..., :2] - true[..., :2], axis=-1)


def rotation_error(pred: jax.Array, true: jax.Array) -> jax.Array:
  """Absolute heading error, degrees in [0, 180]: |wrap(pred.yaw - true.yaw)|."""
  return jnp.abs(jnp.degrees(geometry.wrap_angle(pred[..., 2] - true[..., 2])))


def init_pose_estimator(key: jax.Array, cfg: PoseConfig) -> tuple[nnx.GraphDef, nnx.State]:
  """Builds the PoseEstimator under jit; returns (graphdef, nnx.Param state)."""
  return init_functional(lambda rngs: PoseEstimator(cfg, rngs=rngs), key)
