"""Captioner training: cross-entropy with LAMB + Noam schedule, then SCST with CIDEr-D.

Paper ("Captioner"): XE with LAMB (You et al. 2020), an inverse-square-root schedule with
6,000 warm-up iterations and batch 1,080; then self-critical sequence training (SCST, Rennie
et al., CVPR 2017) with Adam, lr 5e-6, batch 80, CIDEr reward.

Each step is one jitted function over pytrees: `xe_train_step(graphdef, tx, params,
opt_state, batch)` and `scst_train_step(graphdef, tx, params, opt_state, ...)`. SCST's reward
is computed on the host between the jitted sampler (`decode.sample_decode`) and the jitted
update, because CIDEr-D needs n-gram dictionaries (`cider.CiderD`); `scst_step` glues the
three phases and is *not* jittable as a whole, by design.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from jaxplore.caption import decode as decode_lib
from jaxplore.caption.cider import CiderD
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.caption.tokenizer import BOS_ID, EOS_ID, PAD_ID


# ---------------------------------------------------------------------------- schedules
def noam_schedule(d_model: int, warmup_steps: int = 6000, scale: float = 1.0
                  ) -> optax.Schedule:
  """Inverse-square-root ("Noam") learning-rate schedule.

  lr(s) = scale · d_model^-½ · min((s+1)^-½, (s+1) · warmup^-3/2): linear warm-up for
  `warmup_steps` steps, then decay ∝ 1/√s. Peak scale · (d_model · warmup)^-½ at
  s + 1 = warmup.

  References:
    Vaswani et al., "Attention Is All You Need", NeurIPS 2017, Eq. 3 (Sec. 5.3).
    The paper's captioner uses it with 6,000 warm-up iterations.

  Args:
    d_model: model width d.
    warmup_steps: warm-up length in optimiser steps.
    scale: multiplier on the whole curve.

  Returns:
    An optax schedule, step (int) → learning rate (float32).
  """
  def schedule(count):
    s = jnp.asarray(count, jnp.float32) + 1.0
    return scale * d_model ** -0.5 * jnp.minimum(s ** -0.5, s * warmup_steps ** -1.5)
  return schedule


@dataclasses.dataclass(frozen=True)
class XEConfig:
  """Cross-entropy phase. lr = noam(d_model, warmup) · lr_scale."""
  warmup_steps: int = 6000
  lr_scale: float = 1.0
  weight_decay: float = 0.0
  label_smoothing: float = 0.0
  grad_clip: float = 1.0


@dataclasses.dataclass(frozen=True)
class SCSTConfig:
  """SCST phase (paper: Adam, lr 5e-6, batch 80, CIDEr reward).

  baseline: "greedy" (Rennie et al. 2017: the greedy caption's reward) or "mean" (the mean
    reward of the image's *other* samples, Luo 2020 "A Better Variant of SCST").
  recall_weight, hallucination_weight: the grounding term of the reward
    (`grounded_reward_fn`); 0, 0 is the paper's CIDEr-D reward.
  """
  lr: float = 5e-6
  num_samples: int = 5
  baseline: Literal["greedy", "mean"] = "mean"
  max_len: int = 20
  temperature: float = 1.0
  grad_clip: float = 1.0
  recall_weight: float = 0.0
  hallucination_weight: float = 0.0


def make_xe_optimizer(cfg: XEConfig, d_model: int) -> optax.GradientTransformation:
  """LAMB (You et al., "Large Batch Optimization for Deep Learning", ICLR 2020) under the
  Noam schedule, with global-norm clipping."""
  sched = noam_schedule(d_model, cfg.warmup_steps, cfg.lr_scale)
  return optax.chain(optax.clip_by_global_norm(cfg.grad_clip),
                     optax.lamb(sched, weight_decay=cfg.weight_decay))


def make_scst_optimizer(cfg: SCSTConfig) -> optax.GradientTransformation:
  """Adam at a constant lr (5e-6 in the paper)."""
  return optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.lr))


class CaptionBatch(NamedTuple):
  """A training batch.

  features: float32 [B, N, F] visual features (CLIP grid or regions).
  tokens: int32 [B, L + 1] [BOS] w_1 .. w_n [EOS] [PAD]..; inputs are tokens[:, :-1],
    targets tokens[:, 1:] (L ≤ cfg.max_len).
  mask: bool [B, N] valid features, or None.
  boxes: float32 [B, N, 4] region boxes, or None.
  """
  features: jax.Array
  tokens: jax.Array
  mask: jax.Array | None = None
  boxes: jax.Array | None = None


# ------------------------------------------------------------------------ host data prep
def tokenize_references(captions: list[list[str]], tokenizer, max_len: int):
  """Flattens per-image references into XE training pairs.

  Args:
    captions: N lists of reference strings (`CaptionDataset.captions`).
    tokenizer: ours. max_len: L, the captioner's decoder length (cfg.max_len).

  Returns:
    (image_index int32 [M], tokens int32 [M, L + 1] = [BOS] .. [EOS] [PAD]..), M = Σ refs.
  """
  owner = np.array([i for i, caps in enumerate(captions) for _ in caps], np.int32)
  flat = [c for caps in captions for c in caps]
  return owner, tok_lib.encode_captions(tokenizer, flat, max_len + 1)


def reference_ids(keys, captions: list[list[str]], tokenizer) -> dict:
  """{key: [reference id lists without specials]}, the SCST CIDEr-D corpus.

  Args:
    keys: N image keys (e.g. `CaptionDataset.image_ids`); captions: N lists of strings.
  """
  out = {}
  for k, caps in zip(keys, captions):
    rows = tokenizer(list(caps), add_special_tokens=False)["input_ids"]
    out[k] = [[t for t in r if t not in (PAD_ID, BOS_ID, EOS_ID)] for r in rows]
  return out


# ----------------------------------------------------------------------------------- XE
def xe_loss(logits: jax.Array, targets: jax.Array, label_smoothing: float = 0.0):
  """Token-mean cross-entropy over non-[PAD] targets.

  Args:
    logits: float32 [B, L, V]; targets: int32 [B, L] (PAD = 0 ignored).
    label_smoothing: ε of Szegedy et al. 2016 (0 disables).

  Returns:
    (scalar loss, scalar number of target tokens).
  """
  v = logits.shape[-1]
  onehot = jax.nn.one_hot(targets, v)
  if label_smoothing:
    onehot = optax.smooth_labels(onehot, label_smoothing)
  nll = optax.softmax_cross_entropy(logits, onehot)
  w = (targets != PAD_ID).astype(jnp.float32)
  n = jnp.maximum(w.sum(), 1.0)
  return (nll * w).sum() / n, n


@functools.partial(jax.jit, static_argnums=(0, 1), static_argnames=("label_smoothing",),
                   donate_argnums=(2, 3))
def xe_train_step(graphdef, tx, params, opt_state, batch: CaptionBatch,
                  label_smoothing: float = 0.0):
  """One teacher-forced cross-entropy step.

  Args:
    graphdef: the captioner's graph (static). tx: its optimiser (static).
    params: nnx.State of the captioner (donated). opt_state: tx state (donated).
    batch: `CaptionBatch`.

  Returns:
    (params, opt_state, metrics {"loss", "grad_norm", "tokens"}).
  """
  def loss_fn(p):
    model = nnx.merge(graphdef, p)
    logits = model(batch.features, batch.tokens[:, :-1], batch.mask, batch.boxes)
    return xe_loss(logits, batch.tokens[:, 1:], label_smoothing)

  (loss, n), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
  updates, opt_state = tx.update(grads, opt_state, params)
  params = optax.apply_updates(params, updates)
  return params, opt_state, {"loss": loss, "grad_norm": optax.tree.norm(grads),
                             "tokens": n}


@functools.partial(jax.jit, static_argnums=0)
def xe_eval_loss(graphdef, params, batch: CaptionBatch):
  """Validation cross-entropy, scalar float32."""
  model = nnx.merge(graphdef, params)
  logits = model(batch.features, batch.tokens[:, :-1], batch.mask, batch.boxes)
  return xe_loss(logits, batch.tokens[:, 1:])[0]


# --------------------------------------------------------------------------------- SCST
def sequence_logprobs(model, features, samples, mask=None, boxes=None, repeat: int = 1):
  """Sum of log p(w_t | w_<t, V) over each sampled caption, its [EOS] included.

  Args:
    model: a merged `Captioner`.
    features: float [B, N, F]; samples: int32 [B·K, T] (decode's output convention).
    repeat: K, samples per image.

  Returns:
    (log-probs float32 [B·K, T] per token (0 after [EOS]), token mask float32 [B·K, T]).
  """
  memory, mem_mask = model.encode(features, mask, boxes)
  memory = jnp.repeat(memory, repeat, axis=0)
  mem_mask = jnp.repeat(mem_mask, repeat, axis=0)
  bos = jnp.full((samples.shape[0], 1), model.cfg.bos_id, jnp.int32)
  inputs = jnp.concatenate([bos, samples[:, :-1]], axis=1)
  logits = model.decode(inputs, memory, mem_mask)
  lp = jnp.take_along_axis(jax.nn.log_softmax(logits), samples[..., None], axis=-1)[..., 0]
  w = (samples != model.cfg.pad_id).astype(jnp.float32)
  return lp * w, w


@functools.partial(jax.jit, static_argnums=(0, 1), static_argnames=("num_samples",),
                   donate_argnums=(2, 3))
def scst_train_step(graphdef, tx, params, opt_state, features, samples, advantages,
                    mask=None, boxes=None, *, num_samples: int):
  """One SCST policy-gradient update (Rennie et al. 2017, Eq. 9).

  loss = −Σ_{i,t} A_i · log p(w^i_t) / Σ_{i,t} 1, A_i = r(w^i) − b_i (the token-mean
  normalisation of self-critical.pytorch, so the lr is independent of caption length).

  Args:
    graphdef, tx: static. params, opt_state: donated.
    features: float [B, N, F]; samples: int32 [B·K, T]; advantages: float32 [B·K].
    num_samples: K (static).

  Returns:
    (params, opt_state, metrics {"loss", "grad_norm"}).
  """
  def loss_fn(p):
    model = nnx.merge(graphdef, p)
    lp, w = sequence_logprobs(model, features, samples, mask, boxes, num_samples)
    return -(advantages[:, None] * lp).sum() / jnp.maximum(w.sum(), 1.0)

  loss, grads = jax.value_and_grad(loss_fn)(params)
  updates, opt_state = tx.update(grads, opt_state, params)
  params = optax.apply_updates(params, updates)
  return params, opt_state, {"loss": loss, "grad_norm": optax.tree.norm(grads)}


def strip_tokens(rows) -> list[list[int]]:
  """Token rows → id lists up to (excluding) the first [EOS]; [PAD]s dropped."""
  out = []
  for r in np.asarray(rows).tolist():
    if EOS_ID in r:
      r = r[:r.index(EOS_ID)]
    out.append([t for t in r if t != PAD_ID])
  return out


def cider_reward_fn(references: dict) -> Callable:
  """A reward function over token ids with df from the training references.

  Args:
    references: {image_key: [reference id sequences]} (ids without [BOS]/[EOS]/[PAD]) or
      {image_key: [whitespace-tokenised strings]} if the reward is to be on words.

  Returns:
    reward(keys [M], token rows int [M, T]) → float64 [M] CIDEr-D.

  CIDEr-D over sub-word ids equals CIDEr-D over words whenever every word is one token
  (true for most of a WordPiece vocabulary trained on the captions themselves).
  """
  scorer = CiderD(references)

  def reward(keys, rows):
    return scorer.batch_scores(list(keys), strip_tokens(rows))
  return reward


def grounded_reward_fn(cider_reward: Callable, tokenizer, truths: dict,
                       recall_weight: float = 0.0, hallucination_weight: float = 0.0
                       ) -> Callable:
  """CIDEr-D plus a grounding term from each view's ground truth (the SCST reward).

  r(w) = CIDEr-D(w) + recall_weight · |relevant ∩ named| / max(1, |relevant|)
         − hallucination_weight · |named − visible|,

  named = the catalog categories the decoded caption names (`describe.mentioned`, the
  describer's synonym table). A term that is the same for every sample of an image (a view
  with no relevant object) cancels in the self-critical advantage.

  Args:
    cider_reward: reward(keys, rows) -> float64 [M] CIDEr-D (`cider_reward_fn`).
    tokenizer: ours (decodes the sampled ids).
    truths: {key: (visible categories, relevant categories)} (frozensets of names).
    recall_weight, hallucination_weight: >= 0; both 0 is plain CIDEr-D.

  Returns:
    reward(keys [M], token rows int [M, T]) -> float64 [M].
  """
  from jaxplore.caption import describe

  if recall_weight < 0 or hallucination_weight < 0:
    raise ValueError(f"recall_weight={recall_weight} and hallucination_weight="
                     f"{hallucination_weight} must be >= 0")
  if not (recall_weight or hallucination_weight):
    return cider_reward

  def reward(keys, rows):
    r = np.asarray(cider_reward(keys, rows), np.float64)
    texts = tok_lib.decode_ids(tokenizer, np.asarray(rows))
    g = np.zeros(len(texts))
    for i, (k, text) in enumerate(zip(keys, texts)):
      visible, relevant = truths[k]
      named = describe.mentioned(text)[0]
      g[i] = (recall_weight * len(relevant & named) / max(1, len(relevant))
              - hallucination_weight * len(named - visible))
    return r + g
  return reward


def scst_advantages(rewards: np.ndarray, num_samples: int,
                    baseline: Literal["greedy", "mean"],
                    greedy_rewards: np.ndarray | None = None) -> np.ndarray:
  """A = r − b per sample.

  Args:
    rewards: float [B·K] sample rewards (K consecutive rows per image).
    baseline: "greedy" needs greedy_rewards float [B]; "mean" uses the mean of the *other*
      K − 1 samples of the image (needs K ≥ 2).

  Returns:
    float32 [B·K].
  """
  r = np.asarray(rewards, np.float64).reshape(-1, num_samples)
  if baseline == "greedy":
    b = np.asarray(greedy_rewards, np.float64)[:, None]
  elif baseline == "mean":
    if num_samples < 2:
      raise ValueError("the 'mean' baseline needs num_samples ≥ 2")
    b = (r.sum(1, keepdims=True) - r) / (num_samples - 1)
  else:
    raise ValueError(f"unknown SCST baseline {baseline!r}")
  return (r - b).reshape(-1).astype(np.float32)


def scst_step(graphdef, tx, params, opt_state, features, keys, reward_fn, key,
              cfg: SCSTConfig, mask=None, boxes=None):
  """Host glue for one SCST iteration: sample (jit) → CIDEr-D (host) → update (jit).

  Not jittable: the reward is n-gram counting on the host.

  Args:
    keys: B image keys for `reward_fn`; key: PRNG key.

  Returns:
    (params, opt_state, metrics {"loss", "grad_norm", "reward", "baseline_reward"}).
  """
  k = cfg.num_samples
  samples, _ = decode_lib.sample_decode(graphdef, params, features, key, mask, boxes,
                                        max_len=cfg.max_len, num_samples=k,
                                        temperature=cfg.temperature)
  rep_keys = [kk for kk in keys for _ in range(k)]
  rewards = reward_fn(rep_keys, np.asarray(samples))
  greedy_r = None
  if cfg.baseline == "greedy":
    greedy, _ = decode_lib.greedy_decode(graphdef, params, features, mask, boxes,
                                         max_len=cfg.max_len)
    greedy_r = reward_fn(list(keys), np.asarray(greedy))
  adv = scst_advantages(rewards, k, cfg.baseline, greedy_r)
  params, opt_state, m = scst_train_step(graphdef, tx, params, opt_state, features, samples,
                                         jnp.asarray(adv), mask, boxes, num_samples=k)
  m = dict(m, reward=float(np.mean(rewards)))
  if not np.isfinite(float(m["loss"])):  # host-side anyway: fail loudly, as big_vision does
    raise FloatingPointError(f"SCST loss is {float(m['loss'])}")
  if greedy_r is not None:
    m["baseline_reward"] = float(np.mean(greedy_r))
  return params, opt_state, m
