"""The pose estimator (paper, Navigator/Pose Estimator) and pose error measures.

omega'_t are pose-sensor readings, omega_t the estimated poses, both (x m, y m, yaw rad) in
the global-map frame. Per step:
  1. Delta'_t = geometry.relative(omega'_{t-1}, omega'_t): the sensor's motion estimate in the
     agent frame at t-1 (forward m, left m, turn rad). (The paper writes omega'_t -
     omega'_{t-1}; expressing it in the agent frame is what makes it composable, Eq. 1.)
  2. Scan matching (`scan_match`, parameter-free but for a learned temperature): the
     reference map l_{t-1} is rototranslated into the frame at t with Delta'_t composed with
     each of a small grid of residual hypotheses (`registration.warp_local_to_frame`,
     bilinear, sub-cell) and scored against l_t on the obstacle channel over the cells both
     maps have explored. A Gaussian prior of the sensor's noise turns the scores into a
     posterior over the grid; its mean (a soft-argmax) is the scan-matching residual.
     A flat volume (no structure, nothing explored in common) leaves the prior, whose mean
     on the symmetric grid is 0: the estimate falls back to the sensor delta.
  3. l_{t-1}, warped with the scan-matched delta, is concatenated with l_t (both [L, L, 2]
     probabilities) and fed to a CNN; with the volume's log-posterior it outputs a residual
     correction: Delta_t = Delta'_t + scan-match residual + learned residual. The last
     layer is zero-initialised, so an untrained estimator returns the scan-matching
     estimate (the sensor delta exactly without `scan_match`).
  4. omega_t = geometry.compose(omega_{t-1}, Delta_t)   (Eq. 1), omega_0 = (0, 0, 0).
Training target: the true delta, geometry.relative(true omega_{t-1}, true omega_t).

The reference "l_{t-1}" is what the caller passes: the previous local map (the paper), or
the global map built so far seen from omega_{t-1} (`navigator_maps`, pose_reference =
"global"), which holds l_{t-1} and everything registered before it, so that the matcher
re-localises against the map instead of chaining frame-to-frame errors.

Why the global reference: scan-to-map matching re-localises against what was mapped, so its
errors do not chain; over 1000-step episodes it cuts raw odometry's final error several times,
while frame-to-frame matching (the paper's l_{t-1}) lets small per-step biases add up
(benchmarks/README.md, "Pose estimation: what the design rests on", has the measurements).
One episode's outcome is sensitive to micron-level changes of the inputs (a rare wrong
lock-on costs ~10 deg), so compare means over many episodes.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxplore import geometry
from jaxplore.mapping.mapper import ConvNormAct, init_functional
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.mapping.registration import warp_local_to_frame

Search = Literal["joint", "separable"]
Score = Literal["masked", "unknown_agrees"]


@dataclasses.dataclass(frozen=True)
class ScanMatchConfig:
  """The scan-matching cost volume and its posterior (module docstring, step 2).

  Hypotheses: yaw residuals theta in [-yaw_range, yaw_range] deg in yaw_step steps (K
  values) and translations s in [-shift_range, shift_range]^2 cells in shift_step steps (S
  = n^2 values) of the warped reference on the frame-t grid (a shift u of the warped map
  is the translation R(yaw) u of the frame t in the frame t-1). Each yaw is one bilinear
  warp of the reference (`registration.warp_local_to_frame`); each shift is a static
  bilinear shift of that warp (4 slices), so no hypothesis but the yaws costs a gather.
    * "separable" (default): yaw (K, no shift), then shift (S, at that yaw), then yaw
      again (K, at that shift): 2K + 1 warps and 2K + S scores.
    * "joint": all K x S pairs: K warps and K * S scores.
  Cost per agent and step, L = 101 (10.2k cells), defaults K = 13, S = 49: a warp is a
  4-tap gather of 2 channels (~25 flop-equivalents a cell), a score ~5 flops a cell plus
  ~16 for a shift. Separable: 27 warps + 26 unshifted + 49 shifted scores ~ 19 MFLOP,
  with ~1 MB of [K, L, L, 2] float32 warps read about once (~1 TFLOP/s at 50k frames/s).
  Joint: 13 warps + 637 shifted scores ~ 140 MFLOP, the warps read 49 times (~7 TFLOP/s
  at 50k frames/s: too much for the rollout). L = 61 costs 2.8x less. The CNN head is
  apart (one more warp and its convs).

  Score of hypothesis h, over m = explored(reference at Delta') * explored(l_t), fixed
  across hypotheses (no hypothesis wins by moving cells out of the overlap), with o_h,
  e_h the warped reference's obstacle and explored channels and b the obstacle channel of
  l_t:
    "unknown_agrees" (default): C(h) = sum m (o_h - e_h b)^2. Where the bilinear support
      of a sample is partly unexplored, that part is taken to agree with l_t (the
      reference predicts o_h + (1 - e_h) b).
    "masked": C(h) = sum m (o_h - b)^2: unexplored cells (obstacle 0) blended in at the
      border of the reference's explored area count as free, which pulls every estimate
      towards "no motion" (measured: turns under-estimated by 0.1-0.15 deg a step).
  Posterior: log p(h) = -g (C(h) - min C) / temperature - |u|^2 / (2 prior_xy^2) -
  theta^2 / (2 prior_yaw^2), confidence g = n / (n + min_obstacle_cells), n the obstacle
  cells of l_t in the overlap. The priors are the pose sensor's per-step noise
  (sim.env.NoiseConfig: 1 cm, 0.5 deg); the default grid covers +-3 sigma of it. The
  estimate is the posterior mean (soft-argmax); a flat volume gives the prior's mean, 0.
  """
  search: Search = "separable"
  score: Score = "unknown_agrees"
  yaw_range_deg: float = 1.5
  yaw_step_deg: float = 0.25
  shift_range_cells: float = 0.75
  shift_step_cells: float = 0.25
  temperature: float = 0.5           # SSD units (cells of squared probability)
  learn_temperature: bool = True     # log-temperature is a parameter, initialised here
  prior_xy_m: float = 0.01           # std of the residual's x and y, metres
  prior_yaw_deg: float = 0.5         # std of the residual's yaw, degrees
  min_obstacle_cells: float = 10.0   # overlap obstacle cells at which g = 1/2
  # std (cells) of a Gaussian blur of both obstacle channels before scoring; 0 = off: a blur
  # sharpens single matches but loses over whole episodes (benchmarks/README.md, "Pose
  # estimation").
  smooth_cells: float = 0.0

  def __post_init__(self):
    if self.search not in ("joint", "separable"):
      raise ValueError(f"ScanMatchConfig.search must be 'joint' or 'separable'; got "
                       f"{self.search!r}")
    if self.score not in ("masked", "unknown_agrees"):
      raise ValueError(f"ScanMatchConfig.score must be 'masked' or 'unknown_agrees'; got "
                       f"{self.score!r}")
    for name in ("yaw_step_deg", "shift_step_cells", "temperature", "prior_xy_m",
                 "prior_yaw_deg"):
      if not getattr(self, name) > 0:
        raise ValueError(f"ScanMatchConfig.{name}={getattr(self, name)} must be > 0")
    for name in ("yaw_range_deg", "shift_range_cells", "min_obstacle_cells", "smooth_cells"):
      if not getattr(self, name) >= 0:
        raise ValueError(f"ScanMatchConfig.{name}={getattr(self, name)} must be >= 0")

  def yaws(self) -> np.ndarray:
    """[K] float32 yaw hypotheses, radians, symmetric about 0 (K odd)."""
    n = int(round(self.yaw_range_deg / self.yaw_step_deg))
    return np.radians((np.arange(2 * n + 1) - n) * self.yaw_step_deg).astype(np.float32)

  def shifts(self) -> np.ndarray:
    """[S, 2] float32 (row, col) shift hypotheses of the warped reference, cells."""
    n = int(round(self.shift_range_cells / self.shift_step_cells))
    v = (np.arange(2 * n + 1) - n) * self.shift_step_cells
    r, c = np.meshgrid(v, v, indexing="ij")
    return np.stack([r.ravel(), c.ravel()], axis=-1).astype(np.float32)

  @property
  def num_features(self) -> int:
    """Length of the log-posterior vector `scan_match` returns."""
    k, s = len(self.yaws()), len(self.shifts())
    return k * s if self.search == "joint" else 2 * k + s


@dataclasses.dataclass(frozen=True)
class PoseConfig:
  """Pose-estimator parts and sizes. `width` scales the CNN's channel counts.

  scan_match None: the CNN alone on the sensor delta (the first checkpoints).
  learn_residual False: no CNN, Delta_t = the scan-matching estimate; only the temperature
  is learned: a CNN residual's per-step error beats the sensor's, but its small per-step
  biases add up over an episode (benchmarks/README.md, "Pose estimation").
  """
  width: float = 1.0
  channels: tuple[int, ...] = (32, 64, 128, 128)  # 3x3 stride-2 conv stages
  hidden: int = 256
  local: LocalMapConfig = LocalMapConfig()
  dtype: str = "float32"
  scan_match: ScanMatchConfig | None = ScanMatchConfig()
  learn_residual: bool = True

  def __post_init__(self):
    if self.scan_match is None and not self.learn_residual:
      raise ValueError("PoseConfig with scan_match=None and learn_residual=False estimates "
                       "nothing (it is the raw odometry): enable one of them")

  def scaled(self, n: int) -> int:
    return max(4, int(round(n * self.width)))


# ------------------------------------------------------------------------------------------
# Scan matching (one agent; no parameters but the temperature).


def _shift(padded: jax.Array, shift: np.ndarray, pad: int, size: int) -> jax.Array:
  """Bilinear value at (row + shift[0], col + shift[1]) of every cell, static shift.

  padded: [..., size + 2 pad, size + 2 pad] (zero border); returns [..., size, size].
  """
  r0, c0 = math.floor(shift[0]), math.floor(shift[1])
  fr, fc = float(shift[0]) - r0, float(shift[1]) - c0
  out = 0.0
  for dr, wr in ((0, 1.0 - fr), (1, fr)):
    for dc, wc in ((0, 1.0 - fc), (1, fc)):
      if wr * wc < 1e-6:
        continue
      r, c = pad + r0 + dr, pad + c0 + dc
      out = out + (wr * wc) * padded[..., r:r + size, c:c + size]
  return out


def _shift_costs(ref: jax.Array, cost, shifts: np.ndarray) -> jax.Array:
  """cost(shift_s(ref)) for each static shift s: ref [..., L, L, C] -> [..., S].

  `cost` maps a shifted [..., L, L, C] map to [...] (sums over the cells)."""
  size = ref.shape[-2]
  pad = int(np.ceil(np.abs(shifts).max(initial=0.0))) + 1
  widths = [(0, 0)] * (ref.ndim - 3) + [(pad, pad), (pad, pad), (0, 0)]
  padded = jnp.moveaxis(jnp.pad(ref, widths), -1, 0)   # channels first for the slices
  return jnp.stack([cost(jnp.moveaxis(_shift(padded, s, pad, size), 0, -1)) for s in shifts],
                   axis=-1)


def _gaussian_blur(x: jax.Array, sigma_cells: float) -> jax.Array:
  """Separable Gaussian blur of [..., L, L] maps (std sigma_cells, radius ceil(2.5 sigma),
  zero outside the map); sigma 0 returns x."""
  if sigma_cells <= 0:
    return x
  r = int(math.ceil(2.5 * sigma_cells))
  k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_cells) ** 2)
  k = jnp.asarray(k / k.sum(), x.dtype)
  pad = [(0, 0)] * (x.ndim - 2)
  xp = jnp.pad(x, pad + [(r, r), (0, 0)])
  x = sum(k[i] * xp[..., i:i + x.shape[-2], :] for i in range(2 * r + 1))
  xp = jnp.pad(x, pad + [(0, 0), (r, r)])
  return sum(k[i] * xp[..., i:i + x.shape[-1]] for i in range(2 * r + 1))


def _log_posterior(cost: jax.Array, log_prior: jax.Array, weight: jax.Array,
                   temperature: jax.Array) -> jax.Array:
  """log-softmax of -weight (cost - min cost) / temperature + log_prior (same shape)."""
  cost = cost - jax.lax.stop_gradient(jnp.min(cost))
  return jax.nn.log_softmax((-weight / temperature * cost + log_prior).ravel()
                            ).reshape(cost.shape)


def _with_yaw(sensor_delta: jax.Array, offset: jax.Array, dyaw: jax.Array) -> jax.Array:
  """Delta' + (R(yaw) offset, dyaw), yaw = Delta'_yaw + dyaw: [3] (offset in frame-t metres).

  Sampling the warped map u further along the frame-t axes samples the reference at
  Delta'_xy + R(yaw) (q + u): the frame t moved by R(yaw) u inside the frame t-1.
  """
  yaw = sensor_delta[2] + dyaw
  xy = sensor_delta[:2] + geometry.rotate(offset, yaw)
  return jnp.concatenate([xy, yaw[None]])


def scan_match(reference: jax.Array, local: jax.Array, sensor_delta: jax.Array,
               cfg: ScanMatchConfig, local_cfg: LocalMapConfig,
               temperature: jax.Array | float | None = None) -> tuple[jax.Array, jax.Array]:
  """Scan-matching residual of the sensor delta: the posterior mean over the volume.

  Args:
    reference: [L, L, 2] float32 reference map (obstacle, explored) in the frame at t-1:
      l_{t-1}, or the global map seen from omega_{t-1}.
    local: [L, L, 2] float32 l_t probabilities.
    sensor_delta: [3] float32 Delta'_t (forward m, left m, turn rad).
    cfg: the hypothesis grid, priors and search (class docstring, with the cost).
    local_cfg: local map geometry.
    temperature: [] SSD temperature; default cfg.temperature.

  Returns:
    residual: [3] float32 (forward m, left m, turn rad) to ADD to Delta'_t; exactly 0 when
      the volume is flat (the prior's mean on the symmetric grid).
    log_posterior: [cfg.num_features] float32 log-probabilities of the hypotheses
      (joint: [K*S], yaw-major; separable: yaw stage, shift stage, second yaw stage).
  """
  if temperature is None:
    temperature = cfg.temperature
  temperature = jnp.asarray(temperature, jnp.float32)
  yaws = jnp.asarray(cfg.yaws())
  shifts = cfg.shifts()
  cs = local_cfg.cell_size
  offsets = jnp.asarray(-shifts * cs)          # [S, 2] (forward, left) m in frame t
  prior_yaw = -0.5 * (yaws / math.radians(cfg.prior_yaw_deg)) ** 2
  prior_xy = -0.5 * jnp.sum(offsets ** 2, axis=-1) / cfg.prior_xy_m ** 2
  reference = reference.astype(jnp.float32)
  b = local[..., 0].astype(jnp.float32)
  if cfg.smooth_cells > 0:
    reference = reference.at[..., 0].set(_gaussian_blur(reference[..., 0], cfg.smooth_cells))
    b = _gaussian_blur(b, cfg.smooth_cells)
  seen = local[..., 1].astype(jnp.float32)
  sensor_delta = sensor_delta.astype(jnp.float32)
  warp = jax.vmap(warp_local_to_frame, in_axes=(None, 0, None))
  zero = jnp.zeros(2, jnp.float32)

  def yaw_warps(offset):
    deltas = jax.vmap(lambda th: _with_yaw(sensor_delta, offset, th))(yaws)
    return warp(reference, deltas, local_cfg)                  # [K, L, L, 2]

  # Cells explored in l_t and in the reference at Delta', fixed across hypotheses.
  m = warp_local_to_frame(reference[..., 1:], sensor_delta, local_cfg)[..., 0] * seen
  if cfg.score == "masked":
    cost = lambda w: jnp.sum(m * (w[..., 0] - b) ** 2, axis=(-2, -1))
  else:
    cost = lambda w: jnp.sum(m * (w[..., 0] - w[..., 1] * b) ** 2, axis=(-2, -1))
  n_obs = jnp.sum(m * b)
  weight = n_obs / (n_obs + cfg.min_obstacle_cells + 1e-6)
  first = yaw_warps(zero)

  if cfg.search == "joint":
    volume = _shift_costs(first, cost, shifts)                   # [K, S]
    logp = _log_posterior(volume, prior_yaw[:, None] + prior_xy[None, :], weight, temperature)
    p = jnp.exp(logp)
    # E[(R(yaw_k) u_s, theta_k)] - Delta' over the K x S grid.
    xy = jnp.einsum("ks,ksd->d", p, jax.vmap(
        lambda th: geometry.rotate(offsets, sensor_delta[2] + th))(yaws))
    residual = jnp.concatenate([xy, jnp.sum(p * yaws[:, None])[None]])
    return residual, logp.ravel()

  logp1 = _log_posterior(cost(first), prior_yaw, weight, temperature)
  yaw1 = jnp.sum(jnp.exp(logp1) * yaws)
  w = warp_local_to_frame(reference, _with_yaw(sensor_delta, zero, yaw1), local_cfg)
  logp2 = _log_posterior(_shift_costs(w, cost, shifts), prior_xy, weight, temperature)
  offset = jnp.exp(logp2) @ offsets
  logp3 = _log_posterior(cost(yaw_warps(offset)), prior_yaw, weight, temperature)
  yaw3 = jnp.sum(jnp.exp(logp3) * yaws)
  residual = _with_yaw(sensor_delta, offset, yaw3) - sensor_delta
  return residual, jnp.concatenate([logp1, logp2, logp3])


def scan_match_delta(reference: jax.Array, local: jax.Array, sensor_delta: jax.Array,
                     cfg: ScanMatchConfig = ScanMatchConfig(),
                     local_cfg: LocalMapConfig = LocalMapConfig()) -> jax.Array:
  """The parameter-free estimator: Delta'_t + the scan-matching residual, [3] float32.

  Same arguments as `scan_match` (one agent, the config's temperature); a `PoseFn` for
  `navigator_maps.map_step` once the configs are closed over (`explore.load_mapping`).
  """
  residual, _ = scan_match(reference, local, sensor_delta, cfg, local_cfg)
  delta = sensor_delta.astype(jnp.float32) + residual
  return delta.at[2].set(geometry.wrap_angle(delta[2]))


def scan_match_pose_fn(local_cfg: LocalMapConfig, cfg: ScanMatchConfig = ScanMatchConfig()):
  """`scan_match_delta` as a `navigator_maps.PoseFn`: (params, reference, local, delta) ->
  corrected delta [3]. It has no parameters: pass {'pose': None} as map_step's params['pose']
  (a non-None params dict is what switches the pose estimator on there)."""
  return lambda _, reference, local, delta: scan_match_delta(reference, local, delta, cfg,
                                                             local_cfg)


# ------------------------------------------------------------------------------------------
# The estimator.


class PoseEstimator(nnx.Module):
  """(l_{t-1}, l_t, Delta'_t) -> corrected Delta_t (module docstring)."""

  def __init__(self, cfg: PoseConfig, *, rngs: nnx.Rngs):
    self.cfg = cfg
    sm = cfg.scan_match
    if sm is not None:
      self.log_temperature = nnx.Param(jnp.log(jnp.float32(sm.temperature)))
    if not cfg.learn_residual:
      return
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
    extra = 3
    if sm is not None:
      extra += 3 + sm.num_features  # the scan-match residual and the log-posterior
    hidden = cfg.scaled(cfg.hidden)
    self.fc = nnx.Linear(side * side * cin + extra, hidden, dtype=dtype, rngs=rngs)
    self.out = nnx.Linear(hidden, 3, kernel_init=nnx.initializers.zeros,
                          bias_init=nnx.initializers.zeros, rngs=rngs)

  def __call__(self, prev_local: jax.Array, local: jax.Array,
               sensor_delta: jax.Array) -> jax.Array:
    """Corrected motion.

    Args:
      prev_local: [B, L, L, 2] float32 reference probabilities in the frame at t-1: l_{t-1}
        or the global map seen from omega_{t-1} (or [L, L, 2]).
      local: [B, L, L, 2] float32 l_t probabilities.
      sensor_delta: [B, 3] float32 Delta'_t (forward m, left m, turn rad).

    Returns:
      [B, 3] float32 Delta_t in the same units ([3] for unbatched inputs).
    """
    single = local.ndim == 3
    if single:
      prev_local, local, sensor_delta = prev_local[None], local[None], sensor_delta[None]
    cfg = self.cfg
    sm = cfg.scan_match
    sensor_delta = sensor_delta.astype(jnp.float32)
    # Deltas in cells / degrees keep the input features O(1).
    scale = jnp.array([cfg.local.cell_size, cfg.local.cell_size, math.radians(1.0)])
    feats = [sensor_delta / scale]
    base = sensor_delta
    if sm is not None:
      log_t = self.log_temperature[...]
      if not sm.learn_temperature:
        log_t = jax.lax.stop_gradient(log_t)
      residual, logp = jax.vmap(scan_match, in_axes=(0, 0, 0, None, None, None))(
          prev_local, local, sensor_delta, sm, cfg.local, jnp.exp(log_t))
      base = sensor_delta + residual
      # Log-probabilities clipped to [-20, 0] and scaled to [-1, 0].
      feats += [residual / scale, jnp.maximum(logp, -20.0) / 20.0]
    if not cfg.learn_residual:
      delta = base.at[:, 2].set(geometry.wrap_angle(base[:, 2]))
      return delta[0] if single else delta
    # The CNN compares the maps aligned by the best estimate so far: its residual is small.
    warped = jax.vmap(warp_local_to_frame, in_axes=(0, 0, None))(prev_local, base, cfg.local)
    x = jnp.concatenate([warped, local.astype(jnp.float32)], axis=-1)
    for conv in self.convs:
      x = conv(x)
    x = x.reshape(x.shape[0], -1)
    x = jnp.concatenate([x] + [f.astype(x.dtype) for f in feats], axis=-1)
    x = nnx.relu(self.fc(x))
    correction = self.out(x).astype(jnp.float32) * scale
    delta = base + correction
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
