"""Generalised advantage estimation (Schulman et al. 2016, arXiv:1506.02438) with truncation.

Conventions (the rollout's arrays are time-major, [T, B]; step t is "act from s_t, get r_t"):
  * values[t]  = V(s_t), the value of the observation the action at t was taken from.
  * rewards[t] = r_t, the reward of that action.
  * dones[t]   = the episode ended after the action at t (by termination or by the time
    limit); the next observation in the buffer, s_{t+1}, then belongs to a new episode.
  * truncations[t] = the episode ended after step t because of the time limit (Brax's
    `EpisodeWrapper` convention: set only where the step did not also terminate; a step
    flagged in both arrays counts as truncated). A truncation counts as an episode end
    even where `dones[t]` is False.
  * bootstrap_value[b] = V(s_T), the value of the observation after the last step.

The value that follows step t ("next value" v'_t) is
  * V(s_{t+1}) (values[t + 1], or bootstrap_value at t = T - 1) if the episode goes on;
  * 0 if it terminated (no future reward: the end is part of the task);
  * if it was truncated, the value of the *final* observation of the ended episode (the
    observation the time limit cut off, which an auto-resetting env replaces with the new
    episode's first one): pass it as `truncation_values[t]`. Treating a time-out as a
    termination (v' = 0) is wrong for fixed-length episodes: it tells the value function
    that the last steps of every episode are worth nothing. Without `truncation_values`
    the documented fallback is v'_t = values[t] = V(s_t), the value of the observation the
    last action was taken from: biased by gamma * (V(s_final) - V(s_t)), one step's change
    of the value, instead of by the whole discounted future as v' = 0 would be.
Then
  delta_t = r_t + gamma * v'_t - V(s_t),
  A_t     = delta_t + gamma * lambda * (1 - end_t) * A_{t+1},   A_T = 0,
  R_t     = A_t + V(s_t)   (the value target, "lambda-return"),
where end_t = dones[t] | truncations[t]: the recursion stops at every episode end, so no
advantage leaks across a reset. Computed by a reverse `lax.scan` over t.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def _check(name: str, x: jax.Array, shape: tuple[int, ...]):
  if tuple(x.shape) != tuple(shape):
    raise ValueError(f"gae: {name} must have shape {tuple(shape)} (the rewards' [T, B] or "
                     f"its [B]); got {tuple(x.shape)}")


def gae(rewards: jax.Array, values: jax.Array, dones: jax.Array, truncations: jax.Array,
        bootstrap_value: jax.Array, gamma: float, lam: float,
        truncation_values: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """Advantages and value targets of a [T, B] rollout (module docstring for conventions).

  Args:
    rewards: [T, B] float rewards r_t.
    values: [T, B] float V(s_t) under the policy that collected the rollout.
    dones: [T, B] bool (or 0/1 float): the episode ended after step t (any reason).
    truncations: [T, B] bool (or 0/1 float): it ended by the time limit.
    bootstrap_value: [B] float V(s_T), the value after the last step.
    gamma: discount in [0, 1]; lam: GAE lambda in [0, 1].
    truncation_values: [T, B] float, read only where truncations[t]: the value of the final
      observation of the episode truncated at t. None: V(s_t) stands in for it.

  Returns:
    (advantages [T, B] float32, returns [T, B] float32), gradient-stopped.
  """
  rewards = jnp.asarray(rewards)
  if rewards.ndim != 2:
    raise ValueError(f"gae: rewards must be [T, B]; got shape {tuple(rewards.shape)}")
  shape = tuple(rewards.shape)
  _check("values", values, shape)
  _check("dones", dones, shape)
  _check("truncations", truncations, shape)
  _check("bootstrap_value", bootstrap_value, shape[1:])
  if truncation_values is not None:
    _check("truncation_values", truncation_values, shape)
  if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
    raise ValueError(f"gae: gamma and lam must lie in [0, 1]; got gamma={gamma}, lam={lam}")

  f32 = jnp.float32
  rewards = rewards.astype(f32)
  values = jnp.asarray(values, f32)
  truncated = jnp.asarray(truncations).astype(bool)
  ended = jnp.asarray(dones).astype(bool) | truncated
  terminated = ended & ~truncated
  following = jnp.concatenate([values[1:], jnp.asarray(bootstrap_value, f32)[None]], axis=0)
  final = values if truncation_values is None else jnp.asarray(truncation_values, f32)
  next_values = jnp.where(truncated, final, jnp.where(terminated, 0.0, following))
  deltas = rewards + gamma * next_values - values
  carry_on = gamma * lam * (1.0 - ended.astype(f32))

  def backward(acc, xs):
    delta, keep = xs
    acc = delta + keep * acc
    return acc, acc

  _, advantages = jax.lax.scan(backward, jnp.zeros(shape[1:], f32), (deltas, carry_on),
                               reverse=True)
  returns = advantages + values
  return jax.lax.stop_gradient(advantages), jax.lax.stop_gradient(returns)
