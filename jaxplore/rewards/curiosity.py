"""Curiosity reward: the forward model's prediction error (Table 1's "Curiosity" row).

Pathak et al. 2017 (ICM), as the paper uses it (Eqs. "curiosity losses" and "reward"):
    phi = encoder(o)                                       (encoders.py: 64x64 RGB-D CNN)
    phi_hat_{t+1} = f(phi_t, onehot(a_t))                  forward model
    a_hat_t = softmax(g(phi_t, phi_{t+1}))                 inverse model
    r_t = eta / 2 * ||phi_hat_{t+1} - phi_{t+1}||²_2,       eta = 0.01
    L = beta * L_fwd + (1 - beta) * L_inv,   beta = 0.2,
    L_fwd = 1/2 ||phi_hat_{t+1} - sg(phi_{t+1})||²,  f's input sg(phi_t);
    L_inv = cross-entropy(a_t, a_hat_t).
The encoder learns from the inverse loss only (ICM: features that the agent's actions
change); the forward loss does not shape it (stop-gradients as above), so the reward cannot
be lowered by collapsing the features.

Paper vs the authors' code, and the choices:
  * reward: the paper sums the squared error over features and multiplies by eta = 0.01; the
    code takes 0.5 * the MEAN over its 512 features (eta folded into the global scale
    0.01). Default `reduction="sum"` with eta (the paper); "mean" gives the code's.
  * features: the code's encoder is a randomly initialised CNN on 4 stacked 84 x 84 frames,
    frozen (requires_grad=False), so its inverse model trains nothing upstream; we train the
    encoder through the inverse loss as ICM does (`train_encoder=False` freezes it, as the
    code). One frame, not a stack of 4: the state stays one uint8 frame per env.
  * loss: always the paper's 1/2 ||.||² summed over features (the code: 0.5 * mean); with
    Adam the scale only changes the effective step, not what is learnt.
  * models: the code's forward model is an MLP with residual blocks (hidden 256); ours is a
    2-layer MLP (hidden 256, LeakyReLU 0.2); the inverse model is the same (hidden 256).
  * optimisation: Adam, clip by global norm 0.5 (the code's max_grad_norm), lr 2.5e-4 (the
    code shares the PPO learning rate).

Learning: the models are shared by all envs, so they are not updated inside `step` (which
is vmapped per env): the trainer calls `update(params, opt_state, batch)` on the rollout's
transitions, alongside the PPO update, as the code does after each rollout. Build the batch
with `make_batch` from the per-step `preprocess`ed frames (the `CuriosityState.prev_x` of
each step, or `encoders.preprocess` of the stored views).

State per env: the previous frame's uint8 input [S, S, 4] (16 KB at S = 64); phi_t is
recomputed from it with the current weights, so the reward never uses stale features.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from jaxplore.mapping.mapper import init_functional
from jaxplore.rewards import base, encoders

NAME = "curiosity"
NEEDS = ("action", "rgb", "depth")


@dataclasses.dataclass(frozen=True)
class CuriosityConfig:
  """Encoder, model sizes, reward and optimiser settings (module docstring)."""
  encoder: encoders.EncoderConfig = encoders.EncoderConfig()
  num_actions: int = 3
  hidden: int = 256
  eta: float = 0.01
  beta: float = 0.2
  reduction: Literal["sum", "mean"] = "sum"
  train_encoder: bool = True
  learning_rate: float = 2.5e-4
  max_grad_norm: float = 0.5

  def __post_init__(self):
    if self.reduction not in ("sum", "mean"):
      raise ValueError(f"CuriosityConfig.reduction must be 'sum' or 'mean'; got "
                       f"{self.reduction!r}")
    if not 0.0 <= self.beta <= 1.0:
      raise ValueError(f"CuriosityConfig.beta must be in [0, 1]; got {self.beta}")
    if self.num_actions < 2 or self.hidden < 1:
      raise ValueError(f"CuriosityConfig.num_actions must be >= 2 and hidden >= 1; got "
                       f"{self.num_actions}, {self.hidden}")
    if not (self.eta > 0 and self.learning_rate > 0 and self.max_grad_norm > 0):
      raise ValueError("CuriosityConfig.eta, learning_rate and max_grad_norm must be > 0")


class CuriosityModels(nnx.Module):
  """Encoder phi, forward model f and inverse model g (module docstring)."""

  def __init__(self, cfg: CuriosityConfig, *, rngs: nnx.Rngs):
    d, a, h = cfg.encoder.feature_size, cfg.num_actions, cfg.hidden
    self.num_actions = a
    self.encoder = encoders.Encoder(cfg.encoder, rngs=rngs)
    self.fwd1 = nnx.Linear(d + a, h, rngs=rngs)
    self.fwd2 = nnx.Linear(h, d, rngs=rngs)
    self.inv1 = nnx.Linear(2 * d, h, rngs=rngs)
    self.inv2 = nnx.Linear(h, a, rngs=rngs)

  def forward(self, phi: jax.Array, action: jax.Array) -> jax.Array:
    """[..., D], [...] int32 -> predicted next features [..., D]. An action outside
    [0, num_actions) is a zero one-hot (the env executes it as a no-op)."""
    onehot = jax.nn.one_hot(action, self.num_actions, dtype=phi.dtype)
    h = jax.nn.leaky_relu(self.fwd1(jnp.concatenate([phi, onehot], -1)), 0.2)
    return self.fwd2(h)

  def inverse(self, phi: jax.Array, phi_next: jax.Array) -> jax.Array:
    """[..., D], [..., D] -> action logits [..., num_actions]."""
    return self.inv2(jax.nn.relu(self.inv1(jnp.concatenate([phi, phi_next], -1))))


@struct.dataclass
class CuriosityState:
  """prev_x: [S, S, 4] uint8 encoder input of o_t (encoders.preprocess)."""
  prev_x: jax.Array


@struct.dataclass
class CuriosityBatch:
  """Transitions for `update` (N of them, flattened over time and envs).

  Attributes:
    x, next_x: [N, S, S, 4] uint8 encoder inputs of o_t and o_{t+1}.
    action: [N] int32 a_t.
    mask: [N] float32 weight (0 for pairs that straddle an episode reset).
  """
  x: jax.Array
  action: jax.Array
  next_x: jax.Array
  mask: jax.Array


def make_batch(frames: jax.Array, actions: jax.Array, valid: jax.Array | None = None
               ) -> CuriosityBatch:
  """Pairs a rollout's frames into a CuriosityBatch.

  Args:
    frames: [T + 1, B, S, S, 4] uint8 inputs of o_0 .. o_T.
    actions: [T, B] int32 a_0 .. a_{T-1}.
    valid: optional [T, B] bool: False where o_{t+1} is a new episode's first frame.

  Returns:
    CuriosityBatch of N = T * B transitions.
  """
  t, b = actions.shape
  if frames.shape[:2] != (t + 1, b):
    raise ValueError(f"make_batch: frames must be [T + 1, B, ...] = [{t + 1}, {b}, ...] for "
                     f"actions [{t}, {b}]; got {tuple(frames.shape)}")
  mask = jnp.ones((t, b), jnp.float32) if valid is None else valid.astype(jnp.float32)
  flat = lambda x: x.reshape((t * b,) + x.shape[2:])
  return CuriosityBatch(x=flat(frames[:-1]), action=flat(actions.astype(jnp.int32)),
                        next_x=flat(frames[1:]), mask=flat(mask))


def make(config: CuriosityConfig | None = None) -> base.Reward:
  """The curiosity reward (module docstring) as a `base.Reward` with `update`."""
  cfg = base.config_from(CuriosityConfig, config, NAME)
  build = lambda rngs: CuriosityModels(cfg, rngs=rngs)
  graphdef = nnx.graphdef(nnx.eval_shape(lambda: build(nnx.Rngs(0))))
  tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                   optax.adam(cfg.learning_rate))

  def reduce(sq: jax.Array) -> jax.Array:
    return jnp.sum(sq, -1) if cfg.reduction == "sum" else jnp.mean(sq, -1)

  def init_learner(key: jax.Array):
    params = init_functional(build, key)[1]
    return params, tx.init(params)

  def _frame(tr: base.Transition) -> jax.Array:
    return encoders.preprocess(tr.rgb, tr.depth, cfg.encoder)

  def init(params, key, first: base.Transition) -> CuriosityState:
    del params, key
    base.require(first, ("rgb", "depth"), NAME)
    return CuriosityState(prev_x=_frame(first))

  def reset(params, state, first):
    del state
    return init(params, None, first)

  def step(params, state: CuriosityState, tr: base.Transition):
    base.require(tr, NEEDS, NAME)
    models = nnx.merge(graphdef, params)
    x = _frame(tr)
    phi = models.encoder(jnp.stack([state.prev_x, x]))
    pred = models.forward(phi[0], jnp.asarray(tr.action, jnp.int32))
    err = reduce(jnp.square(pred - phi[1]))
    reward = 0.5 * cfg.eta * err
    return reward, CuriosityState(prev_x=x), {NAME: reward,
                                              f"{NAME}/forward_error": err}

  def loss_fn(params, batch: CuriosityBatch):
    models = nnx.merge(graphdef, params)
    phi = models.encoder(batch.x)
    phi_next = models.encoder(batch.next_x)
    if not cfg.train_encoder:
      phi, phi_next = jax.lax.stop_gradient(phi), jax.lax.stop_gradient(phi_next)
    pred = models.forward(jax.lax.stop_gradient(phi), batch.action)
    fwd = 0.5 * jnp.sum(jnp.square(pred - jax.lax.stop_gradient(phi_next)), -1)
    logits = models.inverse(phi, phi_next)
    valid = (batch.action >= 0) & (batch.action < cfg.num_actions)
    inv = optax.softmax_cross_entropy_with_integer_labels(
        logits, jnp.clip(batch.action, 0, cfg.num_actions - 1))
    w = batch.mask.astype(jnp.float32)
    w_inv = w * valid  # a no-op action has no label to learn
    n = jnp.maximum(jnp.sum(w), 1.0)
    n_inv = jnp.maximum(jnp.sum(w_inv), 1.0)
    l_fwd = jnp.sum(w * fwd) / n
    l_inv = jnp.sum(w_inv * inv) / n_inv
    acc = jnp.sum(w_inv * (jnp.argmax(logits, -1) == batch.action)) / n_inv
    total = cfg.beta * l_fwd + (1.0 - cfg.beta) * l_inv
    return total, {f"{NAME}/loss": total, f"{NAME}/forward_loss": l_fwd,
                   f"{NAME}/inverse_loss": l_inv, f"{NAME}/inverse_accuracy": acc}

  def update(params, opt_state, batch: CuriosityBatch):
    """One Adam step on the batch's curiosity loss; metrics are the loss terms BEFORE it."""
    if not isinstance(batch, CuriosityBatch):
      raise ValueError(f"curiosity update expects a CuriosityBatch (make_batch), got "
                       f"{type(batch).__name__}")
    grads, metrics = jax.grad(loss_fn, has_aux=True)(params, batch)
    updates, opt_state = tx.update(grads, opt_state, params)
    metrics[f"{NAME}/grad_norm"] = optax.tree.norm(grads)
    return optax.apply_updates(params, updates), opt_state, metrics

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=init_learner,
                     init=init, reset=reset, step=step, update=update)
