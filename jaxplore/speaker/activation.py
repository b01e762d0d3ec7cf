"""The activation speaker's scalar from our CLIP image tower, and its calibration.

The paper (Sec. III-C): "we consider a CNN-based visual encoder and thus take the feature maps
from the last convolutional block, projected into a d-dimensional vector. This vector is then
averaged, and the speaker policy is activated if its average is above a certain threshold A".

Ours: the frame goes through our CLIP's image tower (`caption/clip.py`) in eval mode. For the
modified-ResNet tower (the paper's CNN case) the last conv block's feature map [h, w, C] is
projected to the d = projection_dim embedding by the tower's own attention pool (CLIP's
projection of the conv features: mean-token query over the grid, then c_proj), and the
activation is the mean of that d-vector. A ViT tower is accepted too (the mean of its
projected [CLS] embedding), as a documented extension: it has no conv feature map.

Calibration. A = 4.5 / 5.0 / 5.5 belong to the authors' encoder; ours has another scale. We
map each paper threshold to ours by quantile matching: the paper reports the loquacity each A
gives (Tables 3-4: Gibson 87.79 / 51.13 / 2.20 %, MP3D 82.05 / 46.28 / 1.28 %), i.e. the
fraction of episode steps whose activation is >= A. Our threshold for A is the value that the
same fraction of our views reaches: the (1 - Loq/100) quantile of our encoder's activations
over the views of an episode set (every step of the family's evaluation episodes, whatever the
speaker: the activation depends only on the frame). So our "A >= 5.0" speaks on 51.13 % of
small-apartment steps (46.28 % on large ones), as the paper's did, and the three thresholds
keep the paper's ordering.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxplore.caption import data as data_lib

PAPER_A: tuple[float, ...] = (4.5, 5.0, 5.5)
# Loq (%) of the A >= 4.5 / 5.0 / 5.5 rows of Tables 3 (Gibson) and 4 (MP3D); the speaker's
# firing rate does not depend on the captioner, so both captioner columns share it.
PAPER_ACTIVATION_LOQ: dict[str, dict[float, float]] = {
    "small": {4.5: 87.79, 5.0: 51.13, 5.5: 2.20},
    "large": {4.5: 82.05, 5.0: 46.28, 5.5: 1.28},
}


def preprocess(rgb: jax.Array, image_size: int) -> jax.Array:
  """uint8 [H, W, 3] frame -> float32 [image_size, image_size, 3] CLIP-normalised (jittable).

  Resized with antialiased bicubic interpolation (PIL's BICUBIC, which the captioner's frames
  use, is the same kernel family) when the size differs.
  """
  x = jnp.asarray(rgb).astype(jnp.float32) / 255.0
  if x.shape[:2] != (image_size, image_size):
    x = jax.image.resize(x, (image_size, image_size, 3), method="cubic", antialias=True)
    x = jnp.clip(x, 0.0, 1.0)
  return (x - data_lib.CLIP_MEAN) / data_lib.CLIP_STD


def activation_value(graphdef: nnx.GraphDef, state, rgb: jax.Array) -> jax.Array:
  """The activation speaker's scalar for one frame (pure; jit/vmap at the caller).

  Args:
    graphdef, state: `nnx.split(clip_model)` of a `caption.clip.CLIP` (e.g. `LoadedCLIP.graphdef,
      .state` of `train.clip.load_clip`); merged here, inside the caller's trace.
    rgb: uint8 [H, W, 3] frame (any size; resized to the CLIP's image size).

  Returns:
    [] float32: mean over the d = projection_dim components of the image embedding, i.e. of
    the last conv feature map projected by the attention pool (ResNet tower).
  """
  model = nnx.merge(graphdef, state)
  size = model.cfg.vision.image_size
  x = preprocess(rgb, size)[None]
  feats = model.encode_image(x, return_grid=True)
  return jnp.mean(feats.embedding[0]).astype(jnp.float32)


def calibrate_activation(values: Sequence[float] | np.ndarray, family: str) -> dict[float, float]:
  """Maps the paper's A thresholds onto our encoder by matching loquacity (module docstring).

  Args:
    values: our activations (`activation_value`) of the views of an episode set, any shape
      (flattened); at least 2 finite values.
    family: 'small' (the paper's Gibson row) or 'large' (MP3D).

  Returns:
    {A: threshold on our scale} for A in (4.5, 5.0, 5.5): the (1 - Loq_A / 100) quantile of
    `values` (numpy's linear interpolation), so `activation >= threshold` holds for Loq_A % of
    them (up to ties and 1/len(values)).

  Raises:
    ValueError: unknown family, too few or non-finite values.
  """
  if family not in PAPER_ACTIVATION_LOQ:
    raise ValueError(f"family={family!r}: expected one of {sorted(PAPER_ACTIVATION_LOQ)}")
  v = np.asarray(values, np.float64).reshape(-1)
  if v.size < 2:
    raise ValueError(f"values: need at least 2 activations to calibrate, got {v.size}")
  if not np.all(np.isfinite(v)):
    raise ValueError(f"values: {int(np.sum(~np.isfinite(v)))} of {v.size} activations are "
                     "not finite")
  loq = PAPER_ACTIVATION_LOQ[family]
  return {a: float(np.quantile(v, 1.0 - loq[a] / 100.0)) for a in PAPER_A}
