"""Inference with a trained CLIP and captioner: encoders, dataset features, batched captions.

    clip = load.load_clip("runs/clip-tiny"); cap = load.load_captioner("runs/captioner-tiny")
    feats = dataset_features(clip, ds, "grid", max_objects=4, chunk=16)
    captions = caption_split(cap.graphdef, cap.params, feats, cap.tokenizer,
                             cap.config.max_len, chunk=16, beam=3)

Used by the captioner's training job (its validation), `jaxplore evaluate captioner` and the
live captioner of `jaxplore explore`; nothing here trains. Host loops over fixed-size chunks
(the last one padded) so each jitted function compiles for one shape.

Region boxes (the simplest correct way): captions.json stores, per view, the apartment
('family/split/index'), the pose and the visible instance ids (`objects`), not boxes. The
generator is deterministic, so `instance_boxes` re-renders each view's instance image from
the scene and the pose (the same jitted slot-coded render `caption.views` used) and takes
each listed instance's pixel bounding box; the pose is stored rounded to 0.1 mm / 1e-4 rad,
which moves a box edge by at most a pixel. Slot 0 is always the whole image (box 0,0,1,1),
so a view with no visible object still has one valid region; then up to max_objects
instances, most visible first. Pooling: a grid token belongs to a box when its cell centre
lies inside it; a box smaller than a cell takes the cell holding its centre.
"""
from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxplore.caption import data as data_lib
from jaxplore.caption import decode as decode_lib
from jaxplore.caption import grounded as grounded_lib
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.checkpoint import CheckpointMismatchError

if TYPE_CHECKING:
  from jaxplore.caption import captioner as cap_lib
  from jaxplore.caption.load import LoadedCLIP


def normalize_uint8(images: jax.Array) -> jax.Array:
  """uint8 [..., 3] RGB -> float32 CLIP-normalised (jittable)."""
  x = images.astype(jnp.float32) / 255.0
  return (x - data_lib.CLIP_MEAN) / data_lib.CLIP_STD


def batched(fn: Callable, state, x: np.ndarray, chunk: int) -> np.ndarray:
  """fn(state, x[i:i+chunk]) over x, the last chunk padded (one compiled shape); host array."""
  n = len(x)
  out = []
  for i in range(0, n, chunk):
    part = x[i:i + chunk]
    k = len(part)
    if k < chunk:
      part = np.concatenate([part, np.repeat(part[-1:], chunk - k, axis=0)])
    out.append(np.asarray(fn(state, jnp.asarray(part)))[:k])
  return np.concatenate(out)


def make_encoders(graphdef):
  """(encode_images(states, uint8 [B,H,W,3]), encode_text(states, ids [B,L])) -> normalised
  float32 [B, P]; jitted; `states` is a tuple of nnx.States, e.g. (params, rest)."""
  @jax.jit
  def enc_img(states, images):
    e = nnx.merge(graphdef, *states).encode_image(normalize_uint8(images))
    return e / jnp.linalg.norm(e, axis=-1, keepdims=True)

  @jax.jit
  def enc_txt(states, ids):
    e = nnx.merge(graphdef, *states).encode_text(ids)
    return e / jnp.linalg.norm(e, axis=-1, keepdims=True)

  return enc_img, enc_txt


def make_grid_encoder(graphdef):
  """grid(states, uint8 [B,H,W,3]) -> float32 [B, G, F] CLIP grid tokens; jitted."""
  @jax.jit
  def grid(states, images):
    return nnx.merge(graphdef, *states).encode_image(normalize_uint8(images),
                                                     return_grid=True).grid

  return grid


class Features(NamedTuple):
  """Captioner inputs of a dataset (device arrays).

  features: float32 [N, S, F] grid tokens (S = G) or region features (S = R).
  mask: bool [N, R] valid regions, or None (grid). boxes: float32 [N, R, 4] normalised
  (x0, y0, x1, y1), or None (grid). object_probs: float32 [N, C] the CLIP object head's
  p(category visible) (`caption.grounded`), or None.
  """
  features: jax.Array
  mask: jax.Array | None
  boxes: jax.Array | None
  object_probs: jax.Array | None = None


