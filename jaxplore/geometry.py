"""Pose algebra for 2-D agent poses (x, y, yaw).

A pose is float32 [..., 3] = (x metres, y metres, yaw radians CCW about +z from +x) in some
frame F. A *delta* is the pose of the agent at step t expressed in its own frame at step t-1:
(forward metres, left metres, turn radians). Deltas are what odometry measures and what the
pose estimator predicts; the paper's Eq. 1, omega_t = omega_{t-1} + Delta omega_t, is read as
the composition `compose(omega_{t-1}, delta_t)` (the translation is rotated by the previous
yaw before it is added), which is the only reading under which a "forward 0.25 m" step moves
the agent along its heading whatever that heading is.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def wrap_angle(a: jax.Array) -> jax.Array:
  """Wraps angles (radians, any shape) to [-pi, pi)."""
  return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def rotate(xy: jax.Array, yaw: jax.Array) -> jax.Array:
  """Rotates 2-D vectors xy [..., 2] by yaw [...] radians (CCW)."""
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  x, y = xy[..., 0], xy[..., 1]
  return jnp.stack([c * x - s * y, s * x + c * y], axis=-1)


def compose(pose: jax.Array, delta: jax.Array) -> jax.Array:
  """Eq. 1: the pose after moving by `delta` (given in the agent frame) from `pose`.

  Args:
    pose: [..., 3] float32 (x, y, yaw) in frame F (metres, radians).
    delta: [..., 3] float32 (forward, left, turn) in the agent frame of `pose`.

  Returns:
    [..., 3] float32 pose in F; yaw wrapped to [-pi, pi).
  """
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  return jnp.stack([pose[..., 0] + c * delta[..., 0] - s * delta[..., 1],
                    pose[..., 1] + s * delta[..., 0] + c * delta[..., 1],
                    wrap_angle(pose[..., 2] + delta[..., 2])], axis=-1)


def relative(prev: jax.Array, cur: jax.Array) -> jax.Array:
  """The delta taking `prev` to `cur`: the inverse of `compose` (compose(prev, d) == cur).

  Args:
    prev, cur: [..., 3] float32 poses in the same frame.

  Returns:
    [..., 3] float32 (forward, left, turn) of `cur` in the agent frame of `prev`.
  """
  dxy = rotate(cur[..., :2] - prev[..., :2], -prev[..., 2])
  dyaw = wrap_angle(cur[..., 2] - prev[..., 2])
  return jnp.concatenate([dxy, dyaw[..., None]], axis=-1)


def world_to_map_pose(pose_world: jax.Array, start_world: jax.Array) -> jax.Array:
  """The pose in the global-map frame, whose origin and x axis are the episode's start pose.

  The map frame is the agent frame at t = 0 (omega_0 = (0, 0, 0), the map centre), with x
  forward and y left of the start heading; this is `relative(start, pose)`.
  """
  return relative(start_world, pose_world)


def map_to_world_pose(pose_map: jax.Array, start_world: jax.Array) -> jax.Array:
  """Inverse of `world_to_map_pose`."""
  return compose(start_world, pose_map)
