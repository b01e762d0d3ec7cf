"""The agent rollout: env + mapping + policy for ONE agent, stepped T times in `lax.scan`.

Every job that drives robots uses this module: `jaxplore explore`, the mapper's training
data (`train.mapper_data`), the mapper evaluation (`eval.mapper`), the navigator's PPO
iteration and the benches. Per step t, for one agent:

    observation = Observation(sensors, odometry, estimated pose, global map, ...)  (t-1)
    action, policy_state = policy(policy_state, observation, k_policy)
    env_state = env.step(env_state, action)                   render at t (auto-reset)
    maps = map_step(maps, obs_t, odometry_t)    the agent's map: mapper + pose estimator
    oracle = map_step(oracle, obs_t, true pose) the reference map (true depth, true pose)
    reward_state, rewards = reward.step(...)    an agent-level reward, if the agent has one
    record(previous AgentState, new AgentState) -> the step's outputs

A policy is any function `(policy_state, observation, key) -> (action, policy_state)`
(`Policy`); it never sees the true pose. Where the env ended an episode (`env_state.done`, set by
`sim.wrappers.EpisodeLimit`; with `AutoReset` the new episode's first frame is already
rendered), the policy state restarts from `policy_init()` and the maps restart empty at that
frame, so nothing leaks across episodes.

The functions here are written for one agent; `batched(fn)` is the one vmap boundary
(agents along axis 0, model parameters shared). Keys: `AgentState.key` is the agent's
stream; a rollout of T steps draws `key, k = split(key)` and the T step keys
`split(k, T)`, and step t gives its policy `split(key_t)[0]`, so a run is a pure function
of the initial keys and the chunking (a T-step call == the same T steps in one scan).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.mapping import navigator_maps
from jaxplore.mapping.navigator_maps import MapFn, MapState, NavMapConfig, PoseFn
from jaxplore.sim import wrappers


@struct.dataclass
class Observation:
  """What a policy may see at step t (one agent): no true pose, no scene.

  Attributes:
    sensors: the env's observation dict: rgb [H, W, 3] uint8, depth [H, W] float32 m
      (0 = no return), category / instance [H, W] int32.
    odometry: [3] float32 noisy pose-sensor reading (x m, y m, yaw rad; sensor frame).
    pose: [3] float32 the agent's estimated pose in its map frame, or None without maps.
    global_map: [M, M, 2] stored global map (obstacle, explored), or None without maps.
    collided: [] bool the last action was blocked.
    step: [] int32 steps since the episode started.
  """
  sensors: dict
  odometry: jax.Array
  pose: jax.Array | None
  global_map: jax.Array | None
  collided: jax.Array
  step: jax.Array


Policy = Callable[[Any, Observation, jax.Array], tuple[jax.Array, Any]]


@struct.dataclass
class AgentState:
  """One agent's whole state between steps (add a leading [B] axis under `batched`).

  Attributes:
    env: the env's `sim.env.State` (with whatever wrappers add).
    maps: the agent's `MapState` (estimated pose), or None when it does not map.
    oracle: the reference `MapState` (true depth at the true pose, for the area seen), or
      None.
    policy: the policy's state (any pytree).
    key: the agent's PRNG stream (module docstring).
    reward_state: the agent-level reward's memory (`AgentReward`), or None.
    rewards: dict of [] float32 reward terms of the last step (`AgentReward.step`), or None.
  """
  env: Any
  maps: MapState | None
  oracle: MapState | None
  policy: Any
  key: jax.Array
  reward_state: Any = None
  rewards: Any = None


@dataclasses.dataclass(frozen=True)
class AgentReward:
  """An agent-level reward: what the env's own reward cannot see (the agent's map, its
  policy's goals), computed after each step from the states before and after it.

  Attributes:
    init: (key, first AgentState) -> reward state at an episode's first frame.
    step: (reward state, AgentState before, AgentState after) -> (reward state, terms
      dict of [] float32).
    reset: (reward state, first AgentState of a new episode) -> reward state; a step that
      ends an episode (done) gives all-zero terms, since no action led to the new frame.
  """
  init: Callable[[jax.Array, AgentState], Any]
  step: Callable[[Any, AgentState, AgentState], tuple[Any, dict]]
  reset: Callable[[Any, AgentState], Any]


@dataclasses.dataclass(frozen=True)
class Mapping:
  """The agent's mapping pipeline (static): geometry and the two models' apply functions.

  map_fn / pose_fn None: the geometric projection / raw odometry (`navigator_maps`).
  """
  cfg: NavMapConfig
  map_fn: MapFn | None = None
  pose_fn: PoseFn | None = None

  def oracle(self) -> "Mapping":
    """The reference pipeline of the same geometry: projection of the true depth."""
    return Mapping(NavMapConfig(camera=self.cfg.camera, local=self.cfg.local,
                                global_=self.cfg.global_))


@dataclasses.dataclass(frozen=True)
class Agent:
  """An env, a policy and (optionally) mapping: everything static about one agent.

  Attributes:
    env: an env for ONE robot (`sim.env.LocoBotEnv` or wrappers of it; anything with
      `reset(key, scene)` and `step(state, action)` returning states that have `obs`,
      `odometry`, `pose`, `collided`, `step` and `done`).
    policy: the `Policy` function.
    policy_init: () -> a fresh policy state (used at reset and at every episode start).
    mapping: the agent's mapping pipeline, or None (no map: `AgentState.maps` is None).
    oracle: also build the reference map (needs `mapping` for its geometry).
    reward: an `AgentReward`, or None (`AgentState.rewards` is None).
  """
  env: Any
  policy: Policy
  policy_init: Callable[[], Any]
  mapping: Mapping | None = None
  oracle: bool = False
  reward: AgentReward | None = None

  @property
  def resets(self) -> bool:
    """Whether the env ends episodes (an `EpisodeLimit` in its wrappers): only then does a
    step restart the policy and the maps where `done` (a select that costs a map copy)."""
    env = self.env
    while env is not None:
      if isinstance(env, wrappers.EpisodeLimit):
        return True
      env = getattr(env, "env", None) if isinstance(env, wrappers.Wrapper) else None
    return False

  def __post_init__(self):
    if self.oracle and self.mapping is None:
      raise ValueError("Agent(oracle=True) needs a mapping: the oracle map takes its geometry")


def _first_map(mapping: Mapping, env_state, pose: jax.Array, params) -> MapState:
  """An empty map at omega_0 holding the frame of `env_state` (an episode's first)."""
  return navigator_maps.map_step(navigator_maps.init_map_state(pose, mapping.cfg),
                                 env_state.obs, pose, params, cfg=mapping.cfg,
                                 map_fn=mapping.map_fn, pose_fn=mapping.pose_fn)


def _map_step(mapping: Mapping, maps: MapState, env_state, pose: jax.Array, params,
              restart: jax.Array | None) -> MapState:
  """Registers the frame of `env_state` seen from `pose`; restarts the map where `restart`
  (None: the env never ends episodes, nothing to restart)."""
  if restart is not None:
    fresh = navigator_maps.init_map_state(pose, mapping.cfg)
    maps = jax.tree.map(lambda new, old: jnp.where(restart, new, old), fresh, maps)
  return navigator_maps.map_step(maps, env_state.obs, pose, params, cfg=mapping.cfg,
                                 map_fn=mapping.map_fn, pose_fn=mapping.pose_fn)


def observation(state: AgentState) -> Observation:
  """The policy's view of `state` (Observation's docstring)."""
  e = state.env
  return Observation(sensors=e.obs, odometry=e.odometry,
                     pose=None if state.maps is None else state.maps.pose,
                     global_map=None if state.maps is None else state.maps.global_map,
                     collided=e.collided, step=e.step)


def reset(agent: Agent, env_key: jax.Array, key: jax.Array, scene, params: Any = None
          ) -> AgentState:
  """A new episode for one agent: the env reset, maps holding the first frame.

  Args:
    agent: the static agent.
    env_key: the env's reset key (start pose, noise stream).
    key: the agent's stream (policy keys; module docstring).
    scene: one apartment (`scenes.types.Scene`, jnp arrays).
    params: mapping parameters {'mapper', 'pose'} (None for the geometric pipeline).
  """
  env_state = agent.env.reset(env_key, scene)
  maps = oracle = None
  if agent.mapping is not None:
    maps = _first_map(agent.mapping, env_state, env_state.odometry, params)
  if agent.oracle:
    oracle = _first_map(agent.mapping.oracle(), env_state, env_state.pose, None)
  state = AgentState(env=env_state, maps=maps, oracle=oracle, policy=agent.policy_init(),
                     key=key)
  if agent.reward is not None:
    reward_state = agent.reward.init(jax.random.fold_in(env_key, 1), state)
    terms = jax.eval_shape(lambda s: agent.reward.step(reward_state, s, s)[1], state)
    state = state.replace(reward_state=reward_state,
                          rewards=jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), terms))
  return state


