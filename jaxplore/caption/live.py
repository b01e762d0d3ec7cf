"""CLIP + captioner on the agent's own views: what `jaxplore explore` and `jaxplore evaluate
episodes` caption with (DESIGN.md decision 7: captioning is batched and sparse).

    cap = LiveCaptioner(resolve("auto"), batch=8)
    frames = resize_frames(rgb, cap.image_size)          # uint8 [N, S, S, 3], on device
    feats = cap.encode(frames)                           # grid [N, G, F] + embedding [N, P]
    texts = cap.captions(feats.grid)                     # greedy (beam=1) or beam search
    scores = cap.clip_s(feats.embedding, texts)          # CLIP-S, w = 2.5

Every call runs in fixed-size batches of `batch` views (the last one padded), so each jitted
function compiles for one shape whatever number of views a speaker selects. Frames are brought
to the CLIP's input size on device by `resize_frames` (antialiased bicubic, the kernel of
`speaker.activation.preprocess`), so the activation speaker, the captioner and CLIP-S all see
the same pixels.

Resolution: a captioner is trained on views rendered at its run's `data.size` and read by its
CLIP at `image_size` (the same side in every recipe: 64 for today's shipped CPU weights, 128 for the GPU
recipe scripts/gpu_captioner.sh, the agent's camera). `trained_size` is that side; the agent's frames are resized to `image_size`
(`resize_frames`), so for a model trained at the camera's resolution they go in untouched,
rendered exactly as its training views were. A model trained at another side (e.g. the old
64x64 CPU weights) sees resized frames, and `resolution_note(camera_side)` says so.
"""
from __future__ import annotations

import json
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxplore.caption import grounded as grounded_lib
from jaxplore.caption import infer
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.caption.load import WeightsError, clip_workdir_of, load_captioner, load_clip

DEFAULT_WEIGHTS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "weights", "captioner")


def resolve(choice: str | None) -> str | None:
  """--captioner-checkpoint: 'auto' (weights/captioner/ if it holds a checkpoint), 'none', DIR."""
  if choice in (None, "", "none"):
    return None
  path = DEFAULT_WEIGHTS if choice == "auto" else choice
  has = os.path.isdir(os.path.join(path, "checkpoints"))
  if choice == "auto":
    return path if has else None
  if not has:
    raise ValueError(f"--captioner-checkpoint={choice}: no checkpoints/ folder there; pass a "
                     "`jaxplore train captioner` workdir, or 'none' to explore without captions")
  return path


def resize_frames(rgb: jax.Array, size: int) -> jax.Array:
  """uint8 [..., H, W, 3] frames -> uint8 [..., size, size, 3] (jittable, any leading axes).

  Antialiased bicubic (`jax.image.resize`, the kernel `speaker.activation.preprocess` uses),
  clipped and rounded back to uint8; frames already at `size` pass through unchanged.
  """
  rgb = jnp.asarray(rgb)
  if rgb.shape[-3:-1] == (size, size):
    return rgb.astype(jnp.uint8)
  x = rgb.astype(jnp.float32)
  x = jax.image.resize(x, rgb.shape[:-3] + (size, size, 3), method="cubic", antialias=True)
  return jnp.round(jnp.clip(x, 0.0, 255.0)).astype(jnp.uint8)


class ViewFeatures(NamedTuple):
  """CLIP image features of N views.

  grid: float32 [N, G, F] the captioner's visual tokens (device array).
  embedding: float32 [N, P] projected image embedding, NOT normalised (host array): its mean
    over P is the activation speaker's scalar (`speaker.activation_value`), its direction
    CLIP-S's image side.
  """
  grid: jax.Array
  embedding: np.ndarray


def manifest_grounded(workdir: str) -> float:
  """The grounded-decoding threshold shipped weights name (MANIFEST.json "grounded"), or 0
  (a training workdir, or weights shipped without one)."""
  path = os.path.join(workdir, "MANIFEST.json")
  if not os.path.isfile(path):
    return 0.0
  try:
    with open(path) as f:
      value = json.load(f).get("grounded", 0.0)
  except (OSError, ValueError) as err:
    raise WeightsError(f"cannot read {path} ({err}). Fix: restore the weights folder") from None
  if isinstance(value, dict):   # {"threshold": T, ...}: the sweep's record
    value = value.get("threshold", 0.0)
  return float(value or 0.0)


def _pad_to(x: np.ndarray, n: int) -> np.ndarray:
  """x with its last row repeated to n rows (one compiled shape for a short final batch)."""
  k = len(x)
  return x if k == n else np.concatenate([x, np.repeat(x[-1:], n - k, axis=0)])


