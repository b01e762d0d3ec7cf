"""Captions of the agent's own frames, for `jaxplore explore` (the evaluation loop's captioner).

Until the speaker policies exist, the explore job captions its view every k steps. Frames go
through the trained CLIP's grid features and the trained captioner's greedy decoder in
fixed-size batches (one compiled shape), as DESIGN.md decision 7 asks.
"""
from __future__ import annotations

import os

import jax
import numpy as np
from flax import nnx
from PIL import Image

from jaxplore.train import captioner as captioner_job
from jaxplore.train import clip as clip_job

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


class LiveCaptioner:
  """Greedy captions of raw uint8 RGB frames [B, H, W, 3] with a trained grid captioner."""

  def __init__(self, workdir: str, batch: int = 8, max_len: int | None = None):
    self.captioner = captioner_job.load_captioner(workdir)
    if self.captioner.config.kind != "grid":
      raise ValueError(f"{workdir} holds a {self.captioner.config.kind!r} captioner; explore "
                       "captions whole frames, so pass a grid (CLIP-feature) captioner")
    # Shipped weights keep their CLIP inside (weights/captioner/clip); a training workdir
    # names the CLIP it was trained on.
    clip_dir = os.path.join(workdir, "clip")
    if not os.path.isdir(clip_dir):
      clip_dir = self.captioner.sidecar.get("clip_workdir", "")
    self.clip = clip_job.load_clip(clip_dir)
    self.batch = batch
    self.max_len = max_len or self.captioner.config.max_len
    graphdef = self.clip.graphdef

    @jax.jit
    def grid(states, images):
      return nnx.merge(graphdef, *states).encode_image(
          clip_job.normalize_uint8(images), return_grid=True).grid

    self._grid = grid

  def __call__(self, rgb: np.ndarray) -> list[str]:
    size = self.clip.image_size
    frames = np.stack([np.asarray(Image.fromarray(np.asarray(f)).resize((size, size),
                                                                         Image.BICUBIC))
                       for f in rgb])
    grid = jax.numpy.asarray(clip_job.batched(self._grid, (self.clip.state,), frames, self.batch))
    feats = captioner_job.Features(grid, None, None)
    return captioner_job.caption_split(self.captioner.graphdef, self.captioner.params, feats,
                                       self.captioner.tokenizer, self.max_len, self.batch)
