"""CLIP (Radford et al., "Learning Transferable Visual Models From Natural Language
Supervision", ICML 2021) in Flax NNX: ViT and modified-ResNet image towers, a causal text
transformer, the symmetric contrastive loss, a jitted train step and retrieval recall@k.

The ViT variant mirrors Hugging Face's `CLIPModel` attribute by attribute (vision_model /
text_model / visual_projection / text_projection / logit_scale, `pre_layrnorm` spelling
included) so `load_hf_clip` maps a transformers checkpoint onto it by name; the maths are
HF's: pre-LN residual blocks, quick_gelu MLPs, attention scale head_dim^-1/2, a LayerNorm
*before* the vision encoder (`pre_layrnorm`) and one after it on the [CLS] token only
(`post_layernorm`), text pooled at the first [EOS] (or, for configs with eos_token_id == 2,
HF's legacy argmax-of-ids rule).

The ResNet variant is CLIP's "modified ResNet" (3-conv stem, anti-aliased strided
bottlenecks with average pooling, attention pooling with the mean token as query). It has no
HF counterpart; its last conv feature map is what the activation speaker policy reads.

Images are NHWC float32, normalised with CLIP's mean/std (`jaxplore.caption.data`).
Used functionally: `graphdef, state = nnx.split(model)` once, `nnx.merge` inside jit.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx


# --------------------------------------------------------------------------------- configs
@dataclasses.dataclass(frozen=True)
class VisionConfig:
  """Image tower.

  kind: "vit" (HF-compatible) or "resnet" (CLIP's modified ResNet).
  ViT: hidden_size, intermediate_size, num_layers, num_heads, patch_size.
  ResNet: width (stem width; the last stage has width·32 channels), resnet_layers (blocks per
  stage), attn_heads (heads of the attention pool).
  """
  kind: Literal["vit", "resnet"] = "vit"
  image_size: int = 224
  hidden_size: int = 768
  intermediate_size: int = 3072
  num_layers: int = 12
  num_heads: int = 12
  patch_size: int = 32
  layer_norm_eps: float = 1e-5
  width: int = 64
  resnet_layers: tuple[int, ...] = (3, 4, 6, 3)
  attn_heads: int = 32


@dataclasses.dataclass(frozen=True)
class TextConfig:
  """Causal text transformer; eos_token_id picks the pooled position."""
  vocab_size: int = 49408
  hidden_size: int = 512
  intermediate_size: int = 2048
  num_layers: int = 12
  num_heads: int = 8
  max_position_embeddings: int = 77
  layer_norm_eps: float = 1e-5
  eos_token_id: int = 2
  # "eos": first position of eos_token_id; "argmax": HF's legacy rule (eos_token_id == 2 in
  # an HF config means "the EOS is the largest id", true of OpenAI's vocabulary only).
  pooling: Literal["eos", "argmax"] = "eos"


@dataclasses.dataclass(frozen=True)
class CLIPConfig:
  """CLIP sizes and its temperature.

  object_classes, room_classes: sizes of the supervised head on the grid tokens
    (`CLIP.object_logits`, trained by `supervised_loss` from the views' ground truth); 0, 0
    builds none.
  logit_scale_max: the cap on exp(logit_scale) in the forward pass, or None for none. CLIP
    (Radford et al. 2021, Sec. 2.5) clips the learned temperature at 100 to keep training
    stable, so our from-scratch runs keep 100; Hugging Face's `CLIPModel` applies no cap, so
    `config_from_hf` sets None and a loaded checkpoint's logits match transformers' whatever
    its logit_scale (OpenAI's released weights sit exactly at log 100).
  """
  vision: VisionConfig = VisionConfig()
  text: TextConfig = TextConfig()
  projection_dim: int = 512
  logit_scale_init: float = 2.6592  # log(1/0.07), CLIP's initial temperature
  logit_scale_max: float | None = 100.0
  # Outputs of the optional ground-truth head on the grid tokens (`CLIP.object_logits`):
  # object categories then room types; 0 builds no head (HF checkpoints, plain CLIP).
  object_classes: int = 0
  room_classes: int = 0


def tiny_config(kind: Literal["vit", "resnet"] = "vit", vocab_size: int = 64,
                image_size: int = 32) -> CLIPConfig:
  """A CLIP small enough for CPU tests (~100k parameters)."""
  return CLIPConfig(
      vision=VisionConfig(kind=kind, image_size=image_size, hidden_size=32,
                          intermediate_size=64, num_layers=2, num_heads=4, patch_size=8,
                          width=8, resnet_layers=(1, 1, 1), attn_heads=4),
      text=TextConfig(vocab_size=vocab_size, hidden_size=32, intermediate_size=64,
                      num_layers=2, num_heads=4, max_position_embeddings=16),
      projection_dim=24)


# ------------------------------------------------------------------------------ blocks
def quick_gelu(x: jax.Array) -> jax.Array:
  """x·σ(1.702x), OpenAI CLIP's GELU approximation (HF `quick_gelu`)."""
  return x * jax.nn.sigmoid(1.702 * x)


def _layer_norm(d: int, eps: float, rngs: nnx.Rngs) -> nnx.LayerNorm:
  # Two-pass variance, as PyTorch computes it: the HF parity test is at 1e-4.
  return nnx.LayerNorm(d, epsilon=eps, use_fast_variance=False, rngs=rngs)


class Attention(nnx.Module):
  """Multi-head attention with HF CLIP's q/k/v/out projections (all with bias)."""

  def __init__(self, d: int, heads: int, rngs: nnx.Rngs):
    self.heads = heads
    self.q_proj = nnx.Linear(d, d, rngs=rngs)
    self.k_proj = nnx.Linear(d, d, rngs=rngs)
    self.v_proj = nnx.Linear(d, d, rngs=rngs)
    self.out_proj = nnx.Linear(d, d, rngs=rngs)

  def __call__(self, x: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """x: float [B, T, D]; mask: bool broadcastable to [B, H, T, T] (True = attend)."""
    b, t, d = x.shape
    h = self.heads
    split = lambda y: y.reshape(b, t, h, d // h)
    q = split(self.q_proj(x)) * (d // h) ** -0.5
    k, v = split(self.k_proj(x)), split(self.v_proj(x))
    logits = jnp.einsum("bqhd,bkhd->bhqk", q, k)
    if mask is not None:
      logits = jnp.where(mask, logits, jnp.finfo(logits.dtype).min)
    w = jax.nn.softmax(logits.astype(jnp.float32), axis=-1).astype(x.dtype)
    return self.out_proj(jnp.einsum("bhqk,bkhd->bqhd", w, v).reshape(b, t, d))


class MLP(nnx.Module):
  def __init__(self, d: int, hidden: int, rngs: nnx.Rngs):
    self.fc1 = nnx.Linear(d, hidden, rngs=rngs)
    self.fc2 = nnx.Linear(hidden, d, rngs=rngs)

  def __call__(self, x):
    return self.fc2(quick_gelu(self.fc1(x)))


class EncoderLayer(nnx.Module):
  """Pre-LN block: x + attn(ln1(x)), then x + mlp(ln2(x)) (HF `CLIPEncoderLayer`)."""

  def __init__(self, d: int, hidden: int, heads: int, eps: float, rngs: nnx.Rngs):
    self.self_attn = Attention(d, heads, rngs)
    self.layer_norm1 = _layer_norm(d, eps, rngs)
    self.mlp = MLP(d, hidden, rngs)
    self.layer_norm2 = _layer_norm(d, eps, rngs)

  def __call__(self, x, mask=None):
    x = x + self.self_attn(self.layer_norm1(x), mask)
    return x + self.mlp(self.layer_norm2(x))


class Encoder(nnx.Module):
  def __init__(self, d, hidden, heads, n_layers, eps, rngs):
    self.layers = nnx.List([EncoderLayer(d, hidden, heads, eps, rngs) for _ in range(n_layers)])

  def __call__(self, x, mask=None):
    for layer in self.layers:
      x = layer(x, mask)
    return x


# ------------------------------------------------------------------------------ towers
class VisionEmbeddings(nnx.Module):
  def __init__(self, cfg: VisionConfig, rngs: nnx.Rngs):
    d, p = cfg.hidden_size, cfg.patch_size
    self.class_embedding = nnx.Param(jax.random.normal(rngs.params(), (d,)) * d ** -0.5)
    self.patch_embedding = nnx.Conv(3, d, (p, p), strides=(p, p), padding="VALID",
                                    use_bias=False, rngs=rngs)
    n = (cfg.image_size // p) ** 2 + 1
    self.position_embedding = nnx.Embed(n, d, rngs=rngs)

  def __call__(self, images):
    x = self.patch_embedding(images)                       # [B, h, w, D]
    b, _, _, d = x.shape
    x = x.reshape(b, -1, d)                                # row-major, as torch's flatten(2)
    cls = jnp.broadcast_to(self.class_embedding[...], (b, 1, d)).astype(x.dtype)
    x = jnp.concatenate([cls, x], axis=1)
    return x + self.position_embedding.embedding[...][None, : x.shape[1]]


class VisionTransformer(nnx.Module):
  """HF `CLIPVisionTransformer`."""

  def __init__(self, cfg: VisionConfig, rngs: nnx.Rngs):
    self.embeddings = VisionEmbeddings(cfg, rngs)
    self.pre_layrnorm = _layer_norm(cfg.hidden_size, cfg.layer_norm_eps, rngs)
    self.encoder = Encoder(cfg.hidden_size, cfg.intermediate_size, cfg.num_heads,
                           cfg.num_layers, cfg.layer_norm_eps, rngs)
    self.post_layernorm = _layer_norm(cfg.hidden_size, cfg.layer_norm_eps, rngs)

  def __call__(self, images):
    """images [B, H, W, 3] → (pooled [B, D], last hidden states [B, 1 + N, D])."""
    x = self.encoder(self.pre_layrnorm(self.embeddings(images)))
    return self.post_layernorm(x[:, 0]), x


class TextEmbeddings(nnx.Module):
  def __init__(self, cfg: TextConfig, rngs: nnx.Rngs):
    self.token_embedding = nnx.Embed(cfg.vocab_size, cfg.hidden_size, rngs=rngs)
    self.position_embedding = nnx.Embed(cfg.max_position_embeddings, cfg.hidden_size,
                                        rngs=rngs)


class TextTransformer(nnx.Module):
  """HF `CLIPTextTransformer`: token + learned position embeddings, causal pre-LN blocks."""

  def __init__(self, cfg: TextConfig, rngs: nnx.Rngs):
    self.cfg = cfg
    self.embeddings = TextEmbeddings(cfg, rngs)
    self.encoder = Encoder(cfg.hidden_size, cfg.intermediate_size, cfg.num_heads,
                           cfg.num_layers, cfg.layer_norm_eps, rngs)
    self.final_layer_norm = _layer_norm(cfg.hidden_size, cfg.layer_norm_eps, rngs)

  def __call__(self, ids):
    """ids int [B, L] → (pooled [B, D], hidden [B, L, D])."""
    b, l = ids.shape
    pos = self.embeddings.position_embedding.embedding[...][None, :l]
    x = self.embeddings.token_embedding(ids) + pos
    causal = jnp.tril(jnp.ones((l, l), bool))[None, None]
    x = self.final_layer_norm(self.encoder(x, causal))
    if self.cfg.pooling == "argmax":
      idx = jnp.argmax(ids, axis=-1)
    else:
      # First EOS; a row with no EOS pools its first token (argmax of all-False is 0).
      idx = jnp.argmax(ids == self.cfg.eos_token_id, axis=-1)
    return x[jnp.arange(b), idx], x


class Bottleneck(nnx.Module):
  """CLIP's anti-aliased bottleneck: strides by average pooling, not strided convs."""
  expansion = 4

  def __init__(self, cin: int, planes: int, stride: int, rngs: nnx.Rngs):
    self.stride = stride
    self.conv1 = nnx.Conv(cin, planes, (1, 1), use_bias=False, rngs=rngs)
    self.bn1 = nnx.BatchNorm(planes, rngs=rngs)
    self.conv2 = nnx.Conv(planes, planes, (3, 3), padding=1, use_bias=False, rngs=rngs)
    self.bn2 = nnx.BatchNorm(planes, rngs=rngs)
    self.conv3 = nnx.Conv(planes, planes * 4, (1, 1), use_bias=False, rngs=rngs)
    self.bn3 = nnx.BatchNorm(planes * 4, rngs=rngs)
    self.has_down = stride > 1 or cin != planes * 4
    if self.has_down:
      self.down_conv = nnx.Conv(cin, planes * 4, (1, 1), use_bias=False, rngs=rngs)
      self.down_bn = nnx.BatchNorm(planes * 4, rngs=rngs)

  def __call__(self, x, train: bool):
    ura = not train
    out = jax.nn.relu(self.bn1(self.conv1(x), use_running_average=ura))
    out = jax.nn.relu(self.bn2(self.conv2(out), use_running_average=ura))
    out = _avg_pool(out, self.stride)
    out = self.bn3(self.conv3(out), use_running_average=ura)
    idt = x
    if self.has_down:
      idt = self.down_bn(self.down_conv(_avg_pool(x, self.stride)), use_running_average=ura)
    return jax.nn.relu(out + idt)


def _avg_pool(x, s: int):
  return x if s == 1 else nnx.avg_pool(x, (s, s), strides=(s, s))


class AttentionPool(nnx.Module):
  """CLIP's AttentionPool2d: the mean token (+ positions) attends over the grid."""

  def __init__(self, n_tokens: int, d: int, heads: int, out_dim: int, rngs: nnx.Rngs):
    self.heads = heads
    self.positional_embedding = nnx.Param(
        jax.random.normal(rngs.params(), (n_tokens + 1, d)) * d ** -0.5)
    self.q_proj = nnx.Linear(d, d, rngs=rngs)
    self.k_proj = nnx.Linear(d, d, rngs=rngs)
    self.v_proj = nnx.Linear(d, d, rngs=rngs)
    self.c_proj = nnx.Linear(d, out_dim, rngs=rngs)

  def __call__(self, grid):
    """grid [B, N, C] → pooled [B, out_dim]."""
    x = jnp.concatenate([grid.mean(1, keepdims=True), grid], axis=1)
    x = x + self.positional_embedding[...][None].astype(x.dtype)
    b, t, d = x.shape
    h = self.heads
    q = self.q_proj(x[:, :1]).reshape(b, 1, h, d // h) * (d // h) ** -0.5
    k = self.k_proj(x).reshape(b, t, h, d // h)
    v = self.v_proj(x).reshape(b, t, h, d // h)
    w = jax.nn.softmax(jnp.einsum("bqhd,bkhd->bhqk", q, k).astype(jnp.float32), -1)
    out = jnp.einsum("bhqk,bkhd->bqhd", w.astype(x.dtype), v).reshape(b, d)
    return self.c_proj(out)


class ModifiedResNet(nnx.Module):
  """CLIP's modified ResNet (RN50 is width 64, layers (3, 4, 6, 3))."""

  def __init__(self, cfg: VisionConfig, out_dim: int, rngs: nnx.Rngs):
    w = cfg.width
    self.stem = nnx.List([
        nnx.Conv(3, w // 2, (3, 3), strides=(2, 2), padding=1, use_bias=False, rngs=rngs),
        nnx.Conv(w // 2, w // 2, (3, 3), padding=1, use_bias=False, rngs=rngs),
        nnx.Conv(w // 2, w, (3, 3), padding=1, use_bias=False, rngs=rngs)])
    self.stem_bn = nnx.List([nnx.BatchNorm(c, rngs=rngs) for c in (w // 2, w // 2, w)])
    blocks, cin = [], w
    for i, n in enumerate(cfg.resnet_layers):
      planes = w * 2 ** i
      for j in range(n):
        blocks.append(Bottleneck(cin, planes, 2 if (j == 0 and i > 0) else 1, rngs))
        cin = planes * 4
    self.blocks = nnx.List(blocks)
    self.out_channels = cin
    # Stem /4 (stride-2 conv + avg pool 2), then /2 per later stage.
    side = cfg.image_size // (4 * 2 ** (len(cfg.resnet_layers) - 1))
    self.attnpool = AttentionPool(side * side, cin, cfg.attn_heads, out_dim, rngs)

  def __call__(self, images, train: bool = False):
    """images [B, H, W, 3] → (pooled [B, out_dim], last feature map [B, h, w, C])."""
    x = images
    for conv, bn in zip(self.stem, self.stem_bn):
      x = jax.nn.relu(bn(conv(x), use_running_average=not train))
    x = _avg_pool(x, 2)
    for blk in self.blocks:
      x = blk(x, train)
    b, h, w, c = x.shape
    return self.attnpool(x.reshape(b, h * w, c)), x


# --------------------------------------------------------------------------------- CLIP
class ImageFeatures(NamedTuple):
  """Outputs of `CLIP.encode_image(..., return_grid=True)`.

  embedding: float [B, P] projected image embedding (not normalised; HF get_image_features).
  grid: float [B, N, Dg] grid features for the captioner: ViT patch tokens of the last layer
    (no [CLS]; Dg = hidden_size), or the ResNet's last feature map flattened (Dg = width·32).
  feature_map: float [B, h, w, C] last conv feature map (ResNet), None for the ViT.
  """
  embedding: jax.Array
  grid: jax.Array
  feature_map: jax.Array | None


class CLIP(nnx.Module):
  """CLIP with a ViT (HF layout) or modified-ResNet image tower."""

  def __init__(self, cfg: CLIPConfig, rngs: nnx.Rngs):
    self.cfg = cfg
    v = cfg.vision
    self.text_model = TextTransformer(cfg.text, rngs)
    self.text_projection = nnx.Linear(cfg.text.hidden_size, cfg.projection_dim,
                                      use_bias=False, rngs=rngs)
    if v.kind == "vit":
      self.vision_model = VisionTransformer(v, rngs)
      self.visual_projection = nnx.Linear(v.hidden_size, cfg.projection_dim, use_bias=False,
                                          rngs=rngs)
    else:
      # The attention pool's c_proj is the projection (CLIP's ResNet has no separate one).
      self.vision_model = ModifiedResNet(v, cfg.projection_dim, rngs)
    self.logit_scale = nnx.Param(jnp.asarray(cfg.logit_scale_init, jnp.float32))
    n_head = cfg.object_classes + cfg.room_classes
    if n_head:
      grid_dim = v.hidden_size if v.kind == "vit" else v.width * 32
      self.object_head = nnx.Linear(grid_dim, n_head, rngs=rngs)

  def encode_image(self, images: jax.Array, return_grid: bool = False, train: bool = False):
    """images float32 [B, H, W, 3] → embedding [B, P], or `ImageFeatures` if return_grid.

    `train` switches the ResNet's BatchNorm to batch statistics (and updates its running
    averages); the ViT ignores it.
    """
    if self.cfg.vision.kind == "vit":
      pooled, hidden = self.vision_model(images)
      emb, grid, fmap = self.visual_projection(pooled), hidden[:, 1:], None
    else:
      emb, fmap = self.vision_model(images, train)
      grid = fmap.reshape(fmap.shape[0], -1, fmap.shape[-1])
    return ImageFeatures(emb, grid, fmap) if return_grid else emb

  def object_logits(self, grid: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The supervised head on grid tokens [B, N, Dg] -> (object logits [B, object_classes],
    room logits [B, room_classes]), float32.

    Objects pool by max over the tokens (multiple-instance learning: a category is present
    when some token sees it, so each token must say what it shows); rooms by the mean (the
    room is the whole view's). The head is linear, so what it reads the captioner's
    cross-attention can read too.
    """
    if not hasattr(self, "object_head"):
      raise ValueError("this CLIP has no object head (config object_classes = 0)")
    h = self.object_head(grid).astype(jnp.float32)           # [B, N, C]
    k = self.cfg.object_classes
    return h[..., :k].max(axis=1), h[..., k:].mean(axis=1)

  def encode_text(self, ids: jax.Array) -> jax.Array:
    """ids int32 [B, L] → projected text embedding [B, P] (not normalised)."""
    pooled, _ = self.text_model(ids)
    return self.text_projection(pooled)

  def __call__(self, images, ids, train: bool = False):
    """→ (L2-normalised image emb [B, P], text emb [B, P], logit scale exp(s), scalar)."""
    img = _normalize(self.encode_image(images, train=train))
    txt = _normalize(self.encode_text(ids))
    return img, txt, self.temperature()

  def temperature(self) -> jax.Array:
    """exp(logit_scale), capped at cfg.logit_scale_max (scalar float32)."""
    # CLIP caps the learned temperature at 100 to keep training stable; capping in the
    # forward pass (rather than clamping the parameter after each step) keeps this pure.
    # HF applies no cap (config_from_hf: logit_scale_max None).
    s = self.logit_scale[...]
    if self.cfg.logit_scale_max is not None:
      s = jnp.minimum(s, np.log(self.cfg.logit_scale_max))
    return jnp.exp(s)


def _normalize(x):
  return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


def make_clip(cfg: CLIPConfig, seed: int = 0) -> CLIP:
  return CLIP(cfg, nnx.Rngs(seed))


@functools.partial(jax.jit, static_argnums=0)
def embed(graphdef, state, images, ids):
  """Jitted normalised embeddings: → (image [B, P], text [B, P]) float32."""
  img, txt, _ = nnx.merge(graphdef, state)(images, ids)
  return img, txt


@functools.partial(jax.jit, static_argnums=0)
def image_features(graphdef, state, images) -> ImageFeatures:
  """Jitted `encode_image(images, return_grid=True)` (eval mode): the captioner's input
  (`.grid`, [B, N, Dg]) and the activation speaker's (`.feature_map`, ResNet only)."""
  return nnx.merge(graphdef, state).encode_image(images, return_grid=True)


# ---------------------------------------------------------------------------- training
def contrastive_loss(img: jax.Array, txt: jax.Array, scale: jax.Array) -> jax.Array:
  """Symmetric InfoNCE of CLIP (Radford et al. 2021, Fig. 3).

  Args:
    img, txt: float [B, P] L2-normalised embeddings of paired images and captions.
    scale: scalar exp(logit_scale).

  Returns:
    scalar float32: mean of image→text and text→image cross-entropies.
  """
  logits = scale * img @ txt.T
  labels = jnp.arange(img.shape[0])
  li = optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
  lt = optax.softmax_cross_entropy_with_integer_labels(logits.T, labels).mean()
  return 0.5 * (li + lt)


def make_clip_optimizer(lr: float = 5e-4, weight_decay: float = 0.2):
  """AdamW as in CLIP (β2 0.98, eps 1e-6); clip grads at 1."""
  return optax.chain(optax.clip_by_global_norm(1.0),
                     optax.adamw(lr, b1=0.9, b2=0.98, eps=1e-6, weight_decay=weight_decay))


def clip_train_state(model: CLIP, tx: optax.GradientTransformation):
  """→ (graphdef, params, rest, opt_state): the pytrees `clip_train_step` takes."""
  graphdef, params, rest = nnx.split(model, nnx.Param, ...)
  return graphdef, params, rest, tx.init(params)


def supervised_loss(object_logits: jax.Array, room_logits: jax.Array, objects: jax.Array,
                    rooms: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Losses of the ground-truth head: what is in view and which room it is.

  Args:
    object_logits: float [B, K]; objects: float [B, K] multi-hot visible categories.
    room_logits: float [B, R]; rooms: int [B] room type, -1 = unknown (masked out).

  Returns:
    (mean sigmoid cross-entropy over the B·K object labels, mean softmax cross-entropy over
     the views with a known room, 0 when none), scalars float32.
  """
  obj = optax.sigmoid_binary_cross_entropy(object_logits, objects).mean()
  known = rooms >= 0
  if room_logits.shape[-1] == 0:
    return obj, jnp.float32(0.0)
  ce = optax.softmax_cross_entropy_with_integer_labels(room_logits, jnp.maximum(rooms, 0))
  room = jnp.sum(jnp.where(known, ce, 0.0)) / jnp.maximum(known.sum(), 1)
  return obj, room


@functools.partial(jax.jit, static_argnums=(0, 1), static_argnames=("supervision",),
                   donate_argnums=(2, 3, 4))
def clip_train_step(graphdef, tx, params, rest, opt_state, images, ids, objects=None,
                    rooms=None, *, supervision: float = 0.0):
  """One contrastive step, plus the ground-truth head's losses when `supervision` > 0.

  loss = InfoNCE + supervision · (objects BCE + room CE) (`supervised_loss`); the head reads
  the grid tokens, so the captioner's features learn what is in view, not only what the
  captions of the batch tell apart.

  Args:
    graphdef: of the CLIP (static).
    tx: the optax transformation (static; hashable).
    params, rest: nnx.Param state and the rest (BatchNorm statistics).
    opt_state: tx state.
    images: float32 [B, H, W, 3]; ids: int32 [B, L] paired captions.
    objects: float32 [B, K] multi-hot visible categories; rooms: int32 [B] (-1 unknown);
      needed when supervision > 0 (and the CLIP has a head).
    supervision: weight of the head's losses (static; 0 = plain CLIP).

  Returns:
    (params, rest, opt_state, metrics {"loss", "contrastive", "objects", "rooms"}).
  """
  def loss_fn(p):
    # copy=True: fresh Variables owned by this trace, so BatchNorm may update its statistics.
    model = nnx.merge(graphdef, p, rest, copy=True)
    if supervision:
      f = model.encode_image(images, return_grid=True, train=True)
      img = _normalize(f.embedding)
      txt = _normalize(model.encode_text(ids))
      con = contrastive_loss(img, txt, model.temperature())
      lo, lr = supervised_loss(*model.object_logits(f.grid), objects, rooms)
      loss = con + supervision * (lo + lr)
      parts = {"contrastive": con, "objects": lo, "rooms": lr}
    else:
      img, txt, scale = model(images, ids, train=True)
      loss = contrastive_loss(img, txt, scale)
      parts = {"contrastive": loss, "objects": jnp.float32(0.0), "rooms": jnp.float32(0.0)}
    return loss, (parts, nnx.state(model, nnx.Not(nnx.Param)))

  (loss, (parts, new_rest)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
  updates, opt_state = tx.update(grads, opt_state, params)
  params = optax.apply_updates(params, updates)
  return params, new_rest, opt_state, {"loss": loss, **parts}


def retrieval_recall(img: np.ndarray, txt: np.ndarray, ks=(1, 5),
                     txt_to_img: np.ndarray | None = None) -> dict:
  """Recall@k for image→text and text→image retrieval.

  Args:
    img: float [N, P] normalised image embeddings.
    txt: float [M, P] normalised caption embeddings.
    ks: cut-offs.
    txt_to_img: int [M] index of each caption's image; default arange(N) (M == N).

  Returns:
    {"i2t_R@k", "t2i_R@k": fraction in [0, 1]}. An image counts as retrieved at k if any of
    its captions is in its top k (the COCO 5k-test protocol).
  """
  img, txt = np.asarray(img), np.asarray(txt)
  owner = np.arange(len(img)) if txt_to_img is None else np.asarray(txt_to_img)
  sim = img @ txt.T                                             # [N, M]
  out = {}
  rank_t2i = np.argsort(-sim.T, axis=1)                         # [M, N]
  pos_t2i = np.argmax(rank_t2i == owner[:, None], axis=1)
  rank_i2t = np.argsort(-sim, axis=1)                           # [N, M]
  hit = owner[rank_i2t] == np.arange(len(img))[:, None]
  pos_i2t = np.argmax(hit, axis=1)
  for k in ks:
    out[f"i2t_R@{k}"] = float(np.mean(pos_i2t < k))
    out[f"t2i_R@{k}"] = float(np.mean(pos_t2i < k))
  return out


# ------------------------------------------------------------------------- HF loading
def config_from_hf(hf: dict) -> CLIPConfig:
  """Our `CLIPConfig` from a transformers CLIP config.json dict (ViT variant)."""
  v, t = hf["vision_config"], hf["text_config"]
  for c in (v, t):
    act = c.get("hidden_act", "quick_gelu")
    if act != "quick_gelu":
      raise ValueError(f"only quick_gelu CLIP checkpoints are supported, got {act!r}")
  eos = t.get("eos_token_id", 2)
  return CLIPConfig(
      vision=VisionConfig(kind="vit", image_size=v.get("image_size", 224),
                          hidden_size=v["hidden_size"],
                          intermediate_size=v["intermediate_size"],
                          num_layers=v["num_hidden_layers"],
                          num_heads=v["num_attention_heads"], patch_size=v["patch_size"],
                          layer_norm_eps=v.get("layer_norm_eps", 1e-5)),
      text=TextConfig(vocab_size=t["vocab_size"], hidden_size=t["hidden_size"],
                      intermediate_size=t["intermediate_size"],
                      num_layers=t["num_hidden_layers"], num_heads=t["num_attention_heads"],
                      max_position_embeddings=t["max_position_embeddings"],
                      layer_norm_eps=t.get("layer_norm_eps", 1e-5), eos_token_id=eos,
                      pooling="argmax" if eos == 2 else "eos"),
      projection_dim=hf["projection_dim"],
      logit_scale_init=hf.get("logit_scale_init_value", 2.6592), logit_scale_max=None)


# config.json keys that set each kind of tensor's shape, for the error messages.
_LAYER_KEYS = {"vision_model.encoder.layers": "vision_config.num_hidden_layers",
               "text_model.encoder.layers": "text_config.num_hidden_layers"}


def _shape_keys(key: str) -> str:
  """The config.json keys that decide the shape of HF tensor `key`."""
  tower = "vision_config" if key.startswith("vision_model") else "text_config"
  if key.startswith(("visual_projection", "text_projection")):
    side = "vision_config" if key.startswith("visual") else "text_config"
    return f"projection_dim, {side}.hidden_size"
  if "patch_embedding" in key:
    return "vision_config.hidden_size, vision_config.patch_size"
  if "position_embedding" in key:
    return ("vision_config.image_size, vision_config.patch_size, vision_config.hidden_size"
            if tower == "vision_config" else
            "text_config.max_position_embeddings, text_config.hidden_size")
  if "token_embedding" in key:
    return "text_config.vocab_size, text_config.hidden_size"
  if ".mlp." in key:
    return f"{tower}.intermediate_size, {tower}.hidden_size"
  return f"{tower}.hidden_size"


def _hf_name(path: str) -> str:
  """Our parameter path ('a/b/0/kernel') as its HF tensor name ('a.b.0.weight')."""
  *head, leaf = path.split("/")
  leaf = {"kernel": "weight", "embedding": "weight", "scale": "weight"}.get(leaf, leaf)
  return ".".join(head + [leaf])


def _assign(model: nnx.Module, key: str, w: np.ndarray) -> int:
  """Writes one HF tensor into the matching NNX variable; returns its size.

  Raises:
    ValueError: naming the tensor, and the config.json key when a size is at fault: a
      tensor our CLIP has no place for, a layer beyond the config's layer count, a shape
      that differs.
  """
  *path, leaf = key.split(".")
  obj = model
  for i, p in enumerate(path):
    here = ".".join(path[:i])
    if p.isdigit():
      layers = ".".join(path[:i])
      n = len(obj) if isinstance(obj, (nnx.List, list, tuple)) else None
      if n is None:
        raise ValueError(f"HF tensor {key!r} has no place in our CLIP: {here} is not a list "
                         "of layers")
      if int(p) >= n:
        cfg_key = _LAYER_KEYS.get(layers, "num_hidden_layers")
        raise ValueError(f"HF tensor {key!r} is in layer {p}, but config.json's {cfg_key} is "
                         f"{n} (layers 0..{n - 1}): the weights have more layers than the "
                         f"config; fix {cfg_key} in config.json")
      obj = obj[int(p)]
    else:
      if not hasattr(obj, p):
        raise ValueError(f"HF tensor {key!r} has no place in our CLIP: "
                         f"{here or 'the model'} has no {p!r} (an unsupported CLIP variant?)")
      obj = getattr(obj, p)
  if isinstance(getattr(obj, leaf, None), nnx.Param) and leaf not in ("weight", "bias"):
    var, val = getattr(obj, leaf), w                       # class_embedding, logit_scale
  elif isinstance(obj, nnx.Linear) and leaf in ("weight", "bias"):
    var, val = (obj.kernel, w.T) if leaf == "weight" else (obj.bias, w)
  elif isinstance(obj, nnx.Conv) and leaf == "weight":
    var, val = obj.kernel, w.transpose(2, 3, 1, 0)          # OIHW → HWIO
  elif isinstance(obj, nnx.Embed) and leaf == "weight":
    var, val = obj.embedding, w
  elif isinstance(obj, nnx.LayerNorm) and leaf in ("weight", "bias"):
    var, val = (obj.scale, w) if leaf == "weight" else (obj.bias, w)
  else:
    raise ValueError(f"HF tensor {key!r} has no place in our CLIP: "
                     f"{'.'.join(path) or 'the model'} has no parameter {leaf!r}")
  if var is None:
    raise ValueError(f"HF tensor {key!r} has no place in our CLIP: {'.'.join(path)} is built "
                     "without it (e.g. a bias)")
  if tuple(var[...].shape) != tuple(val.shape):
    ours = tuple(var[...].shape)
    if isinstance(obj, nnx.Conv):
      ours = (ours[3], ours[2], ours[0], ours[1])           # HWIO → OIHW, HF's layout
    elif isinstance(obj, nnx.Linear) and leaf == "weight":
      ours = ours[::-1]
    raise ValueError(f"HF tensor {key!r} has shape {tuple(w.shape)} but config.json builds "
                     f"{ours}: its {_shape_keys(key)} do not match the weights")
  var[...] = jnp.asarray(val, jnp.float32)
  return val.size


def load_hf_clip(local_dir: str) -> tuple[CLIP, CLIPConfig]:
  """Reads a transformers `CLIPModel` checkpoint (config.json + model.safetensors).

  Args:
    local_dir: folder written by `CLIPModel.save_pretrained` (no hub access).

  Returns:
    (model, config), float32 parameters; logit_scale_max None (HF does not cap).

  Raises:
    FileNotFoundError: no config.json or .safetensors file.
    ValueError: a tensor without a place in our CLIP, more layers than config.json says, a
      shape mismatch, or parameters the checkpoint lacks; each names the tensors and the
      config.json key that sizes them.
  """
  from safetensors.numpy import load_file

  with open(os.path.join(local_dir, "config.json")) as f:
    cfg = config_from_hf(json.load(f))
  files = sorted(x for x in os.listdir(local_dir) if x.endswith(".safetensors"))
  if not files:
    raise FileNotFoundError(f"no .safetensors file in {local_dir!r}")
  tensors = {}
  for name in files:
    tensors.update(load_file(os.path.join(local_dir, name)))
  model = make_clip(cfg)
  ours = {_hf_name(p) for p in _flat_param_paths(model)}
  loaded = set()
  for key, w in tensors.items():
    if key.endswith("position_ids"):
      continue                                     # a non-persistent buffer in old exports
    _assign(model, key, np.asarray(w, np.float32))
    loaded.add(key)
  missing = sorted(ours - loaded)
  if missing:
    layer = [m for m in missing if any(m.startswith(k + ".") for k in _LAYER_KEYS)]
    hint = ""
    if layer:
      stem = next(k for k in _LAYER_KEYS if layer[0].startswith(k + "."))
      hint = (f"; config.json's {_LAYER_KEYS[stem]} asks for more layers than the weights "
              "hold")
    raise ValueError(f"{local_dir}: {len(missing)} of our parameters are not in the "
                     f"checkpoint: {', '.join(missing[:8])}"
                     f"{', ...' if len(missing) > 8 else ''}{hint}")
  return model, cfg


def _flat_param_paths(model: nnx.Module) -> list[str]:
  """'a/b/0/kernel' paths of the model's nnx.Params."""
  leaves = jax.tree_util.tree_flatten_with_path(nnx.state(model, nnx.Param))[0]
  out = []
  for path, _ in leaves:
    names = [str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path]
    if names and names[-1] == "value":
      names = names[:-1]
    out.append("/".join(names))
  return out
