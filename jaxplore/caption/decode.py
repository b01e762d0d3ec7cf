"""Jitted caption decoding: greedy, sampling (for SCST) and beam search.

Each function encodes the image once, prefills the decoder cache (cross-attention K/V of the
memory; empty self-attention K/V), then runs one-token `extend` steps inside a
`lax.while_loop` that stops when every sequence has emitted [EOS] or `max_len` tokens exist
(big_vision's PaliGemma decode: jitted prefill + jitted extend step). The model enters as
(graphdef, state) and is merged inside the trace, so only pytrees cross `jit`.

Output convention: tokens int32 [B, max_len] *without* the leading [BOS]; the first [EOS]
is kept and every position after it is [PAD] (0).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.caption.captioner import Captioner, DecodeCache

_NEG = -1e9  # a finite "−inf": keeps top_k and sums free of NaNs


def _prefill(model: Captioner, features, mask, boxes, max_len, repeat: int = 1):
  memory, mem_mask = model.encode(features, mask, boxes)
  if repeat > 1:  # beams / samples share their image's memory
    memory = jnp.repeat(memory, repeat, axis=0)
    mem_mask = jnp.repeat(mem_mask, repeat, axis=0)
  return model.prefill(memory, mem_mask, max_len)


def _check_len(model: Captioner, max_len: int):
  if max_len > model.cfg.max_len:
    raise ValueError(f"max_len {max_len} exceeds the positional table {model.cfg.max_len}")


def _ban(logits, prev, banned):
  """logits [..., V] with the tokens `banned` after `prev` set to _NEG.

  banned: bool [B, V, V] (previous token, next token) or None; prev: int32 [B] or [B, K]
  (the rows of logits: [B, V] or [B, K, V]).
  """
  if banned is None:
    return logits
  rows = jnp.take_along_axis(banned, prev.reshape(prev.shape[0], -1, 1), axis=1)
  return jnp.where(rows.reshape(logits.shape), _NEG, logits)


def _autoregress(model: Captioner, cache: DecodeCache, max_len: int, choose, key,
                 banned=None):
  """Shared loop of greedy and sampling; choose(logits [B, V], key) → int32 [B]."""
  cfg = model.cfg
  b = cache.mem_mask.shape[0]

  def cond(c):
    t, _, _, _, done, _, _ = c
    return (t < max_len) & ~jnp.all(done)

  def body(c):
    t, token, cache, out, done, logp, key = c
    key, sub = jax.random.split(key)
    logits, cache = model.extend(token, t, cache)
    logits = _ban(logits, token, banned)
    nxt = choose(logits, sub)
    lp = jnp.take_along_axis(jax.nn.log_softmax(logits), nxt[:, None], axis=1)[:, 0]
    nxt = jnp.where(done, cfg.pad_id, nxt)
    logp = logp + jnp.where(done, 0.0, lp)
    out = jax.lax.dynamic_update_slice_in_dim(out, nxt[:, None], t, axis=1)
    done = done | (nxt == cfg.eos_id)
    return t + 1, nxt, cache, out, done, logp, key

  init = (jnp.int32(0), jnp.full((b,), cfg.bos_id, jnp.int32), cache,
          jnp.full((b, max_len), cfg.pad_id, jnp.int32), jnp.zeros((b,), bool),
          jnp.zeros((b,), jnp.float32), key)
  _, _, _, out, _, logp, _ = jax.lax.while_loop(cond, body, init)
  return out, logp


@functools.partial(jax.jit, static_argnums=0, static_argnames=("max_len",))
def greedy_decode(graphdef, state, features, mask=None, boxes=None, banned=None, *,
                  max_len: int):
  """Greedy decoding.

  Args:
    graphdef, state: `nnx.split` of a `Captioner`.
    features: float [B, N, F]; mask: bool [B, N] or None; boxes: float [B, N, 4] or None.
    banned: bool [B, V, V] or None: token j may not follow token i where banned[b, i, j]
      (the first token follows [BOS]); `caption.grounded.banned_bigrams`.
    max_len: most generated tokens (≤ cfg.max_len).

  Returns:
    (tokens int32 [B, max_len], sum of log-probabilities float32 [B]).
  """
  model = nnx.merge(graphdef, state)
  _check_len(model, max_len)
  cache = _prefill(model, features, mask, boxes, max_len)
  choose = lambda logits, key: jnp.argmax(logits, axis=-1).astype(jnp.int32)
  return _autoregress(model, cache, max_len, choose, jax.random.key(0), banned)


@functools.partial(jax.jit, static_argnums=0,
                   static_argnames=("max_len", "num_samples", "temperature"))
def sample_decode(graphdef, state, features, key, mask=None, boxes=None, *, max_len: int,
                  num_samples: int = 5, temperature: float = 1.0):
  """Multinomial sampling, `num_samples` captions per image (SCST's exploration).

  Returns:
    (tokens int32 [B·K, max_len], log-probabilities float32 [B·K]); rows b·K .. b·K + K − 1
    belong to image b.
  """
  model = nnx.merge(graphdef, state)
  _check_len(model, max_len)
  cache = _prefill(model, features, mask, boxes, max_len, repeat=num_samples)
  choose = lambda logits, k: jax.random.categorical(k, logits / temperature).astype(jnp.int32)
  return _autoregress(model, cache, max_len, choose, key)


@functools.partial(jax.jit, static_argnums=0,
                   static_argnames=("max_len", "beam_size", "length_penalty"))
def beam_search(graphdef, state, features, mask=None, boxes=None, banned=None, *,
                max_len: int, beam_size: int = 3, length_penalty: float = 0.0):
  """Beam search with a KV cache.

  A finished beam can only be extended by [PAD] at log-probability 0, so it keeps its score
  and competes with the open beams. The final choice maximises score / length^α
  (α = `length_penalty`; 0 gives the plain sum of log-probabilities).

  Args:
    graphdef, state: `nnx.split` of a `Captioner`.
    features: float [B, N, F]; mask: bool [B, N] or None; boxes: float [B, N, 4] or None.
    banned: bool [B, V, V] or None, as in `greedy_decode` (every beam of image b).
    max_len: most generated tokens; beam_size: K.

  Returns:
    (best tokens int32 [B, max_len], best scores float32 [B],
     all beams int32 [B, K, max_len], their scores float32 [B, K]), beams sorted best first.
  """
  model = nnx.merge(graphdef, state)
  _check_len(model, max_len)
  cfg = model.cfg
  k = beam_size
  b = features.shape[0]
  cache = _prefill(model, features, mask, boxes, max_len, repeat=k)
  v = cfg.vocab_size
  # Only beam 0 is live at the start, so the K beams don't start as K copies of one.
  scores = jnp.tile(jnp.array([0.0] + [_NEG] * (k - 1), jnp.float32), (b, 1))
  pad_row = jnp.full((v,), _NEG).at[cfg.pad_id].set(0.0)

  def cond(c):
    t, _, _, _, _, done = c
    return (t < max_len) & ~jnp.all(done)

  def body(c):
    t, token, cache, out, scores, done = c
    logits, cache = model.extend(token.reshape(b * k), t, cache)
    logp = _ban(jax.nn.log_softmax(logits).reshape(b, k, v), token, banned)
    logp = jnp.where(done[..., None], pad_row, logp)
    cand = (scores[..., None] + logp).reshape(b, k * v)
    scores, idx = jax.lax.top_k(cand, k)                    # [B, K]
    src, tok = idx // v, (idx % v).astype(jnp.int32)
    out = jnp.take_along_axis(out, src[..., None], axis=1)
    out = jax.lax.dynamic_update_slice_in_dim(out, tok[..., None], t, axis=2)
    done = jnp.take_along_axis(done, src, axis=1) | (tok == cfg.eos_id)
    # Reorder the self-attention cache to follow the surviving beams; the cross K/V are the
    # same for all beams of an image, so they need no gather.
    flat = (jnp.arange(b)[:, None] * k + src).reshape(-1)
    cache = cache._replace(self_k=cache.self_k[:, flat], self_v=cache.self_v[:, flat])
    return t + 1, tok, cache, out, scores, done

  init = (jnp.int32(0), jnp.full((b, k), cfg.bos_id, jnp.int32), cache,
          jnp.full((b, k, max_len), cfg.pad_id, jnp.int32), scores, jnp.zeros((b, k), bool))
  _, _, _, out, scores, _ = jax.lax.while_loop(cond, body, init)
  lengths = jnp.sum(out != cfg.pad_id, axis=-1).astype(jnp.float32)
  ranked = scores / jnp.maximum(lengths, 1.0) ** length_penalty
  order = jnp.argsort(-ranked, axis=1)
  out = jnp.take_along_axis(out, order[..., None], axis=1)
  scores = jnp.take_along_axis(scores, order, axis=1)
  return out[:, 0], scores[:, 0], out, scores


@functools.partial(jax.jit, static_argnums=0, static_argnames=("candidates",))
def candidate_scores(graphdef, state, features, tokens, mask=None, boxes=None, *,
                     candidates: int):
  """The captioner's mean log-probability per token of given captions (teacher forcing).

  Args:
    graphdef, state: `nnx.split` of a `Captioner`.
    features: float [B, N, F]; mask, boxes: as `greedy_decode`.
    tokens: int32 [B·C, T] captions in decode's output convention (no [BOS]; [EOS] then
      [PAD]); rows b·C .. b·C + C − 1 belong to image b.
    candidates: C.

  Returns:
    float32 [B, C]: Σ_t log p(w_t | w_<t, image) / #tokens, [EOS] included; comparable
    across caption lengths (the sum would favour the shortest).
  """
  model = nnx.merge(graphdef, state)
  memory, mem_mask = model.encode(features, mask, boxes)
  memory = jnp.repeat(memory, candidates, axis=0)
  mem_mask = jnp.repeat(mem_mask, candidates, axis=0)
  bos = jnp.full((tokens.shape[0], 1), model.cfg.bos_id, jnp.int32)
  logits = model.decode(jnp.concatenate([bos, tokens[:, :-1]], axis=1), memory, mem_mask)
  lp = jnp.take_along_axis(jax.nn.log_softmax(logits.astype(jnp.float32)),
                           tokens[..., None], axis=-1)[..., 0]
  w = (tokens != model.cfg.pad_id).astype(jnp.float32)
  mean = jnp.sum(lp * w, axis=1) / jnp.maximum(jnp.sum(w, axis=1), 1.0)
  return mean.reshape(-1, candidates)
