"""The paper's captioner: CLIP features → Transformer encoder → Transformer decoder.

Encoder (3 layers): bi-directional multi-head self-attention over the visual descriptors
V = [v_1..v_N], ṽ_i = MSA(v_i, V). Decoder (l layers): masked self-attention over the caption
prefix, cross-attention to Ṽ, feed-forward (MSCA in the paper, Sec. III-B). Sizes (paper,
"Captioner"): Tiny l=3, d=384, h=6; Small 6/512/8; Base 12/768/12; the encoder has 3
layers in all three.

Two input kinds share the same network:
  * "grid":   CLIP grid features [B, N, F] (all valid);
  * "region": per-object region features [B, R, F] with a validity mask [B, R] (and optional
    normalised boxes [B, R, 4], embedded and added), the paper's Tiny region-based row.

Layers are pre-LN (LayerNorm inside the residual branch) because it trains stably with LAMB
and large batches without the post-LN warm-up sensitivity. Output logits use the token
embedding matrix (weight tying, Press & Wolf 2017), as most COCO captioners do.

The decoder can run in two ways with identical maths:
  * `decode(tokens, memory)`: all positions at once with a causal mask (training);
  * `prefill(memory)` then `extend(token, t, cache)`: one token per call with a KV cache of
    the self-attention and the cross-attention K/V computed once (decoding; big_vision's
    PaliGemma prefill/extend pattern). The cache is a plain pytree (`DecodeCache`), passed in
    and returned, so the module stays pure.
"""
from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.caption.tokenizer import BOS_ID, EOS_ID, PAD_ID

SIZES = {"tiny": (3, 384, 6), "small": (6, 512, 8), "base": (12, 768, 12)}


@dataclasses.dataclass(frozen=True)
class CaptionerConfig:
  """Captioner hyper-parameters.

  vocab_size: tokenizer size (specials [PAD]=0, [BOS]=1, [EOS]=2 included).
  feature_dim: F, the width of the visual features (CLIP grid or region features).
  d_model, num_heads, dec_layers, enc_layers: see module docstring.
  mlp_ratio: feed-forward width / d_model.
  max_len: most tokens a caption may have, [BOS] included (positional table size).
  kind: "grid" or "region".
  dtype: compute dtype of the layers ("bfloat16" on GPU); parameters stay float32, and the
    attention logits, the LayerNorm statistics and the output logits are float32 either way.
  """
  vocab_size: int
  feature_dim: int
  d_model: int = 384
  num_heads: int = 6
  dec_layers: int = 3
  enc_layers: int = 3
  mlp_ratio: int = 4
  max_len: int = 24
  kind: Literal["grid", "region"] = "grid"
  layer_norm_eps: float = 1e-6
  bos_id: int = BOS_ID
  eos_id: int = EOS_ID
  pad_id: int = PAD_ID
  dtype: Literal["float32", "bfloat16"] = "float32"


def captioner_config(size: Literal["tiny", "small", "base"], vocab_size: int,
                     feature_dim: int, **overrides) -> CaptionerConfig:
  """The paper's Tiny / Small / Base presets (decoder layers, d, heads; encoder 3 layers)."""
  layers, d, h = SIZES[size]
  return CaptionerConfig(vocab_size=vocab_size, feature_dim=feature_dim, d_model=d,
                         num_heads=h, dec_layers=layers, **overrides)


class DecodeCache(NamedTuple):
  """Decoder state for one-token steps.

  self_k, self_v: float [layers, B, T, H, Dh] keys/values of positions < t (T = max_len).
  cross_k, cross_v: float [layers, B, N, H, Dh] projections of the encoder memory.
  mem_mask: bool [B, N] valid memory slots.
  """
  self_k: jax.Array
  self_v: jax.Array
  cross_k: jax.Array
  cross_v: jax.Array
  mem_mask: jax.Array