def instance_boxes(ds: data_lib.CaptionDataset, max_objects: int):
  """True boxes of each view's visible instances, from a re-render (module docstring).

  Returns:
    (boxes float32 [N, 1 + max_objects, 4] normalised (x0, y0, x1, y1), slot 0 the whole
     image; valid bool [N, 1 + max_objects]).
  """
  from jaxplore.caption import views as views_lib
  from jaxplore.scenes import generate

  with open(os.path.join(ds.root, "captions.json")) as f:
    meta = {int(im["id"]): im for im in json.load(f)["images"]}
  n, r = len(ds), 1 + max_objects
  boxes = np.zeros((n, r, 4), np.float32)
  valid = np.zeros((n, r), bool)
  boxes[:, 0] = (0.0, 0.0, 1.0, 1.0)
  valid[:, 0] = True
  by_scene: dict[str, list[int]] = {}
  for i, iid in enumerate(ds.image_ids):
    im = meta[iid]
    if "scene" not in im or "pose" not in im:
      raise ValueError(f"{ds.root}/captions.json image {iid} has no scene/pose: region "
                       "features need a described-views folder (`jaxplore data views`)")
    by_scene.setdefault(im["scene"], []).append(i)
  chunk = 8  # poses per render call, padded: one compiled shape for every apartment
  for scene_name, rows in by_scene.items():
    family, split, index = scene_name.split("/")
    scene = generate.generate_scene(family, split, int(index))
    coded = jax.device_put(views_lib.slot_coded(scene))
    lut = np.concatenate([[0], scene.box_instance, scene.cyl_instance]).astype(np.int64)
    side = int(meta[ds.image_ids[rows[0]]].get("width", 224))
    camera = views_lib.ViewsConfig(size=side).camera()
    for c in range(0, len(rows), chunk):
      part = rows[c:c + chunk]
      poses = np.zeros((chunk, 3), np.float32)
      poses[:len(part)] = [meta[ds.image_ids[i]]["pose"] for i in part]
      _, _, code = jax.device_get(views_lib._render_chunk(coded, jnp.asarray(poses), camera))
      for j, i in enumerate(part):
        inst = lut[code[j]]
        h, w = inst.shape
        slot = 1
        for obj in meta[ds.image_ids[i]].get("objects", [])[:max_objects]:
          ys, xs = np.nonzero(inst == int(obj["instance"]))
          if len(ys) == 0:  # vanished under the rounded pose (a sliver): drop it
            continue
          boxes[i, slot] = (xs.min() / w, ys.min() / h, (xs.max() + 1) / w, (ys.max() + 1) / h)
          valid[i, slot] = True
          slot += 1
  return boxes, valid


def pooling_weights(boxes: np.ndarray, valid: np.ndarray, grid_side: int) -> np.ndarray:
  """Mean-pooling weights of grid cells inside boxes.

  Args:
    boxes: float [N, R, 4] normalised (x0, y0, x1, y1); valid: bool [N, R].
    grid_side: g, the grid is g x g tokens in row-major order.

  Returns:
    float32 [N, R, g*g], rows summing to 1 for valid regions, 0 for invalid ones.
  """
  c = (np.arange(grid_side) + 0.5) / grid_side
  cy, cx = np.meshgrid(c, c, indexing="ij")
  cx, cy = cx.reshape(-1), cy.reshape(-1)                     # [G] row-major
  x0, y0, x1, y1 = (boxes[..., k, None] for k in range(4))
  w = ((cx >= x0) & (cx < x1) & (cy >= y0) & (cy < y1)).astype(np.float32)
  # A box thinner than a cell holds no centre: use the cell under the box's centre.
  mx = np.clip(((x0 + x1) / 2 * grid_side).astype(int), 0, grid_side - 1)
  my = np.clip(((y0 + y1) / 2 * grid_side).astype(int), 0, grid_side - 1)
  fallback = np.arange(grid_side * grid_side) == (my * grid_side + mx)
  w = np.where(w.sum(-1, keepdims=True) > 0, w, fallback.astype(np.float32))
  w = w * valid[..., None]
  return (w / np.maximum(w.sum(-1, keepdims=True), 1.0)).astype(np.float32)