def step(agent: Agent, state: AgentState, params: Any, key: jax.Array) -> AgentState:
  """One step of one agent (module docstring); `key` is this step's key."""
  k_policy, _ = jax.random.split(key)
  action, policy_state = agent.policy(state.policy, observation(state), k_policy)
  env_state = agent.env.step(state.env, action)
  done = env_state.done if agent.resets else None
  if done is not None:
    policy_state = jax.tree.map(lambda new, old: jnp.where(done, new, old),
                                agent.policy_init(), policy_state)
  maps, oracle = state.maps, state.oracle
  if agent.mapping is not None:
    maps = _map_step(agent.mapping, maps, env_state, env_state.odometry, params, done)
  if agent.oracle:
    oracle = _map_step(agent.mapping.oracle(), oracle, env_state, env_state.pose, None, done)
  new = AgentState(env=env_state, maps=maps, oracle=oracle, policy=policy_state,
                   key=state.key, reward_state=state.reward_state, rewards=state.rewards)
  if agent.reward is not None:
    reward_state, terms = agent.reward.step(state.reward_state, state, new)
    if done is not None:
      fresh = agent.reward.reset(reward_state, new)
      reward_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, reward_state)
      terms = jax.tree.map(lambda x: jnp.where(done, jnp.zeros_like(x), x), terms)
    new = new.replace(reward_state=reward_state, rewards=terms)
  return new