class MHA(nnx.Module):
  """Multi-head attention split into K/V projection and attention, for caching."""

  def __init__(self, d: int, heads: int, rngs: nnx.Rngs, dtype=None):
    self.heads = heads
    self.q = nnx.Linear(d, d, dtype=dtype, rngs=rngs)
    self.k = nnx.Linear(d, d, dtype=dtype, rngs=rngs)
    self.v = nnx.Linear(d, d, dtype=dtype, rngs=rngs)
    self.o = nnx.Linear(d, d, dtype=dtype, rngs=rngs)

  def _split(self, x):
    b, t, d = x.shape
    return x.reshape(b, t, self.heads, d // self.heads)

  def kv(self, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """y [B, T, D] → keys, values [B, T, H, Dh]."""
    return self._split(self.k(y)), self._split(self.v(y))

  def attend(self, x: jax.Array, k: jax.Array, v: jax.Array, mask: jax.Array | None):
    """x [B, Tq, D] queries over k, v [B, Tk, H, Dh]; mask bool [B|1, 1|H, Tq, Tk]."""
    q = self._split(self.q(x))
    q = q * (q.shape[-1] ** -0.5)
    logits = jnp.einsum("bqhd,bkhd->bhqk", q, k).astype(jnp.float32)
    if mask is not None:
      logits = jnp.where(mask, logits, -1e9)
    w = jax.nn.softmax(logits, axis=-1).astype(x.dtype)
    out = jnp.einsum("bhqk,bkhd->bqhd", w, v)
    return self.o(out.reshape(x.shape))

  def __call__(self, x, y, mask=None):
    k, v = self.kv(y)
    return self.attend(x, k, v, mask)


class FeedForward(nnx.Module):
  def __init__(self, d: int, hidden: int, rngs: nnx.Rngs, dtype=None):
    self.fc1 = nnx.Linear(d, hidden, dtype=dtype, rngs=rngs)
    self.fc2 = nnx.Linear(hidden, d, dtype=dtype, rngs=rngs)

  def __call__(self, x):
    return self.fc2(jax.nn.gelu(self.fc1(x)))


def _ln(cfg: CaptionerConfig, rngs):
  return nnx.LayerNorm(cfg.d_model, epsilon=cfg.layer_norm_eps, dtype=jnp.dtype(cfg.dtype),
                       rngs=rngs)


class EncoderLayer(nnx.Module):
  def __init__(self, cfg: CaptionerConfig, rngs: nnx.Rngs):
    self.ln1, self.ln2 = _ln(cfg, rngs), _ln(cfg, rngs)
    self.attn = MHA(cfg.d_model, cfg.num_heads, rngs, jnp.dtype(cfg.dtype))
    self.ff = FeedForward(cfg.d_model, cfg.mlp_ratio * cfg.d_model, rngs,
                          jnp.dtype(cfg.dtype))

  def __call__(self, x, mask):
    h = self.ln1(x)
    x = x + self.attn(h, h, mask)
    return x + self.ff(self.ln2(x))


class DecoderLayer(nnx.Module):
  def __init__(self, cfg: CaptionerConfig, rngs: nnx.Rngs):
    self.ln1, self.ln2, self.ln3 = _ln(cfg, rngs), _ln(cfg, rngs), _ln(cfg, rngs)
    self.self_attn = MHA(cfg.d_model, cfg.num_heads, rngs, jnp.dtype(cfg.dtype))
    self.cross_attn = MHA(cfg.d_model, cfg.num_heads, rngs, jnp.dtype(cfg.dtype))
    self.ff = FeedForward(cfg.d_model, cfg.mlp_ratio * cfg.d_model, rngs,
                          jnp.dtype(cfg.dtype))

  def __call__(self, x, self_k, self_v, self_mask, cross_k, cross_v, cross_mask):
    x = x + self.self_attn.attend(self.ln1(x), self_k, self_v, self_mask)
    x = x + self.cross_attn.attend(self.ln2(x), cross_k, cross_v, cross_mask)
    return x + self.ff(self.ln3(x))


class Captioner(nnx.Module):
  """Encoder–decoder captioner over visual features (grid or regions)."""

  def __init__(self, cfg: CaptionerConfig, rngs: nnx.Rngs):
    self.cfg = cfg
    d = cfg.d_model
    dtype = jnp.dtype(cfg.dtype)
    self.visual_proj = nnx.Linear(cfg.feature_dim, d, dtype=dtype, rngs=rngs)
    self.visual_ln = _ln(cfg, rngs)
    if cfg.kind == "region":
      self.box_proj = nnx.Linear(4, d, dtype=dtype, rngs=rngs)
    self.enc_layers = nnx.List([EncoderLayer(cfg, rngs) for _ in range(cfg.enc_layers)])
    self.enc_ln = _ln(cfg, rngs)
    self.token_embed = nnx.Embed(cfg.vocab_size, d, dtype=dtype,
                                 embedding_init=nnx.initializers.normal(d ** -0.5), rngs=rngs)
    self.pos_embed = nnx.Embed(cfg.max_len, d,
                               embedding_init=nnx.initializers.normal(0.02), rngs=rngs)
    self.dec_layers = nnx.List([DecoderLayer(cfg, rngs) for _ in range(cfg.dec_layers)])
    self.dec_ln = _ln(cfg, rngs)

  # ------------------------------------------------------------------------- encoder
  def encode(self, features: jax.Array, mask: jax.Array | None = None,
             boxes: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Encodes visual features.

    Args:
      features: float [B, N, F] grid or region features.
      mask: bool [B, N], True for valid slots (None: all valid).
      boxes: float [B, N, 4] normalised (x0, y0, x1, y1) region boxes ("region" only).

    Returns:
      memory float [B, N, d] and its mask bool [B, N].
    """
    b, n, _ = features.shape
    if mask is None:
      mask = jnp.ones((b, n), bool)
    x = self.visual_ln(self.visual_proj(features))
    if self.cfg.kind == "region" and boxes is not None:
      x = x + self.box_proj(boxes)
    attn_mask = mask[:, None, None, :]
    for layer in self.enc_layers:
      x = layer(x, attn_mask)
    return self.enc_ln(x), mask

  # ------------------------------------------------------------------------- decoder
  def _logits(self, x):
    logits = self.token_embed.attend(self.dec_ln(x)).astype(jnp.float32)
    # [PAD] and [BOS] are never targets: remove them from the distribution everywhere, so
    # sampling/beam search can't emit them and training log-probs match decoding's.
    banned = (jnp.arange(self.cfg.vocab_size) == self.cfg.pad_id) | (
        jnp.arange(self.cfg.vocab_size) == self.cfg.bos_id)
    return jnp.where(banned, -1e9, logits)

  def decode(self, tokens: jax.Array, memory: jax.Array, mem_mask: jax.Array) -> jax.Array:
    """Teacher-forced decoder over whole sequences.

    Args:
      tokens: int32 [B, L] inputs ([BOS] w_1 .. ; L ≤ max_len).
      memory: float [B, N, d]; mem_mask: bool [B, N].

    Returns:
      float32 [B, L, V] next-token logits (position i predicts token i + 1).
    """
    b, l = tokens.shape
    x = self.token_embed(tokens)
    # The raw positional table is float32: cast it, so the residual stream keeps the
    # compute dtype (a no-op in float32).
    x = x + self.pos_embed.embedding[...][None, :l].astype(x.dtype)
    causal = jnp.tril(jnp.ones((l, l), bool))[None, None]
    cross = mem_mask[:, None, None, :]
    for layer in self.dec_layers:
      h = layer.ln1(x)
      k, v = layer.self_attn.kv(h)
      ck, cv = layer.cross_attn.kv(memory)
      x = layer(x, k, v, causal, ck, cv, cross)
    return self._logits(x)

  def __call__(self, features, tokens, mask=None, boxes=None):
    """Teacher-forced logits float32 [B, L, V] for features [B, N, F], tokens [B, L]."""
    memory, mem_mask = self.encode(features, mask, boxes)
    return self.decode(tokens, memory, mem_mask)

  def prefill(self, memory: jax.Array, mem_mask: jax.Array, max_len: int) -> DecodeCache:
    """Builds the decode cache: cross-attention K/V once, empty self-attention K/V.

    Args:
      memory: float [B, N, d]; mem_mask: bool [B, N].
      max_len: T, cache length (≤ cfg.max_len).
    """
    b = memory.shape[0]
    h = self.cfg.num_heads
    dh = self.cfg.d_model // h
    ck, cv = zip(*[layer.cross_attn.kv(memory) for layer in self.dec_layers])
    zeros = jnp.zeros((len(self.dec_layers), b, max_len, h, dh), memory.dtype)
    return DecodeCache(zeros, zeros, jnp.stack(ck), jnp.stack(cv), mem_mask)

  def extend(self, token: jax.Array, t: jax.Array, cache: DecodeCache):
    """One decoder step with the KV cache.

    Args:
      token: int32 [B] the token at position t.
      t: int32 scalar position (0 for [BOS]).
      cache: `DecodeCache` holding positions < t.

    Returns:
      (logits float32 [B, V] for position t + 1, cache with position t written).
    """
    x = self.token_embed(token)[:, None]
    x = x + jax.lax.dynamic_slice_in_dim(self.pos_embed.embedding[...], t, 1)[None].astype(
        x.dtype)
    max_len = cache.self_k.shape[2]
    # Keys at positions ≤ t are real; later slots are still zeros and must be masked.
    self_mask = (jnp.arange(max_len) <= t)[None, None, None, :]
    cross = cache.mem_mask[:, None, None, :]
    ks, vs = [], []
    for i, layer in enumerate(self.dec_layers):
      k_new, v_new = layer.self_attn.kv(layer.ln1(x))          # [B, 1, H, Dh]
      k = jax.lax.dynamic_update_slice_in_dim(cache.self_k[i], k_new, t, axis=1)
      v = jax.lax.dynamic_update_slice_in_dim(cache.self_v[i], v_new, t, axis=1)
      ks.append(k)
      vs.append(v)
      x = layer(x, k, v, self_mask, cache.cross_k[i], cache.cross_v[i], cross)
    cache = cache._replace(self_k=jnp.stack(ks), self_v=jnp.stack(vs))
    return self._logits(x)[:, 0], cache


def make_captioner(cfg: CaptionerConfig, seed: int = 0) -> Captioner:
  """A freshly initialised `Captioner` (split it once with `nnx.split` for the jitted API)."""
  return Captioner(cfg, nnx.Rngs(seed))


def tiny_test_config(vocab_size: int = 32, feature_dim: int = 16, **kw) -> CaptionerConfig:
  """A captioner small enough for CPU tests."""
  base = dict(d_model=32, num_heads=4, dec_layers=2, enc_layers=1, max_len=12)
  base.update(kw)
  return CaptionerConfig(vocab_size=vocab_size, feature_dim=feature_dim, **base)