def dataset_features(clip: LoadedCLIP, ds: data_lib.CaptionDataset, kind: str,
                     max_objects: int, chunk: int, grid_fn: Callable | None = None,
                     probs_fn: Callable | None = None) -> Features:
  """CLIP grid ("grid") or region ("region") features of every image of `ds`, on device.

  Grid: the CLIP's grid tokens [N, G, F]. Region: those tokens mean-pooled inside each
  visible instance's true box [N, 1 + max_objects, F] + mask + boxes (module docstring).
  `grid_fn`: a `make_grid_encoder(clip.graphdef)` to reuse (one compile for many sets).
  `probs_fn`: a `grounded.make_object_probabilities(clip.graphdef)`; given, the result
  holds the object head's probabilities of every view (`Features.object_probs`).
  """
  if kind not in ("grid", "region"):
    raise ValueError(f"features={kind!r}: choose 'grid' or 'region'")
  images = data_lib.load_uint8(ds, clip.image_size)
  grid_fn = grid_fn or make_grid_encoder(clip.graphdef)
  grid = jnp.asarray(batched(grid_fn, (clip.state,), images, chunk))
  probs = (None if probs_fn is None else
           jnp.asarray(batched(probs_fn, (clip.state,), np.asarray(grid), chunk)))
  if kind == "grid":
    return Features(grid, None, None, probs)
  g = int(round(np.sqrt(grid.shape[1])))
  if g * g != grid.shape[1]:
    raise ValueError(f"the CLIP grid has {grid.shape[1]} tokens, not a square")
  boxes, valid = instance_boxes(ds, max_objects)
  w = jnp.asarray(pooling_weights(boxes, valid, g))
  feats = jnp.einsum("nrg,ngf->nrf", w, grid)
  return Features(feats, jnp.asarray(valid), jnp.asarray(boxes), probs)


def check_feature_dim(feats: Features, cfg: cap_lib.CaptionerConfig, clip_workdir: str):
  """Raises CheckpointMismatchError unless the features are `cfg.feature_dim` wide."""
  if feats.features.shape[-1] != cfg.feature_dim:
    raise CheckpointMismatchError(
        f"the CLIP of {clip_workdir} gives {feats.features.shape[-1]}-d features but the "
        f"captioner expects feature_dim={cfg.feature_dim}: use the CLIP it was trained on")


def caption_beams(graphdef, params, feats: Features, tokenizer, max_len: int, chunk: int,
                  beam: int, supported: Sequence[frozenset] | None = None
                  ) -> list[list[str]]:
  """Every view's `beam` beam-search captions, best score first, in fixed-size batches.

  supported: per view, the object categories its caption may name (`grounded.
  supported_sets`); given, decoding is constrained to them (`grounded.banned_bigrams`).
  """
  if beam < 1:
    raise ValueError(f"beam={beam} must be >= 1")
  n = feats.features.shape[0]
  if supported is not None and len(supported) != n:
    raise ValueError(f"{len(supported)} supported sets for {n} views")
  vocab = _vocab_size(graphdef, params)
  out = []
  for i in range(0, n, chunk):
    part = _chunk(feats, i, chunk)
    k = min(chunk, n - i)
    banned = None
    if supported is not None:   # built a chunk at a time: [chunk, V, V] bools
      sets = list(supported[i:i + chunk]) + [supported[n - 1]] * (chunk - k)
      banned = jnp.asarray(grounded_lib.banned_bigrams(tokenizer, sets, vocab))
    if beam > 1:
      toks = np.asarray(decode_lib.beam_search(graphdef, params, part.features, part.mask,
                                               part.boxes, banned, max_len=max_len,
                                               beam_size=beam)[2])[:k]      # [k, K, L]
    else:
      toks = np.asarray(decode_lib.greedy_decode(graphdef, params, part.features, part.mask,
                                                 part.boxes, banned,
                                                 max_len=max_len)[0])[:k, None]
    flat = tok_lib.decode_ids(tokenizer, toks.reshape(-1, toks.shape[-1]))
    out += [flat[j * toks.shape[1]:(j + 1) * toks.shape[1]] for j in range(k)]
  return out


