"""A scripted, collision-avoiding explorer that reads only the depth image.

The baseline that drives the first `jaxplore explore` and generates mapper training data. It
walks forward while the corridor in front (the columns the robot's body sweeps, the rows
between the floor and the camera height) is clear beyond `clearance` metres; otherwise it turns,
towards the side whose depth is larger, and keeps turning that way for a few steps so it does
not dither in corners; now and then it takes a random turn burst so it leaves long corridors.
Pure JAX, for one robot: `act(policy_state, depth, key) -> (action, policy_state)`;
`make_policy(camera)` wraps it as a `nav.rollout.Policy` (it reads the observation's depth
only). `uniform_random` is the simplest policy of all (benchmarks, baselines).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import FORWARD, TURN_LEFT, TURN_RIGHT


@dataclasses.dataclass(frozen=True)
class ScriptedConfig:
  clearance: float = 0.55        # m of free depth needed ahead to step forward
  robot_radius: float = 0.18     # m; sets the swept corridor's width
  turn_persistence: int = 6      # steps to keep turning the same way once blocked
  random_turn_prob: float = 0.03  # per step, chance of a random turn burst


@struct.dataclass
class ScriptedState:
  turn_left: jax.Array    # [] bool: the current turn direction
  turn_steps: jax.Array   # [] int32: turn steps still to take


def init() -> ScriptedState:
  return ScriptedState(turn_left=jnp.bool_(True), turn_steps=jnp.int32(0))


def free_ahead(depth: jax.Array, camera: CameraConfig, radius: float) -> jax.Array:
  """[] float32: nearest obstacle depth (m) in the corridor the body sweeps going forward.

  A pixel is in the corridor if its lateral offset |x_n * d| < radius + 5 cm and its point is
  above the floor (height > 5 cm) and below the camera; depth 0 (no return) counts as far.
  """
  x_n, y_n = camera.normalised_coords()
  lateral = jnp.abs(jnp.asarray(x_n)[None, :] * depth)
  height = camera.height - jnp.asarray(y_n)[:, None] * depth
  in_corridor = (lateral < radius + 0.05) & (height > 0.05) & (height < camera.height + 0.2)
  return jnp.min(jnp.where(in_corridor & (depth > 0), depth, jnp.inf))


def act(state: ScriptedState, depth: jax.Array, key: jax.Array,
        camera: CameraConfig = CameraConfig(), config: ScriptedConfig = ScriptedConfig()):
  """One decision. depth: [H, W] float32 metres. Returns (action [] int32, new state)."""
  k_burst, k_len = jax.random.split(key)
  ahead = free_ahead(depth, camera, config.robot_radius)
  blocked = ahead < config.clearance
  half = depth.shape[1] // 2
  far = jnp.where(depth > 0, depth, 10.0)
  left_is_open = jnp.mean(far[:, :half]) > jnp.mean(far[:, half:])
  burst = jax.random.bernoulli(k_burst, config.random_turn_prob)
  start_turn = (state.turn_steps == 0) & (blocked | burst)
  turn_left = jnp.where(start_turn, left_is_open, state.turn_left)
  length = jnp.where(blocked, config.turn_persistence,
                     jax.random.randint(k_len, (), 3, 10))
  turn_steps = jnp.where(start_turn, length, state.turn_steps)
  turning = turn_steps > 0
  # Keep turning while blocked even after the burst ran out.
  action = jnp.where(turning | blocked, jnp.where(turn_left, TURN_LEFT, TURN_RIGHT), FORWARD)
  new = ScriptedState(turn_left=turn_left, turn_steps=jnp.maximum(turn_steps - 1, 0))
  return action.astype(jnp.int32), new


def make_policy(camera: CameraConfig = CameraConfig(),
                config: ScriptedConfig = ScriptedConfig()):
  """The scripted explorer as a rollout policy: (state, observation, key) -> (action, state)."""
  def policy(state: ScriptedState, observation, key: jax.Array):
    return act(state, observation.sensors["depth"], key, camera, config)
  return policy


def uniform_random(state, observation, key: jax.Array):
  """A uniformly random action of {forward, left, right}; the state passes through."""
  return jax.random.randint(key, (), 0, 3, jnp.int32), state
