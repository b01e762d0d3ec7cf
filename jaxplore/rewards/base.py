"""The contract between the navigator and an exploration reward.

A reward is a set of pure functions closed over a frozen config (optax style), written for
ONE env; the caller vmaps over the env axis (`in_axes=(None, 0, 0)` for `step`: the shared
`params` are broadcast, `state` and `transition` are per env):

    reward = make_reward("coverage", None)
    params, opt_state = reward.init_learner(key)            # shared over envs; () if none
    state = reward.init(params, key_env, first)              # per env, at its first step
    r, state, metrics = reward.step(params, state, transition)   # every env step
    state = reward.reset(params, state, first)               # a new episode in this env
    params, opt_state, m = reward.update(params, opt_state, batch)   # curiosity only

Why `step` takes `params` beside the state (the brief's optax-style `step(state,
transition)` plus one argument): curiosity's models and the impact encoders are one set of
weights for every env, as in the paper and the authors' code, so they cannot live in a
per-env state that the caller vmaps; the per-env state holds only episodic memory (and
DME's per-env density model, which must take its own gradient step every env step).

`Transition` carries what one env knows after step t (s_t --a_t--> s_{t+1}); a reward reads
only the fields in its `needs` and refuses, naming them, a transition that lacks one. For
`init`/`reset` pass the first step's transition (its `action` and `map_prev` are ignored).

Metrics: each `step` returns a dict whose key `<name>` is the raw per-step reward and whose
`<name>/<detail>` keys are diagnostics, all float32 scalars; the trainer logs them as
`reward/<key>`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
  """One env's data after step t, for the reward of that step (fields may be None).

  Attributes:
    action: [] int32 a_t (0 forward, 1 left, 2 right; others are no-ops in the env).
    rgb: [H, W, 3] uint8 observation o_{t+1}.
    depth: [H, W] float32 depth of o_{t+1}, metres (0 = no return).
    pose: [3] float32 pose after the step in the episode's map frame (x m, y m, yaw rad):
      the estimated pose the navigator registers with (visit counts use it).
    explored: [G, G] bool ground-truth explored cells after the step (env `State.explored`).
    occupancy: [G, G] uint8 scene codes (0 outside, 1 free, 2 obstacle).
    map_prev: [M, M, 2] predicted global map before this step's registration (stored dtype).
    map: [M, M, 2] the same map after it.
    window_start: [2] int32 (row, col) of the registration window in the global map
      (`registration.window_start` at the registered pose): cells outside it are unchanged.
    start_pose_world: [3] float32 true world pose at the episode's start (the map frame).
  """
  action: jax.Array | None = None
  rgb: jax.Array | None = None
  depth: jax.Array | None = None
  pose: jax.Array | None = None
  explored: jax.Array | None = None
  occupancy: jax.Array | None = None
  map_prev: jax.Array | None = None
  map: jax.Array | None = None
  window_start: jax.Array | None = None
  start_pose_world: jax.Array | None = None


class Reward(NamedTuple):
  """One exploration reward as pure functions (module docstring for the calling pattern).

  Attributes:
    name: registry name (the metrics' prefix).
    config: the frozen config the functions are closed over.
    needs: the Transition fields `step` reads (`init`/`reset` read a subset).
    init_learner: key -> (params, opt_state), shared over envs; ((), ()) when nothing.
    init: (params, key, first Transition) -> per-env state at an episode's first step.
    reset: (params, state, first Transition) -> state for a new episode: episodic memory is
      cleared, per-env learned parts (DME's density model) are kept.
    step: (params, state, Transition) -> (reward [] float32, state, metrics dict).
    update: (params, opt_state, batch) -> (params, opt_state, metrics), or None when the
      reward has no shared learned part (only curiosity has one).
  """
  name: str
  config: Any
  needs: tuple[str, ...]
  init_learner: Callable[[jax.Array], tuple[Any, Any]]
  init: Callable[[Any, jax.Array, Transition], Any]
  reset: Callable[[Any, Any, Transition], Any]
  step: Callable[[Any, Any, Transition], tuple[jax.Array, Any, dict]]
  update: Callable[[Any, Any, Any], tuple[Any, Any, dict]] | None = None


def no_learner(key: jax.Array) -> tuple[tuple, tuple]:
  """`init_learner` of a reward without shared parameters: ((), ())."""
  del key
  return (), ()


def require(transition: Transition, fields: tuple[str, ...], name: str) -> None:
  """Raises ValueError (at trace time) naming the fields `name` needs that are None."""
  if not isinstance(transition, Transition):
    raise ValueError(f"reward {name!r} expects a jaxplore.rewards.Transition, got "
                     f"{type(transition).__name__}")
  missing = [f for f in fields if getattr(transition, f) is None]
  if missing:
    raise ValueError(f"reward {name!r} needs Transition fields {missing} (got None); it reads "
                     f"{list(fields)}")


def check_shape(x: jax.Array, ndim: int, what: str, last: tuple[int, ...] = ()) -> None:
  """Raises ValueError unless x has `ndim` dims ending in `last` (trace-time check)."""
  shape = tuple(jnp.shape(x))
  if len(shape) != ndim or (last and shape[ndim - len(last):] != tuple(last)):
    want = f"{ndim} dims" + (f" ending in {tuple(last)}" if last else "")
    raise ValueError(f"{what} must have {want}; got shape {shape}")


def config_from(cls, config, name: str):
  """`config` as a `cls` instance: None -> defaults; a Mapping -> field overrides.

  Nested dataclass fields may be given as Mappings too. Unknown keys raise ValueError
  listing the valid ones; a config of another type raises ValueError naming both types.
  """
  if config is None:
    return cls()
  if isinstance(config, cls):
    return config
  if isinstance(config, Mapping) or hasattr(config, "to_dict"):
    items = dict(config.to_dict() if hasattr(config, "to_dict") else config)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(items) - set(fields))
    if unknown:
      raise ValueError(f"reward {name!r}: unknown config keys {unknown}; valid keys are "
                       f"{sorted(fields)}")
    defaults = cls()
    for key, value in list(items.items()):
      current = getattr(defaults, key)
      if dataclasses.is_dataclass(current) and isinstance(value, Mapping):
        items[key] = config_from(type(current), value, f"{name}.{key}")
      elif isinstance(current, tuple) and isinstance(value, list):
        items[key] = tuple(value)
    return cls(**items)
  raise ValueError(f"reward {name!r}: config must be None, a {cls.__name__} or a mapping of "
                   f"its fields; got {type(config).__name__}")


def tree_bytes(tree) -> int:
  """Bytes of the arrays (or ShapeDtypeStructs) in a pytree."""
  return int(sum(jnp.dtype(x.dtype).itemsize * math.prod(x.shape)
                 for x in jax.tree.leaves(tree) if hasattr(x, "dtype")))