def _vocab_size(graphdef, params) -> int:
  """The captioner's vocabulary size V (its config's)."""
  return int(nnx.merge(graphdef, params).cfg.vocab_size)


def _chunk(feats: Features, i: int, chunk: int) -> Features:
  """feats[i:i + chunk], the last chunk padded with copies of its last view (one shape)."""
  part = Features(*(None if x is None else x[i:i + chunk] for x in feats))
  k = part.features.shape[0]
  if k < chunk:
    part = Features(*(None if x is None else jnp.concatenate(
        [x, jnp.repeat(x[-1:], chunk - k, axis=0)]) for x in part))
  return part


def caption_split(graphdef, params, feats: Features, tokenizer, max_len: int, chunk: int,
                  beam: int = 1, grounded: float = 0.0) -> list[str]:
  """Captions of every image: greedy (beam 1) or beam search, in fixed-size batches.

  grounded > 0: grounded decoding at that object-head threshold (`caption.grounded`; needs
  `feats.object_probs`): of the candidates that name only supported objects (the beams of
  the constrained and of the plain decoding, and the plain beams cut before their first
  unsupported object), the one the captioner itself scores highest per token.
  """
  if grounded <= 0:
    return [b[0] for b in caption_beams(graphdef, params, feats, tokenizer, max_len, chunk,
                                        beam)]
  if feats.object_probs is None:
    raise ValueError("grounded decoding needs the CLIP's object probabilities: build the "
                     "features with dataset_features(..., probs_fn=grounded."
                     "make_object_probabilities(clip.graphdef))")
  ok = grounded_lib.supported_sets(np.asarray(feats.object_probs), grounded)
  constrained = caption_beams(graphdef, params, feats, tokenizer, max_len, chunk, beam, ok)
  plain = caption_beams(graphdef, params, feats, tokenizer, max_len, chunk, beam)
  unfinished = lambda text: len(tokenizer(text)["input_ids"]) > max_len + 1  # [BOS] .. [EOS]
  cands = [grounded_lib.candidates(c, p, s, unfinished)
           for c, p, s in zip(constrained, plain, ok)]
  scores = score_captions(graphdef, params, feats, tokenizer, cands, max_len, chunk,
                          3 * beam)
  return [c[int(np.argmax(s))] for c, s in zip(cands, scores)]


def score_captions(graphdef, params, feats: Features, tokenizer, texts: Sequence[Sequence[str]],
                   max_len: int, chunk: int, per_view: int) -> list[np.ndarray]:
  """The captioner's mean log-probability per token of each view's candidate captions
  (`decode.candidate_scores`), in fixed-size batches of `chunk` views x `per_view`
  candidates (fewer are padded, more refused): one compiled shape.

  Returns: per view, float32 [len(texts[i])].
  """
  n = feats.features.shape[0]
  if len(texts) != n:
    raise ValueError(f"{len(texts)} candidate lists for {n} views")
  if any(not 1 <= len(t) <= per_view for t in texts):
    raise ValueError(f"every view needs 1..{per_view} candidates")
  out = []
  for i in range(0, n, chunk):
    part = _chunk(feats, i, chunk)
    k = min(chunk, n - i)
    rows = list(texts[i:i + k]) + [texts[n - 1]] * (chunk - k)
    flat = [r[j] if j < len(r) else r[0] for r in rows for j in range(per_view)]
    ids = tok_lib.encode_captions(tokenizer, flat, max_len + 1)[:, 1:]   # no [BOS]
    s = np.asarray(decode_lib.candidate_scores(graphdef, params, part.features,
                                               jnp.asarray(ids), part.mask, part.boxes,
                                               candidates=per_view))
    out += [s[j, :len(rows[j])] for j in range(k)]
  return out
