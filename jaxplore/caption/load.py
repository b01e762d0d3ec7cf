"""A trained CLIP and captioner, rebuilt from their checkpoints without the training code.

    clip = load_clip("runs/clip-tiny")              # a `jaxplore train clip` workdir
    cap = load_captioner("runs/captioner-tiny")     # a `jaxplore train captioner` workdir

Each sidecar holds the model's config (`CLIPConfig` / `CaptionerConfig` as JSON) and names the
tokenizer folder next to the checkpoints. The parameter shapes come from `nnx.eval_shape` of
the model constructor (nothing is initialised); the arrays from the checkpoint's `params/`
(and, for the CLIP, `rest/`: BatchNorm statistics) entries, so a training state's optimiser
entries are not read.
"""
from __future__ import annotations

import os
from typing import Any, NamedTuple

from flax import nnx

from jaxplore import checkpoint as ckpt_lib
from jaxplore.caption import captioner as cap_lib
from jaxplore.caption import clip as clip_lib
from jaxplore.caption import tokenizer as tok_lib

CLIP_KIND = "jaxplore.clip"             # sidecar "kind" of a `jaxplore train clip` checkpoint
CAPTIONER_KIND = "jaxplore.captioner"   # ... of a `jaxplore train captioner` checkpoint


class LoadedCLIP(NamedTuple):
  """A trained CLIP: `graphdef, state = nnx.split(model)`, its tokenizer and sizes."""
  graphdef: Any
  state: Any
  tokenizer: Any
  config: clip_lib.CLIPConfig
  text_len: int
  image_size: int
  sidecar: dict


def abstract_clip(cfg: clip_lib.CLIPConfig):
  """(graphdef, params, rest) of the CLIP `cfg`, as ShapeDtypeStructs (nothing drawn)."""
  return nnx.split(nnx.eval_shape(lambda: clip_lib.make_clip(cfg)), nnx.Param, ...)


def abstract_captioner(cfg: cap_lib.CaptionerConfig):
  """(graphdef, params) of the captioner `cfg`, as ShapeDtypeStructs (nothing drawn)."""
  return nnx.split(nnx.eval_shape(lambda: cap_lib.make_captioner(cfg)))


def load_clip(workdir: str, step: int | None = None) -> LoadedCLIP:
  """Rebuilds the CLIP of a `jaxplore train clip` workdir from its sidecar and tokenizer.

  Raises:
    FileNotFoundError: no checkpoint in workdir.
    checkpoint.CheckpointMismatchError: not a CLIP checkpoint, its arrays don't fit the
      sidecar's model, or its tokenizer was replaced.
    checkpoint.StorageError: the checkpoint cannot be read.
  """
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None, create=False)
  try:
    step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, CLIP_KIND, "CLIP",
                                               "jaxplore train clip")
    cfg = ckpt_lib.config_from_json(clip_lib.CLIPConfig, side["clip"])
    graphdef, params, rest = abstract_clip(cfg)
    like = ckpt_lib.restore_like(ckpt, step, {"params": params, "rest": rest})
  finally:
    ckpt.close()
  graphdef, state = nnx.split(nnx.merge(graphdef, like["params"], like["rest"]))
  tok = tok_lib.load_tokenizer(os.path.join(workdir, side["tokenizer"]))
  if len(tok) != cfg.text.vocab_size:
    raise ckpt_lib.CheckpointMismatchError(
        f"{workdir}/{side['tokenizer']} has {len(tok)} tokens but the CLIP's vocabulary is "
        f"{cfg.text.vocab_size}: the tokenizer folder was replaced after training")
  return LoadedCLIP(graphdef, state, tok, cfg, side["text_len"], cfg.vision.image_size, side)


class LoadedCaptioner(NamedTuple):
  """A trained captioner: `graphdef, params = nnx.split(model)`, its tokenizer, the step."""
  graphdef: Any
  params: Any
  config: cap_lib.CaptionerConfig
  tokenizer: Any
  sidecar: dict
  step: int


def load_captioner(workdir: str, step: int | None = None) -> LoadedCaptioner:
  """Rebuilds the captioner of a `jaxplore train captioner` workdir from its sidecar.

  Raises:
    FileNotFoundError: no checkpoint.
    checkpoint.CheckpointMismatchError: not a captioner checkpoint, or its arrays don't fit
      the model its sidecar describes (the message lists the parameters and the fix).
    checkpoint.StorageError: the checkpoint cannot be read.
  """
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None, create=False)
  try:
    step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, CAPTIONER_KIND, "captioner",
                                               "jaxplore train captioner")
    cfg = ckpt_lib.config_from_json(cap_lib.CaptionerConfig, side["captioner"])
    graphdef, params = abstract_captioner(cfg)
    params = ckpt_lib.restore_like(ckpt, step, {"params": params})["params"]
  finally:
    ckpt.close()
  tok = tok_lib.load_tokenizer(os.path.join(workdir, side["tokenizer"]))
  return LoadedCaptioner(graphdef, params, cfg, tok, side, step)
