"""Batching and episode wrappers (Brax style): the one vmap boundary of the simulator.

    env = AutoReset(EpisodeLimit(Batched(LocoBotEnv(cfg)), episode_length=500))
    state = env.reset(keys, scenes)          # keys [B, 2], scenes with leading [B]
    state = env.step(state, actions)         # actions [B] int32

`EpisodeLimit` adds `done` (step == episode_length); `AutoReset` replaces finished robots by a
fresh episode in the same apartment from a new start pose, inside jit: physics runs, finished
robots are swapped (by a select) for a fresh start, and only then is the frame rendered, so an
auto-reset step costs one render, not two, and never leaves jit.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.sim.env import LocoBotEnv, State


class Batched:
  """vmap over a leading batch axis of (keys, scenes) and (states, actions)."""

  def __init__(self, env: LocoBotEnv):
    self.env = env
    self.config = env.config
    self.reset = jax.vmap(env.reset)
    self.step = jax.vmap(env.step)
    self.move = jax.vmap(env.move)
    self.observe = jax.vmap(env.observe)
    self.start = jax.vmap(env.start, in_axes=(0, 0, None))


@struct.dataclass
class EpisodeState:
  """An env State with episode bookkeeping: done [B] bool (this step ended the episode)."""
  env_state: State
  done: jax.Array
  episode: jax.Array   # [B] int32 episodes completed


class EpisodeLimit:
  """Ends episodes after `episode_length` steps."""

  def __init__(self, env: Batched, episode_length: int):
    if episode_length < 1:
      raise ValueError(f"episode_length={episode_length} must be >= 1")
    self.env, self.episode_length = env, episode_length
    self.config = env.config

  def reset(self, keys, scenes) -> EpisodeState:
    s = self.env.reset(keys, scenes)
    b = s.step.shape[0]
    return EpisodeState(s, jnp.zeros(b, bool), jnp.zeros(b, jnp.int32))

  def step(self, state: EpisodeState, actions) -> EpisodeState:
    s = self.env.step(state.env_state, actions)
    done = s.step >= self.episode_length
    return EpisodeState(s, done, state.episode + done.astype(jnp.int32))


class AutoReset:
  """Starts a new episode (same apartment, new start pose) where the last one is done."""

  def __init__(self, env: EpisodeLimit):
    self.env = env
    self.config = env.config
    self.episode_length = env.episode_length

  def reset(self, keys, scenes) -> EpisodeState:
    return self.env.reset(keys, scenes)

  def step(self, state: EpisodeState, actions) -> EpisodeState:
    batched = self.env.env
    s = batched.move(state.env_state, actions)
    done = s.step >= self.episode_length
    keys = jax.vmap(lambda k: jax.random.split(k)[0])(s.key)
    obs_like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), s.obs)
    fresh = batched.start(keys, s.scene, obs_like)

    def pick(new, old):
      mask = done.reshape(done.shape + (1,) * (old.ndim - 1))
      return jnp.where(mask, new, old)

    s = jax.tree.map(pick, fresh.replace(scene=s.scene), s)
    s = batched.observe(s)
    return EpisodeState(s, done, state.episode + done.astype(jnp.int32))
