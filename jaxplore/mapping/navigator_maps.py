"""The navigator's per-step mapping pipeline, for ONE agent: local map -> pose -> global map.

Per step t (the paper's Navigator; conventions of `projection`, `registration`, `pose`):
  1. local map l_t [L, L, 2] float32 probabilities: the neural mapper's sigmoid output when
     weights are given (`map_fn(params['mapper'], rgb, depth)`), else the geometric
     projection of the depth (`projection.project_depth`, no parameters);
  2. sensor delta Delta'_t = geometry.relative(omega'_{t-1}, omega'_t) from two odometry
     readings (any fixed frame: the world frame of `sim.env.State.odometry` is fine, since a
     relative pose does not depend on the frame); the pose estimator corrects it when weights
     are given (`pose_fn(params['pose'], reference, l_t, Delta'_t)`), else Delta_t = Delta'_t.
     The reference, in the frame at t-1, is `pose_reference`:
       "previous": l_{t-1} itself (the paper): frame-to-frame matching, whose errors chain;
       "global":   the global map seen from omega_{t-1} (`registration.global_to_local`),
                   i.e. l_{t-1} fused with every earlier view: scan-to-map matching, which
                   re-localises against what was mapped, while frame-to-frame matching
                   of binary 5 cm maps has per-step biases of a few hundredths of a cell /
                   degree that add up over an episode (benchmarks/README.md, "Pose
                   estimation: what the design rests on").
     What the pose estimator sees (l_t in the call above) is `pose_input`:
       "local":      l_t, against l_{t-1} or the global map of l's (the paper);
       "projection": the geometric projection p_t of the depth, whatever l_t is, against
                     p_{t-1} ("previous") or a second global map, of p's (`MapState.pose_map`,
                     same storage; "global"), into which p_t is registered at omega_t every
                     step while l_t goes into the global map. Why: the scan matcher
                     (`pose.scan_match_delta`) needs sharp maps: it works well on the
                     projection and poorly on the neural mapper's soft, anticipated maps
                     (benchmarks/README.md, "Pose estimation"). The neural map then only
                     fills the global map. The pose map costs one more
                     global map per agent (`registration.global_map_bytes`); with "local" it
                     is None (no memory);
  3. Eq. 1: omega_t = compose(omega_{t-1}, Delta_t), omega_0 = (0, 0, 0), the map centre;
  4. l_t is registered into the global map [M, M, 2] (uint8 by default) at omega_t (and, with
     pose_input="projection", p_t into the pose map at the same omega_t).
The first call after `init_map_state` (step 0) registers l_0 (and p_0) at omega_0 without
moving: there is no previous local map to compare with, so the pose estimator is not
consulted.

Pure and jittable; `jax.vmap(functools.partial(map_step, cfg=..., map_fn=..., pose_fn=...),
in_axes=(0, 0, 0, None))` batches it (parameters shared). The configs and the two model
functions are static (close over them); only arrays cross jit / vmap / scan.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore import geometry
from jaxplore.mapping.projection import CameraConfig, LocalMapConfig, project_depth
from jaxplore.mapping.registration import (GlobalMapConfig, global_to_local, init_global_map,
                                           register_local_map)

# map_fn(mapper_params, rgb [H,W,3] uint8, depth [H,W] m) -> [L, L, 2] probabilities;
# pose_fn(pose_params, reference, local, sensor_delta [3]) -> corrected delta [3], reference
# and local [L, L, 2] maps of the kind `NavMapConfig.pose_input` says
# (`mapping.train.make_apply`, `train.checkpoint.load_mapping_models`).
MapFn = Callable[[Any, jax.Array, jax.Array], jax.Array]
PoseFn = Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array]
PoseReference = Literal["previous", "global"]
PoseInput = Literal["local", "projection"]


@dataclasses.dataclass(frozen=True)
class NavMapConfig:
  """Geometry of the pipeline (camera, local and global map, same cell size), the pose
  estimator's reference map and its input (module docstring, step 2)."""
  camera: CameraConfig = CameraConfig()
  local: LocalMapConfig = LocalMapConfig()
  global_: GlobalMapConfig = GlobalMapConfig()
  pose_reference: PoseReference = "global"
  pose_input: PoseInput = "local"

  def __post_init__(self):
    if self.pose_reference not in ("previous", "global"):
      raise ValueError(f"NavMapConfig.pose_reference must be 'previous' or 'global'; got "
                       f"{self.pose_reference!r}")
    if self.pose_input not in ("local", "projection"):
      raise ValueError(f"NavMapConfig.pose_input must be 'local' or 'projection'; got "
                       f"{self.pose_input!r}")
    if abs(self.local.cell_size - self.global_.cell_size) > 1e-9:
      raise ValueError(f"local cell_size {self.local.cell_size} m != global cell_size "
                       f"{self.global_.cell_size} m: registration needs equal cells")


