"""Impact reward with density-model pseudo-counts (Table 1's "Impact (DME)" row).

Bigazzi et al. 2022 ("Focus on Impact"), with the pseudo-count of Bellemare et al. 2016 /
Ostrovski et al. 2017:
    x_t   = o_{t+1} as 42 x 42 grey levels in 128 buckets
    PG_t  = log p'(x_t) - log p(x_t)         (p: the density model before one gradient step
                                               on x_t, p': after it; sums over pixels)
    N̂_t  = (exp(c * n^(-1/2) * max(PG_t, 0)) - 1)^(-1),   c = 0.1
    r_t   = ||phi(o_{t+1}) - phi(o_t)||_2 / sqrt(max(N̂_t, 1))
PG_t <= 0 (the step did not make x_t more likely: seen "infinitely often") gives N̂ = inf
and r_t = 0, computed as r = impact * sqrt(min(e, 1)) with e = expm1(c n^(-1/2) PG+), which
equals impact / sqrt(max(1/e, 1)) and never forms inf / inf or 0 * inf: no NaN. A
non-finite PG (a diverged density model) is treated as 0 (reward 0) by rule.

The density model (`pixelcnn.GatedPixelCNN`, FoI's sizes) is trained online: every env step
takes ONE Adam step (lr 1e-3, the authors') on the cross-entropy of x_t, then re-scores x_t.
Because that step happens inside the per-env `step`, each env owns its density model and
its Adam state (they persist across this env's episodes: `reset` keeps them unless
`reset_density=True`); all start from the same weights, drawn by `init_learner`.

Paper vs the authors' code, and the choices:
  * distance: paper l2 norm; code mean |phi' - phi| over features. Default "l2" (paper).
  * count of the paper's formula is N̂(s_t); the code scores the new observation (s_{t+1}),
    as we do (the reward is for reaching it).
  * n: the code uses the episode step (n = 1 at the first step after reset); Ostrovski et
    al. use the model's training step. `count_step="episode"` (default) or "model".
  * the code's density model is one network shared by all envs, trained on each step's
    batch; ours is one per env (the step must stay single-env and vmappable), so each sees
    1/B of the data; phi is frozen random features as in `impact_grid` (the code's too).
  * grey levels: FoI crops the view square, resizes to 42 x 42 with PIL, converts to luma
    (ITU-R 601: .299 R + .587 G + .114 B) and buckets 0..255 into 128 levels; we do the same
    with an antialiased bilinear resize.
State bytes per env (defaults, D = 512 features): the density model's 9,696 float32
parameters and its 2 Adam moments, 116,352 bytes, + Adam's step count 4, phi 2,048, the two
step counters 8: 118,412 bytes (116 KB; tests/rewards checks it). The shared params (the
frozen encoder, the density model's initial weights) are 154,496 bytes once, not per env.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from jaxplore.mapping.mapper import init_functional
from jaxplore.rewards import base, encoders, impact_grid, pixelcnn

NAME = "impact_dme"
NEEDS = ("rgb", "depth")

# pseudo_count metric is capped here for logging (inf when PG <= 0).
COUNT_LOG_CAP = 1e6


@dataclasses.dataclass(frozen=True)
class ImpactDMEConfig:
  """Encoder, density model and pseudo-count settings (module docstring)."""
  encoder: encoders.EncoderConfig = encoders.EncoderConfig()
  density: pixelcnn.PixelCNNConfig = pixelcnn.PixelCNNConfig()
  distance: Literal["l2", "mean_abs"] = "l2"
  c: float = 0.1
  count_step: Literal["episode", "model"] = "episode"
  learning_rate: float = 1e-3
  reset_density: bool = False

  def __post_init__(self):
    impact_grid.check_distance(self.distance, "ImpactDMEConfig")
    if not self.c > 0:
      raise ValueError(f"ImpactDMEConfig.c must be > 0; got {self.c}")
    if self.count_step not in ("episode", "model"):
      raise ValueError(f"ImpactDMEConfig.count_step must be 'episode' or 'model'; got "
                       f"{self.count_step!r}")
    if not self.learning_rate > 0:
      raise ValueError(f"ImpactDMEConfig.learning_rate must be > 0; got {self.learning_rate}")


@struct.dataclass
class ImpactDMEState:
  """Per-env state.

  Attributes:
    density: nnx.Param state of this env's density model.
    opt_state: its Adam state.
    phi: [D] float32 features of o_t.
    step: [] int32 steps since the episode's reset.
    model_steps: [] int32 gradient steps this density model has taken.
  """
  density: nnx.State
  opt_state: optax.OptState
  phi: jax.Array
  step: jax.Array
  model_steps: jax.Array


def grey_buckets(rgb: jax.Array, size: int, num_buckets: int) -> jax.Array:
  """[H, W, 3] uint8 view -> [size, size] int32 grey buckets in [0, num_buckets).

  Centre square crop, antialiased bilinear resize, ITU-R 601 luma, bucket =
  floor(level * num_buckets / 256) (FoI's np.digitize over linspace(0, 256, B + 1)).
  """
  h, w = rgb.shape[:2]
  s = min(h, w)
  top, left = (h - s) // 2, (w - s) // 2
  img = encoders.resize(rgb[top:top + s, left:left + s], size)
  grey = jnp.round(img @ jnp.array([0.299, 0.587, 0.114], jnp.float32))
  level = jnp.clip(grey, 0.0, 255.0)
  return jnp.clip(jnp.floor(level * num_buckets / 256.0), 0, num_buckets - 1).astype(jnp.int32)


def _exponent(pg: jax.Array, n: jax.Array, c: float) -> jax.Array:
  pg = jnp.where(jnp.isfinite(pg), pg, 0.0)
  n = jnp.maximum(jnp.asarray(n, jnp.float32), 1.0)
  return c * jax.lax.rsqrt(n) * jnp.maximum(pg, 0.0)


def pseudo_count(pg: jax.Array, n: jax.Array, c: float = 0.1) -> jax.Array:
  """N̂ = (exp(c n^-1/2 max(PG, 0)) - 1)^-1, float32; +inf where PG <= 0 (or non-finite)."""
  e = jnp.expm1(_exponent(pg, n, c))
  return jnp.where(e > 0, 1.0 / jnp.where(e > 0, e, 1.0), jnp.inf)


def count_scale(pg: jax.Array, n: jax.Array, c: float = 0.1) -> jax.Array:
  """1 / sqrt(max(N̂, 1)) in [0, 1], computed as sqrt(min(expm1(z), 1)): 0 where PG <= 0."""
  return jnp.sqrt(jnp.minimum(jnp.expm1(_exponent(pg, n, c)), 1.0))


def make(config: ImpactDMEConfig | None = None) -> base.Reward:
  """The DME impact reward (module docstring) as a `base.Reward`."""
  cfg = base.config_from(ImpactDMEConfig, config, NAME)
  enc_def = nnx.graphdef(nnx.eval_shape(
      lambda: encoders.Encoder(cfg.encoder, rngs=nnx.Rngs(0))))
  build_density = lambda rngs: pixelcnn.GatedPixelCNN(cfg.density, rngs=rngs)
  den_def = nnx.graphdef(nnx.eval_shape(lambda: build_density(nnx.Rngs(0))))
  tx = optax.adam(cfg.learning_rate)

  def init_learner(key):
    k_enc, k_den = jax.random.split(key)
    params = {"encoder": encoders.init_encoder(k_enc, cfg.encoder)[1],
              "density": init_functional(build_density, k_den)[1]}
    return params, ()

  def features(params, tr: base.Transition) -> jax.Array:
    x = encoders.preprocess(tr.rgb, tr.depth, cfg.encoder)
    return nnx.merge(enc_def, params["encoder"])(x)

  def init(params, key, first: base.Transition) -> ImpactDMEState:
    del key
    base.require(first, NEEDS, NAME)
    density = params["density"]
    return ImpactDMEState(density=density, opt_state=tx.init(density),
                          phi=features(params, first), step=jnp.int32(0),
                          model_steps=jnp.int32(0))

  def reset(params, state: ImpactDMEState, first: base.Transition) -> ImpactDMEState:
    if cfg.reset_density:
      return init(params, None, first)
    base.require(first, NEEDS, NAME)
    return state.replace(phi=features(params, first), step=jnp.int32(0))

  def nll(density, buckets):
    lp = nnx.merge(den_def, density).log_probs(buckets)
    return -jnp.mean(lp), lp

  def step(params, state: ImpactDMEState, tr: base.Transition):
    base.require(tr, NEEDS, NAME)
    buckets = grey_buckets(tr.rgb, cfg.density.image_size, cfg.density.num_buckets)
    (loss, lp_before), grads = jax.value_and_grad(nll, has_aux=True)(state.density, buckets)
    updates, opt_state = tx.update(grads, state.opt_state, state.density)
    density = optax.apply_updates(state.density, updates)
    _, lp_after = nll(density, buckets)
    # Per-pixel differences first: the totals are ~1e4 nats, their difference ~1e-2.
    pg = jnp.sum(lp_after - lp_before)
    steps = state.step + 1
    model_steps = state.model_steps + 1
    n = steps if cfg.count_step == "episode" else model_steps
    scale = count_scale(pg, n, cfg.c)
    phi = features(params, tr)
    impact = encoders.feature_distance(phi, state.phi, cfg.distance)
    reward = impact * scale
    metrics = {NAME: reward, f"{NAME}/impact": impact, f"{NAME}/prediction_gain": pg,
               f"{NAME}/count_scale": scale,
               f"{NAME}/pseudo_count": jnp.minimum(pseudo_count(pg, n, cfg.c), COUNT_LOG_CAP),
               f"{NAME}/density_nll": loss}
    state = ImpactDMEState(density=density, opt_state=opt_state, phi=phi, step=steps,
                           model_steps=model_steps)
    return reward, state, metrics

  return base.Reward(name=NAME, config=cfg, needs=NEEDS, init_learner=init_learner,
                     init=init, reset=reset, step=step, update=None)
