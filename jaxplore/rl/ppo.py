"""Proximal policy optimisation (Schulman et al. 2017, arXiv:1707.06347) for categorical policies.

The policy is any Flax NNX module whose call maps a batch of observations (a pytree with
leaves [N, ...]) to (logits [N, A], value [N]); it is used functionally: the trainer splits it
once (`graphdef, params = nnx.split(module)`) and `ppo_loss` merges it inside the trace, so
only pytrees cross jit / scan. The module must hold nothing but parameters (no batch-norm
statistics, no RNG streams): every leaf of `params` is trained.

What one update does (`ppo_update`), per `PPOConfig`:
  epochs x minibatches gradient steps, nested `lax.scan`s: each epoch draws a permutation of
  the N samples and splits it into `minibatches` equal index sets; each minibatch is gathered
  from the batch by index (the batch itself is never copied in shuffled order, which matters
  for the global policy's [N, 240, 240, 8] observations), its loss differentiated, the
  gradient clipped by global norm and applied with Adam.

The loss (`ppo_loss`), with ratio rho = exp(log pi(a|s) - log mu(a|s)) against the
behaviour policy mu that collected the data, advantages A (normalised per minibatch to mean 0,
std 1 when `normalize_advantages`), value targets R and behaviour values V_old:
  policy   L_pi  = -mean(min(rho * A, clip(rho, 1 - eps, 1 + eps) * A));
  value    L_V   = 0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)),
                   the clipped form of the authors' code (habitat-baselines'
                   `use_clipped_value_loss`) and PureJaxRL; 0.5 * mean((V - R)^2) with
                   `clip_value_loss=False`;
  entropy  H     = mean(-sum_a pi(a|s) log pi(a|s));
  total    L     = L_pi + value_coef * L_V - entropy_coef * H.
Diagnostics: approx_kl = mean((rho - 1) - log rho), the non-negative, unbiased "k3"
estimator of KL(mu || pi); clip_fraction = mean(|rho - 1| > eps).

Defaults are the authors' (Occupancy Anticipation / Focus on Impact, habitat-baselines PPO):
clip 0.2, 4 epochs, gamma 0.99, lambda 0.95, value coef 0.5, max-grad-norm 0.5, lr 2.5e-4
(the paper), entropy 1e-3 for the global policy and 1e-2 for the local one (`GLOBAL_PPO`,
`LOCAL_PPO`). The paper gives only the learning rate. The number of minibatches (4) is
PureJaxRL's; the authors' value is tied to their process count, which does not carry over.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """PPO hyper-parameters (module docstring). Hashable, so it can be a static jit argument.

  Attributes:
    clip_eps: epsilon of the clipped surrogate (and of the clipped value loss).
    epochs: passes over the batch per update.
    minibatches: equal minibatches per epoch; the batch size must be a multiple of it.
    gamma: discount; gae_lambda: GAE lambda (used by the trainer's `rl.gae.gae` call).
    entropy_coef: weight of the entropy bonus.
    value_coef: weight of the value loss.
    max_grad_norm: global-norm clip of each minibatch gradient; None = no clipping. The clip
      stays in the optimiser chain either way (at +inf when None), so changing this setting
      never changes the optimiser state tree and a checkpoint resumes under either.
    learning_rate: Adam step size; adam_eps: Adam epsilon (1e-5, habitat-baselines').
    normalize_advantages: standardise the advantages of each minibatch.
    clip_value_loss: use the clipped value loss (module docstring) instead of plain MSE.
    unroll: unroll the epochs x minibatches loops (a straight program, not nested while
      loops). For XLA's CPU backend: there a conv's gradient inside a while loop runs
      ~27x slower than the same ops outside one (measured: 4 epochs x 4 minibatches of
      256 `LocalPolicy` samples, 23 s rolled, 0.85 s unrolled, one core); it costs
      compile time (~20 s there). Leave it off on accelerators.
  """
  clip_eps: float = 0.2
  epochs: int = 4
  minibatches: int = 4
  gamma: float = 0.99
  gae_lambda: float = 0.95
  entropy_coef: float = 1e-2
  value_coef: float = 0.5
  max_grad_norm: float | None = 0.5
  learning_rate: float = 2.5e-4
  adam_eps: float = 1e-5
  normalize_advantages: bool = True
  clip_value_loss: bool = True
  unroll: bool = False

  def __post_init__(self):
    checks = {
        "clip_eps": 0.0 < self.clip_eps < 1.0,
        "epochs": isinstance(self.epochs, int) and self.epochs >= 1,
        "minibatches": isinstance(self.minibatches, int) and self.minibatches >= 1,
        "gamma": 0.0 <= self.gamma <= 1.0,
        "gae_lambda": 0.0 <= self.gae_lambda <= 1.0,
        "entropy_coef": self.entropy_coef >= 0.0,
        "value_coef": self.value_coef >= 0.0,
        "max_grad_norm": self.max_grad_norm is None or self.max_grad_norm > 0.0,
        "learning_rate": self.learning_rate > 0.0,
        "adam_eps": self.adam_eps > 0.0,
    }
    expected = {
        "clip_eps": "in (0, 1)", "epochs": "an int >= 1", "minibatches": "an int >= 1",
        "gamma": "in [0, 1]", "gae_lambda": "in [0, 1]", "entropy_coef": ">= 0",
        "value_coef": ">= 0", "max_grad_norm": "None or > 0", "learning_rate": "> 0",
        "adam_eps": "> 0",
    }
    for name, ok in checks.items():
      if not ok:
        raise ValueError(f"PPOConfig.{name} must be {expected[name]}; got "
                         f"{getattr(self, name)!r}")


# The authors' settings for the two policies of the hierarchy (module docstring).
GLOBAL_PPO = PPOConfig(entropy_coef=1e-3)
LOCAL_PPO = PPOConfig(entropy_coef=1e-2)


@struct.dataclass
class Batch:
  """Samples for one PPO update, leading axis N (flatten [T, B] with `flatten_rollout`).

  Attributes:
    obs: the policy's observations, a pytree of [N, ...] arrays.
    action: [N] int32 actions taken.
    logp: [N] float32 log-probability of the action under the behaviour policy.
    value: [N] float32 value the behaviour policy's critic gave the observation.
    advantage: [N] float32 advantages (`rl.gae.gae`), not yet normalised.
    returns: [N] float32 value targets (advantage + value).
  """
  obs: Any
  action: jax.Array
  logp: jax.Array
  value: jax.Array
  advantage: jax.Array
  returns: jax.Array


def flatten_rollout(batch: Batch) -> Batch:
  """A Batch of [T, B, ...] leaves -> [T * B, ...] (time-major order kept)."""
  return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)


def categorical_stats(logits: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(log pi(action) [...], entropy [...]) of categoricals with logits [..., A] (float32)."""
  logp_all = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
  logp = jnp.take_along_axis(logp_all, action[..., None].astype(jnp.int32), axis=-1)[..., 0]
  p = jnp.exp(logp_all)
  # p * log p -> 0 where p underflows to 0 (log p may be -inf there).
  entropy = -jnp.sum(jnp.where(p > 0, p * logp_all, 0.0), axis=-1)
  return logp, entropy


def ppo_loss(params: nnx.State, graphdef: nnx.GraphDef, batch: Batch,
             cfg: PPOConfig) -> tuple[jax.Array, dict[str, jax.Array]]:
  """The PPO loss of one minibatch (module docstring for the formulas).

  Args:
    params: the policy's state from `nnx.split` (differentiated).
    graphdef: its graph definition (static).
    batch: a Batch with leading axis N (N >= 2 when normalising advantages).
    cfg: PPOConfig.

  Returns:
    (loss [] float32, metrics {loss, policy_loss, value_loss, entropy, approx_kl,
    clip_fraction}: [] float32 each).
  """
  model = nnx.merge(graphdef, params)
  logits, value = model(batch.obs)
  logp, entropy = categorical_stats(logits, batch.action)
  value = value.astype(jnp.float32)
  log_ratio = logp - batch.logp
  ratio = jnp.exp(log_ratio)

  adv = batch.advantage.astype(jnp.float32)
  if cfg.normalize_advantages:
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
  surrogate = jnp.minimum(ratio * adv,
                          jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * adv)
  policy_loss = -surrogate.mean()

  value_error = jnp.square(value - batch.returns)
  if cfg.clip_value_loss:
    clipped = batch.value + jnp.clip(value - batch.value, -cfg.clip_eps, cfg.clip_eps)
    value_error = jnp.maximum(value_error, jnp.square(clipped - batch.returns))
  value_loss = 0.5 * value_error.mean()

  entropy = entropy.mean()
  loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
  metrics = dict(
      loss=loss, policy_loss=policy_loss, value_loss=value_loss, entropy=entropy,
      approx_kl=jnp.mean((ratio - 1.0) - log_ratio),
      clip_fraction=jnp.mean((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(jnp.float32)))
  return loss, metrics


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
  """Global-norm clipping (always in the chain; +inf when cfg.max_grad_norm is None), then Adam.

  The same tree for any max_grad_norm: `clip_by_global_norm` has an empty state.
  """
  max_norm = math.inf if cfg.max_grad_norm is None else float(cfg.max_grad_norm)
  return optax.chain(optax.clip_by_global_norm(max_norm),
                     optax.adam(cfg.learning_rate, eps=cfg.adam_eps))


def ppo_update(params: nnx.State, opt_state: optax.OptState, batch: Batch, key: jax.Array,
               graphdef: nnx.GraphDef, cfg: PPOConfig, tx: optax.GradientTransformation,
               constrain: Callable[[Batch], Batch] | None = None
               ) -> tuple[nnx.State, optax.OptState, dict[str, jax.Array]]:
  """One PPO update: cfg.epochs x cfg.minibatches Adam steps in nested `lax.scan`s.

  Jittable with graphdef, cfg and tx static and params / opt_state donated, e.g.
  `jax.jit(ppo_update, static_argnames=("graphdef", "cfg", "tx"),
  donate_argnames=("params", "opt_state"))`; the trainer calls it inside its own jitted
  iteration.

  Args:
    params: policy state from `nnx.split`; opt_state: `tx.init(params)`.
    batch: Batch with leading axis N, a multiple of cfg.minibatches; or leading axes
      [T, B] (a rollout as collected, N = T * B): sample j is then [j // B, j % B], the
      row of `flatten_rollout`'s [T * B] batch, so the update is the same, without the
      reshape (which would move a batch sharded over B between devices).
    key: PRNG key for the per-epoch permutations.
    graphdef: the policy's graph definition; cfg: PPOConfig; tx: `make_optimizer(cfg)`.
    constrain: applied to each gathered minibatch (e.g. `jaxplore.parallel.constrain`,
      which shards it over the devices, so XLA averages the gradient across them).

  Returns:
    (new params, new opt_state, metrics): the `ppo_loss` metrics and `grad_norm` (the
    minibatch gradient's global norm before clipping), each [] float32, the mean over all
    epochs x minibatches steps; and `approx_kl_last_epoch`, the last epoch's mean KL.
  """
  lead = tuple(int(d) for d in batch.action.shape)   # [N] or [T, B]: one action a sample
  n = math.prod(lead)
  if n % cfg.minibatches or n // cfg.minibatches < 2:
    raise ValueError(f"ppo_update: the batch size N={n} must be a multiple of "
                     f"PPOConfig.minibatches={cfg.minibatches} with >= 2 samples per "
                     "minibatch")
  size = n // cfg.minibatches
  grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)

  def minibatch_step(carry, idx):
    params, opt_state = carry
    if len(lead) == 1:
      minibatch = jax.tree.map(lambda x: jnp.take(x, idx, axis=0), batch)
    else:
      where = jnp.unravel_index(idx, lead)
      minibatch = jax.tree.map(lambda x: x[where], batch)
    if constrain is not None:
      minibatch = constrain(minibatch)
    (_, metrics), grads = grad_fn(params, graphdef, minibatch, cfg)
    metrics["grad_norm"] = optax.tree.norm(grads)
    updates, opt_state = tx.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    return (params, opt_state), metrics

  def epoch(carry, k):
    order = jax.random.permutation(k, n).reshape(cfg.minibatches, size)
    return jax.lax.scan(minibatch_step, carry, order, unroll=cfg.unroll)

  (params, opt_state), metrics = jax.lax.scan(epoch, (params, opt_state),
                                              jax.random.split(key, cfg.epochs),
                                              unroll=cfg.unroll)
  # metrics: [epochs, minibatches] each.
  out = {k: v.mean() for k, v in metrics.items()}
  out["approx_kl_last_epoch"] = metrics["approx_kl"][-1].mean()
  return params, opt_state, out