@struct.dataclass
class MapState:
  """One agent's mapping memory (add a leading [B] axis under vmap).

  Attributes:
    global_map: [M, M, 2] stored global map (obstacle, explored), dtype of the storage.
    pose: [3] float32 estimated pose omega_t in the global-map frame (x m, y m, yaw rad).
    prev_local: [L, L, 2] float32 the pose estimator's input at t-1, its "previous"
      reference: l_{t-1} with pose_input="local", the depth projection p_{t-1} with
      "projection" (so it is always a map of the same kind as the one it is matched with);
      zeros before the first step.
    prev_odometry: [3] float32 the odometry reading omega'_{t-1} (the sensor's own frame).
    step: [] int32 number of map_step calls so far.
    pose_map: [M, M, 2] stored global map of the depth projections (same storage as
      global_map), the pose estimator's "global" reference with pose_input="projection";
      None (no leaf, no memory) with "local".
  """
  global_map: jax.Array
  pose: jax.Array
  prev_local: jax.Array
  prev_odometry: jax.Array
  step: jax.Array
  pose_map: jax.Array | None = None


def init_map_state(odometry: jax.Array, cfg: NavMapConfig = NavMapConfig()) -> MapState:
  """An empty map at omega_0 = (0, 0, 0); `odometry` [3] is the reading at t = 0.

  The pose map is allocated only with cfg.pose_input == "projection".
  """
  L = cfg.local.size
  pose_map = init_global_map(cfg.global_) if cfg.pose_input == "projection" else None
  return MapState(global_map=init_global_map(cfg.global_),
                  pose=jnp.zeros(3, jnp.float32),
                  prev_local=jnp.zeros((L, L, 2), jnp.float32),
                  prev_odometry=jnp.asarray(odometry, jnp.float32),
                  step=jnp.int32(0), pose_map=pose_map)


def local_map(obs: dict, params: Any = None, *, cfg: NavMapConfig = NavMapConfig(),
              map_fn: MapFn | None = None) -> jax.Array:
  """l_t [L, L, 2] float32: the mapper's probabilities, or the depth projection without one."""
  if map_fn is not None and params is not None:
    return map_fn(params["mapper"], obs["rgb"], obs["depth"]).astype(jnp.float32)
  return project_depth(obs["depth"], cfg.camera, cfg.local)


def map_step(state: MapState, obs: dict, odometry: jax.Array, params: Any = None, *,
             cfg: NavMapConfig = NavMapConfig(), map_fn: MapFn | None = None,
             pose_fn: PoseFn | None = None) -> MapState:
  """One mapping step (module docstring).

  Args:
    state: the mapping memory after step t-1 (or `init_map_state`).
    obs: {'rgb': [H, W, 3] uint8, 'depth': [H, W] float32 z-depth m (0 = no return), ...}
      the observation at t (extra keys ignored).
    odometry: [3] float32 pose-sensor reading omega'_t (x m, y m, yaw rad).
    params: None (geometric mapper, raw odometry) or {'mapper': ..., 'pose': ...}; a part
      is used only if its function (map_fn / pose_fn) is given too.
    cfg: geometry; map_fn, pose_fn: the models' pure apply functions (static).

  Returns:
    The state after step t: global map with l_t registered at omega_t (pose map with p_t,
    with cfg.pose_input == "projection").
  """
  odometry = jnp.asarray(odometry, jnp.float32)
  local = local_map(obs, params, cfg=cfg, map_fn=map_fn)
  if cfg.pose_input == "projection":
    if state.pose_map is None:
      raise ValueError("NavMapConfig.pose_input='projection' needs MapState.pose_map: build "
                       "the state with init_map_state(odometry, cfg) of the same cfg")
    neural = map_fn is not None and params is not None
    # Without a mapper l_t already is the projection.
    pose_local = project_depth(obs["depth"], cfg.camera, cfg.local) if neural else local
    reference_map = state.pose_map
  else:
    pose_local, reference_map = local, state.global_map
  sensor_delta = geometry.relative(state.prev_odometry, odometry)
  if pose_fn is not None and params is not None:
    if cfg.pose_reference == "global":
      reference = global_to_local(reference_map, state.pose, cfg.local, cfg.global_)
    else:
      reference = state.prev_local
    delta = pose_fn(params["pose"], reference, pose_local, sensor_delta)
  else:
    delta = sensor_delta
  # Step 0 registers l_0 at omega_0: no previous map, no motion.
  delta = jnp.where(state.step > 0, delta, 0.0).astype(jnp.float32)
  pose = geometry.compose(state.pose, delta)
  global_map = register_local_map(state.global_map, local, pose, cfg.local, cfg.global_)
  if cfg.pose_input == "projection":
    pose_map = register_local_map(state.pose_map, pose_local, pose, cfg.local, cfg.global_)
  else:
    pose_map = None
  return MapState(global_map=global_map, pose=pose, prev_local=pose_local,
                  prev_odometry=odometry, step=state.step + 1, pose_map=pose_map)
