"""On-the-fly mapper / pose-estimator training data from rollouts of the scripted explorer.

B robots, one per apartment (B different apartments of one split), explore with the
depth-only scripted policy (`nav.scripted`), with actuation and pose-sensor noise on. One
call of the jitted rollout runs T steps (`lax.scan`, the env batched by `sim.wrappers`) and
returns, per step and robot, the sample `mapping.train` expects:

  rgb [H, W, 3] uint8, depth [H, W] float32 m      the observation at t
  gt_local [L, L, 2], gt_mask [L, L] float32        `registration.crop_gt_local_map` of the
                                                    true occupancy at the TRUE pose at t
  prev_local [L, L, 2] float32                      l_{t-1}: the geometric projection of the
                                                    depth at t-1 ("projection"), or the
                                                    mapper's output at t-1 ("mapper")
  sensor_delta [3] float32                          geometry.relative(odometry_{t-1},
                                                    odometry_t): forward m, left m, turn rad
  true_delta [3] float32                            geometry.relative(pose_{t-1}, pose_t)
  pose_valid [] float32                             0 on an episode's first frame (no t-1)

Episodes continue across calls (the carry holds the env state) and restart by auto-reset
after `episode_length` steps: the frame an auto-reset returns is a fresh episode's first
frame, so its deltas are meaningless and pose_valid = 0 there. `flatten_and_shuffle` turns
the [T, B] samples into one [T*B] training batch, permuted on device.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore import geometry
from jaxplore.mapping.projection import LocalMapConfig, project_depth
from jaxplore.mapping.registration import crop_gt_local_map
from jaxplore.nav import scripted
from jaxplore.scenes import generate
from jaxplore.sim import wrappers
from jaxplore.sim.env import EnvConfig, LocoBotEnv


@dataclasses.dataclass(frozen=True)
class DataConfig:
  """Which apartments, how many robots, how long the rollouts and episodes are."""
  family: str = "small"
  split: str = "train"
  first_scene: int = 0        # apartments first_scene .. first_scene + num_envs - 1
  num_envs: int = 4           # B
  rollout_steps: int = 8      # T per call
  episode_length: int = 500   # steps before auto-reset (new start pose, same apartment)
  prev_local: Literal["projection", "mapper"] = "projection"

  def __post_init__(self):
    if self.num_envs < 1 or self.rollout_steps < 1 or self.episode_length < 1:
      raise ValueError("DataConfig.num_envs, rollout_steps and episode_length must be >= 1; "
                       f"got {self.num_envs}, {self.rollout_steps}, {self.episode_length}")
    if self.prev_local not in ("projection", "mapper"):
      raise ValueError(f"DataConfig.prev_local must be 'projection' or 'mapper'; got "
                       f"{self.prev_local!r}")
    n = generate.num_scenes(self.family, self.split)
    if self.first_scene < 0 or self.first_scene + self.num_envs > n:
      raise ValueError(f"apartments {self.first_scene}..{self.first_scene + self.num_envs - 1} "
                       f"do not exist: {self.family}/{self.split} has {n}; lower num_envs or "
                       "first_scene")


@struct.dataclass
class Carry:
  """Rollout state kept between calls (leading [B] on every field)."""
  env: wrappers.EpisodeState
  policy: scripted.ScriptedState
  prev_local: jax.Array      # [B, L, L, 2] float32 l_t of the current frame
  prev_odometry: jax.Array   # [B, 3] float32
  prev_pose: jax.Array       # [B, 3] float32 true pose


MapFn = Callable[[Any, jax.Array, jax.Array], jax.Array]


class MapperData:
  """Batched scripted-explorer rollouts on B apartments -> mapper training samples.

      data = MapperData(DataConfig(num_envs=4), local_cfg)
      carry = data.reset(key)
      carry, samples = data.rollout(carry, key, mapper_params)   # samples [T, B, ...]
      batch = flatten_and_shuffle(samples, key)                   # [T*B, ...]

  `map_fn(params, rgb, depth) -> probs` (`mapping.train.make_apply`) is needed only with
  prev_local = "mapper"; with "projection" the data do not depend on the model.
  """

  def __init__(self, cfg: DataConfig, local: LocalMapConfig,
               env_config: EnvConfig = EnvConfig(), map_fn: MapFn | None = None):
    if cfg.prev_local == "mapper" and map_fn is None:
      raise ValueError("DataConfig.prev_local='mapper' needs map_fn (mapping.train.make_apply)")
    self.cfg, self.local, self.env_config = cfg, local, env_config
    self.env = wrappers.AutoReset(wrappers.EpisodeLimit(
        wrappers.Batched(LocoBotEnv(env_config)), cfg.episode_length))
    indices = range(cfg.first_scene, cfg.first_scene + cfg.num_envs)
    self.scenes = jax.tree.map(jnp.asarray, generate.generate_batch(cfg.family, cfg.split,
                                                                    indices))
    self._map_fn = map_fn
    self.reset = jax.jit(self._reset)
    self.rollout = jax.jit(self._rollout, donate_argnums=0)

  def _local(self, params, rgb, depth):
    """l_t for a batch [B, ...] of frames."""
    if self.cfg.prev_local == "mapper":
      return self._map_fn(params, rgb, depth)
    cam = self.env_config.camera
    return jax.vmap(project_depth, in_axes=(0, None, None))(depth, cam, self.local)

  def _reset(self, key: jax.Array, params: Any = None) -> Carry:
    b = self.cfg.num_envs
    s = self.env.reset(jax.random.split(key, b), self.scenes)
    e = s.env_state
    policy = jax.vmap(lambda _: scripted.init())(jnp.arange(b))
    return Carry(env=s, policy=policy, prev_local=self._local(params, e.obs["rgb"],
                                                               e.obs["depth"]),
                 prev_odometry=e.odometry, prev_pose=e.pose)

  def _rollout(self, carry: Carry, key: jax.Array, params: Any = None
               ) -> tuple[Carry, dict[str, jax.Array]]:
    """T steps of B robots. Returns (carry, samples with leading [T, B])."""
    camera = self.env_config.camera
    b = self.cfg.num_envs
    act = jax.vmap(lambda ps, d, k: scripted.act(ps, d, k, camera))

    def body(c: Carry, k):
      e = c.env.env_state
      action, policy = act(c.policy, e.obs["depth"], jax.random.split(k, b))
      s = self.env.step(c.env, action)
      e = s.env_state
      rgb, depth = e.obs["rgb"], e.obs["depth"]
      gt_local, gt_mask = jax.vmap(crop_gt_local_map, in_axes=(0, 0, None))(
          e.scene.occupancy, e.pose, self.local)
      # An auto-reset frame starts a new episode: the policy restarts and no delta exists.
      fresh = jax.vmap(lambda _: scripted.init())(jnp.arange(b))
      policy = jax.tree.map(
          lambda new, old: jnp.where(s.done.reshape((b,) + (1,) * (old.ndim - 1)), new, old),
          fresh, policy)
      sample = dict(rgb=rgb, depth=depth, gt_local=gt_local, gt_mask=gt_mask,
                    prev_local=c.prev_local,
                    sensor_delta=geometry.relative(c.prev_odometry, e.odometry),
                    true_delta=geometry.relative(c.prev_pose, e.pose),
                    pose_valid=(~s.done).astype(jnp.float32))
      local = self._local(params, rgb, depth)
      return Carry(env=s, policy=policy, prev_local=local, prev_odometry=e.odometry,
                   prev_pose=e.pose), sample

    return jax.lax.scan(body, carry, jax.random.split(key, self.cfg.rollout_steps))


def flatten_and_shuffle(samples: dict[str, jax.Array], key: jax.Array | None
                        ) -> dict[str, jax.Array]:
  """[T, B, ...] samples -> [T*B, ...], permuted by `key` (None keeps the order). Jittable."""
  flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), samples)
  if key is None:
    return flat
  n = jax.tree.leaves(flat)[0].shape[0]
  perm = jax.random.permutation(key, n)
  return jax.tree.map(lambda x: x[perm], flat)