class LiveCaptioner:
  """A trained grid captioner and its CLIP, for raw uint8 RGB views in fixed-size batches.

  Args:
    workdir: a `jaxplore train captioner` workdir or shipped weights (weights/captioner/,
      which keep their CLIP in clip/).
    batch: views per compiled call (CLIP and decoder).
    max_len: most generated tokens (default: the captioner's).
    beam: 1 = greedy decoding, K > 1 = beam search with K beams.
    grounded: the object-head threshold of grounded decoding (`caption.grounded`; 0 = off);
      None = the value the weights' MANIFEST.json names ("grounded"), else 0.
  """

  def __init__(self, workdir: str, batch: int = 8, max_len: int | None = None, beam: int = 1,
               grounded: float | None = None):
    if batch < 1 or beam < 1:
      raise ValueError(f"LiveCaptioner: batch={batch} and beam={beam} must be >= 1")
    self.captioner = load_captioner(workdir)
    if self.captioner.config.kind != "grid":
      raise ValueError(f"{workdir} holds a {self.captioner.config.kind!r} captioner; the "
                       "agent's views are captioned whole, so pass a grid (CLIP-feature) "
                       "captioner")
    # Shipped weights keep their CLIP inside (weights/captioner/clip); a training workdir
    # names the CLIP it was trained on, relative to itself.
    self.clip = load_clip(clip_workdir_of(workdir, self.captioner.sidecar))
    self.workdir = workdir
    self.batch = batch
    self.beam = beam
    self.max_len = max_len or self.captioner.config.max_len
    graphdef = self.clip.graphdef

    @jax.jit
    def encode(state, images):
      f = nnx.merge(graphdef, state).encode_image(infer.normalize_uint8(images),
                                                  return_grid=True)
      return f.grid, f.embedding

    self._encode = encode
    self._encode_text = infer.make_encoders(graphdef)[1]
    self.grounded = manifest_grounded(workdir) if grounded is None else float(grounded)
    if not 0.0 <= self.grounded < 1.0:
      raise ValueError(f"grounded={self.grounded}: a probability threshold in [0, 1)")
    self._object_probs = (grounded_lib.make_object_probabilities(graphdef)
                          if self.grounded > 0 else None)

  @property
  def image_size(self) -> int:
    """The CLIP's input side, pixels."""
    return self.clip.image_size

  @property
  def trained_size(self) -> int:
    """The side of the views the captioner was trained on, pixels (its run's data.size;
    the CLIP's input side for sidecars without one)."""
    d = (self.captioner.sidecar.get("config") or {}).get("data") or {}
    return int(d.get("size") or self.image_size)

  def resolution_note(self, camera_side: int) -> str | None:
    """None when frames of `camera_side` pixels reach the model as it was trained (no
    resize); else a sentence saying what is resized to what."""
    if camera_side == self.image_size == self.trained_size:
      return None
    return (f"the captioner was trained on {self.trained_size}x{self.trained_size} views (CLIP "
            f"input {self.image_size}x{self.image_size}); the agent's {camera_side}x"
            f"{camera_side} frames are resized to {self.image_size}x{self.image_size}")

  def encode(self, frames: np.ndarray) -> ViewFeatures:
    """CLIP features of uint8 [N, S, S, 3] frames at `image_size` (`resize_frames`)."""
    frames = np.asarray(frames)
    s = self.image_size
    if frames.ndim != 4 or frames.shape[1:] != (s, s, 3) or frames.dtype != np.uint8:
      raise ValueError(f"frames: expected uint8 [N, {s}, {s}, 3] (resize_frames), got "
                       f"{frames.dtype} {frames.shape}")
    grids, embs = [], []
    for i in range(0, len(frames), self.batch):
      part = frames[i:i + self.batch]
      g, e = self._encode(self.clip.state, jnp.asarray(_pad_to(part, self.batch)))
      grids.append(g[:len(part)])
      embs.append(np.asarray(e)[:len(part)])
    if not grids:
      shapes = jax.eval_shape(self._encode, self.clip.state,
                              jax.ShapeDtypeStruct((self.batch, s, s, 3), jnp.uint8))
      return ViewFeatures(jnp.zeros((0,) + shapes[0].shape[1:], jnp.float32),
                          np.zeros((0,) + shapes[1].shape[1:], np.float32))
    return ViewFeatures(jnp.concatenate(grids), np.concatenate(embs).astype(np.float32))

  def activation(self, frames: np.ndarray) -> np.ndarray:
    """float32 [N] the activation speaker's scalar of each frame: the mean of its projected
    image embedding (`speaker.activation_value` of the same frames)."""
    return self.encode(frames).embedding.mean(axis=-1).astype(np.float32)

  def captions(self, grid: jax.Array) -> list[str]:
    """Captions of views from their CLIP grid tokens [N, G, F] (greedy or beam search)."""
    if grid.shape[0] == 0:
      return []
    grid = jnp.asarray(grid)
    probs = None
    if self._object_probs is not None:
      probs = jnp.asarray(infer.batched(self._object_probs, (self.clip.state,),
                                        np.asarray(grid), self.batch))
    feats = infer.Features(grid, None, None, probs)
    return infer.caption_split(self.captioner.graphdef, self.captioner.params, feats,
                               self.captioner.tokenizer, self.max_len, self.batch,
                               beam=self.beam, grounded=self.grounded)

  def clip_s(self, embedding: np.ndarray, texts: list[str]) -> np.ndarray:
    """float64 [N] CLIP-S (Hessel et al. 2021, w = 2.5) of each view with its caption.

    Args:
      embedding: float [N, P] image embeddings (`ViewFeatures.embedding`; any scale).
      texts: N captions.
    """
    from jaxplore.eval import episode as episode_metrics
    embedding = np.asarray(embedding)
    if len(texts) != len(embedding):
      raise ValueError(f"texts: expected {len(embedding)} captions (one per view), got "
                       f"{len(texts)}")
    if not texts:
      return np.zeros(0, np.float64)
    ids = tok_lib.encode_captions(self.clip.tokenizer, list(texts), self.clip.text_len)
    txt = infer.batched(self._encode_text, (self.clip.state,), ids, self.batch)
    return episode_metrics.clip_scores(embedding, txt)

  def warm(self) -> None:
    """Compiles the CLIP, decoder and text encoder for the batch shape (one padded call
    each), so timings after it exclude compilation."""
    s = self.image_size
    feats = self.encode(np.zeros((1, s, s, 3), np.uint8))
    texts = self.captions(feats.grid)
    self.clip_s(feats.embedding, texts)

  def __call__(self, rgb: np.ndarray) -> list[str]:
    """Captions of raw uint8 frames [B, H, W, 3] of any size (resized on device)."""
    frames = np.asarray(jax.jit(resize_frames, static_argnums=1)(jnp.asarray(rgb),
                                                                 self.image_size))
    return self.captions(self.encode(frames).grid)