Record = Callable[[AgentState, AgentState], Any]


def rollout(agent: Agent, state: AgentState, params: Any, steps: int,
            record: Record | None = None) -> tuple[AgentState, Any]:
  """`steps` steps of one agent in one `lax.scan`.

  Args:
    agent, state, params: as in `step`.
    steps: T (static).
    record: (state before, state after) -> per-step outputs (any pytree); None records
      nothing.

  Returns:
    (state after T steps, outputs with a leading [T] axis, or None).
  """
  key, k = jax.random.split(state.key)

  def body(s, k_t):
    new = step(agent, s, params, k_t)
    return new, (None if record is None else record(s, new))

  state, outs = jax.lax.scan(body, state, jax.random.split(k, steps))
  return state.replace(key=key), outs


def batched(fn: Callable, shared: tuple[int, ...] = ()) -> Callable:
  """vmap of a per-agent function of this module over agents (the one vmap boundary).

  Args:
    fn: a function of (AgentState | keys | scenes, ..., params, ...), e.g.
      `functools.partial(rollout, agent, steps=T, record=rec)`.
    shared: positions of the arguments shared by all agents (model parameters).
  """
  def mapped(*args):
    axes = tuple(None if i in shared else 0 for i in range(len(args)))
    return jax.vmap(fn, in_axes=axes)(*args)
  return mapped
