"""Env wrappers (Brax style): episode limit, auto-reset, and the batch (vmap) wrapper.

Every env here has the same five methods, each for ONE robot unless `Batched` is outermost:
    start(key, scene, obs_like=None) -> State   a new episode's state, not yet observed
    move(state, action) -> State                physics + odometry of one action (obs stale)
    observe(state) -> State                     render, ground truth, the env's reward
    reset(key, scene) = observe(start(key, scene))
    step(state, action) = observe(move(state, action))
A `Wrapper` forwards all five to the env it wraps (and any other attribute, e.g. `config`),
so wrappers compose without reaching through each other:

    env = AutoReset(EpisodeLimit(LocoBotEnv(cfg), episode_length=500))   # one robot
    batched = Batched(env)                       # the vmap boundary, if the caller wants one
    state = batched.reset(keys, scenes)          # keys [B, 2], scenes with leading [B]
    state = batched.step(state, actions)         # actions [B] int32

`EpisodeLimit` sets `done` and `truncation` on the step that reaches `episode_length`
(a time limit: exploration has no terminal state) and counts finished episodes in
`info['episodes']`. `AutoReset` starts a new episode (same apartment, new start pose) where
the last step ended one: physics runs, the finished robot is swapped (by a select) for a
fresh start, and only then is the frame rendered — an auto-reset step costs one render, not
two, and never leaves jit. The step that ends an episode therefore returns the NEW
episode's first frame, with that step's `done`, `truncation` and `info` kept and reward 0:
the ended episode's last frame is never rendered, so the area it would have added is not
counted (1 step in `episode_length`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxplore.sim.env import LocoBotEnv, State


class Wrapper:
  """Forwards the env interface (module docstring) to `self.env`; override what changes."""

  def __init__(self, env):
    self.env = env

  def start(self, key, scene, obs_like=None) -> State:
    return self.env.start(key, scene, obs_like)

  def move(self, state: State, action) -> State:
    return self.env.move(state, action)

  def observe(self, state: State) -> State:
    return self.env.observe(state)

  def reset(self, key, scene) -> State:
    return self.observe(self.start(key, scene))

  def step(self, state: State, action) -> State:
    return self.observe(self.move(state, action))

  @property
  def unwrapped(self) -> LocoBotEnv:
    return self.env.unwrapped if isinstance(self.env, Wrapper) else self.env

  def __getattr__(self, name):
    # Only reached for attributes this wrapper lacks (config, episode_length, ...).
    if name == "env":
      raise AttributeError(name)
    return getattr(self.env, name)


class EpisodeLimit(Wrapper):
  """Ends episodes after `episode_length` steps: done = truncation = (step >= length)."""

  def __init__(self, env, episode_length: int):
    if episode_length < 1:
      raise ValueError(f"episode_length={episode_length} must be >= 1")
    super().__init__(env)
    self.episode_length = episode_length

  def start(self, key, scene, obs_like=None) -> State:
    s = self.env.start(key, scene, obs_like)
    return s.replace(info={**s.info, "episodes": jnp.int32(0)})

  def move(self, state: State, action) -> State:
    s = self.env.move(state, action)
    truncation = s.truncation | (s.step >= self.episode_length)
    done = s.done | truncation
    return s.replace(done=done, truncation=truncation,
                     info={**s.info, "episodes": s.info["episodes"] + done.astype(jnp.int32)})


class AutoReset(Wrapper):
  """Where a step ended the episode, starts a new one in the same apartment (module doc)."""

  def move(self, state: State, action) -> State:
    s = self.env.move(state, action)
    k_start = jax.random.split(s.key)[0]
    obs_like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), s.obs)
    fresh = self.env.start(k_start, s.scene, obs_like)
    # This step's outcome stays with the step; everything else is the new episode's.
    fresh = fresh.replace(scene=s.scene, done=s.done, truncation=s.truncation, info=s.info)
    return jax.tree.map(lambda new, old: jnp.where(s.done, new, old), fresh, s)


class Batched(Wrapper):
  """The vmap boundary: every method maps over a leading batch axis of its arguments."""

  def start(self, keys, scenes, obs_like=None) -> State:
    return jax.vmap(lambda k, sc: self.env.start(k, sc, obs_like))(keys, scenes)

  def move(self, states: State, actions) -> State:
    return jax.vmap(self.env.move)(states, actions)

  def observe(self, states: State) -> State:
    return jax.vmap(self.env.observe)(states)
