"""On-the-fly mapper / pose-estimator training data from rollouts of the scripted explorer.

B robots, one per apartment (B different apartments of one split), explore with the
depth-only scripted policy (`nav.scripted`), with actuation and pose-sensor noise on, through
the agent rollout (`nav.rollout`; the env auto-resets after `episode_length` steps). One call
of the jitted rollout runs T steps and returns, per step and robot, the sample
`mapping.train` expects:

  rgb [H, W, 3] uint8, depth [H, W] float32 m      the observation at t
  gt_local [L, L, 2], gt_mask [L, L] float32        the anticipation target and where it is
                                                    defined (`registration.anticipation_
                                                    target`: true occupancy at the TRUE pose
                                                    inside the FOV wedge + the dilated depth
                                                    projection)
  prev_local [L, L, 2] float32                      l_{t-1}: the geometric projection of the
                                                    depth at t-1 ("projection"), or the
                                                    mapper's output at t-1 ("mapper")
  sensor_delta [3] float32                          geometry.relative(odometry_{t-1},
                                                    odometry_t): forward m, left m, turn rad
  true_delta [3] float32                            geometry.relative(pose_{t-1}, pose_t)
  pose_valid [] float32                             0 on an episode's first frame (no t-1)

l_{t-1} is the agent's own `MapState.prev_local` (its mapping pipeline runs with the mapper,
or with the projection, and raw odometry). Episodes continue across calls (the carry holds
the agents' states) and restart by auto-reset: the frame an auto-reset returns is a fresh
episode's first frame, so its deltas are meaningless and pose_valid = 0 there.
`flatten_and_shuffle` turns the [T, B] samples into one [T*B] training batch, permuted on
device.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal

import jax
import jax.numpy as jnp

from jaxplore import geometry, parallel
from jaxplore.mapping.navigator_maps import MapFn, NavMapConfig
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.mapping.registration import anticipation_target
from jaxplore.nav import rollout, scripted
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


class MapperData:
  """Batched scripted-explorer rollouts on B apartments -> mapper training samples.

      data = MapperData(DataConfig(num_envs=4), local_cfg)
      carry = data.reset(key)                                     # [B] AgentStates
      carry, samples = data.rollout(carry, key, mapper_params)   # samples [T, B, ...]
      batch = flatten_and_shuffle(samples, key)                   # [T*B, ...]

  `map_fn(params, rgb, depth) -> probs` (`mapping.train.make_apply`, one frame) is needed
  only with prev_local = "mapper"; with "projection" the data do not depend on the model.
  The carry is a pytree (checkpoint it to resume the same episodes).

  mesh: a 'data' mesh (`jaxplore.parallel`): the B robots (carry [B], samples [T, B]) are
  sharded over its devices, B a multiple of their count; each process generates the
  apartments of its own robots (`parallel.process_range`). None: the default device.
  """

  def __init__(self, cfg: DataConfig, local: LocalMapConfig,
               env_config: EnvConfig = EnvConfig(), map_fn: MapFn | None = None,
               mesh=None):
    if cfg.prev_local == "mapper" and map_fn is None:
      raise ValueError("DataConfig.prev_local='mapper' needs map_fn (mapping.train.make_apply)")
    self.cfg, self.local, self.env_config = cfg, local, env_config
    env = wrappers.AutoReset(wrappers.EpisodeLimit(LocoBotEnv(env_config), cfg.episode_length))
    mapping = rollout.Mapping(NavMapConfig(camera=env_config.camera, local=local),
                              map_fn=map_fn if cfg.prev_local == "mapper" else None)
    self.agent = rollout.Agent(env=env, policy=scripted.make_policy(env_config.camera),
                               policy_init=scripted.init, mapping=mapping)
    indices = range(cfg.first_scene, cfg.first_scene + cfg.num_envs)
    self.mesh = mesh
    if mesh is None:
      self.scenes = jax.tree.map(jnp.asarray, generate.generate_batch(cfg.family, cfg.split,
                                                                      indices))
    else:
      mine = [indices[i] for i in parallel.process_range(cfg.num_envs)]
      self.scenes = parallel.host_local_batch(
          generate.generate_batch(cfg.family, cfg.split, mine), mesh, cfg.num_envs,
          "DataConfig.num_envs")
    self.reset = jax.jit(self._reset)
    self.rollout = jax.jit(self._rollout, donate_argnums=0)

  def _params(self, mapper_params):
    return None if self.cfg.prev_local == "projection" else {"mapper": mapper_params}

  def _reset(self, key: jax.Array, mapper_params: Any = None) -> rollout.AgentState:
    b = self.cfg.num_envs
    k_env, k_agent = jax.random.split(key)
    reset = rollout.batched(functools.partial(rollout.reset, self.agent), shared=(3,))
    shard = functools.partial(parallel.constrain, mesh=self.mesh)
    return shard(reset(shard(jax.random.split(k_env, b)), shard(jax.random.split(k_agent, b)),
                       self.scenes, self._params(mapper_params)))

  def _sample(self, prev: rollout.AgentState, new: rollout.AgentState) -> dict:
    """The training sample of one robot's step (module docstring)."""
    e = new.env
    camera = self.env_config.camera
    gt_local, gt_mask = anticipation_target(e.scene.occupancy, e.pose, e.obs["depth"],
                                            camera, self.local)
    return dict(rgb=e.obs["rgb"], depth=e.obs["depth"], gt_local=gt_local, gt_mask=gt_mask,
                prev_local=prev.maps.prev_local,
                sensor_delta=geometry.relative(prev.env.odometry, e.odometry),
                true_delta=geometry.relative(prev.env.pose, e.pose),
                pose_valid=(~e.done).astype(jnp.float32))

  def _rollout(self, carry: rollout.AgentState, key: jax.Array, mapper_params: Any = None
               ) -> tuple[rollout.AgentState, dict[str, jax.Array]]:
    """T steps of B robots; `key` seeds this call's policy randomness. -> samples [T, B]."""
    shard = functools.partial(parallel.constrain, mesh=self.mesh)
    carry = shard(carry.replace(key=jax.random.split(key, self.cfg.num_envs)))
    run = rollout.batched(functools.partial(rollout.rollout, self.agent,
                                            steps=self.cfg.rollout_steps,
                                            record=self._sample), shared=(1,))
    carry, samples = run(carry, self._params(mapper_params))
    return shard(carry), shard(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), samples), axis=1)


def flatten_and_shuffle(samples: dict[str, jax.Array], key: jax.Array | None
                        ) -> dict[str, jax.Array]:
  """[T, B, ...] samples -> [T*B, ...], permuted by `key` (None keeps the order). Jittable.

  Row i of the result is sample perm[i] of the time-major flattening (t * B + b); it is
  gathered from [T, B] directly, which leaves a batch sharded over B where it is until
  the gather (a reshape first would move it between devices).
  """
  if key is None:
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), samples)
  t, b = jax.tree.leaves(samples)[0].shape[:2]
  perm = jax.random.permutation(key, t * b)
  return jax.tree.map(lambda x: x[perm // b, perm % b], samples)
