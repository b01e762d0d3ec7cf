"""A trained CLIP and captioner, rebuilt from their checkpoints without the training code.

    clip = load_clip("runs/clip-tiny")              # a `jaxplore train clip` workdir
    cap = load_captioner("runs/captioner-tiny")     # a `jaxplore train captioner` workdir
    clip = load_clip(clip_workdir_of("weights/captioner", cap.sidecar))   # its CLIP

Each sidecar holds the model's config (`CLIPConfig` / `CaptionerConfig` as JSON) and names the
tokenizer folder next to the checkpoints. The parameter shapes come from `nnx.eval_shape` of
the model constructor (nothing is initialised); the arrays from the checkpoint's `params/`
(and, for the CLIP, `rest/`: BatchNorm statistics) entries, so a training state's optimiser
entries are not read.

Paths in a sidecar are relative to the workdir that holds it (`tokenizer`, and the
captioner's `clip_workdir`, e.g. "../clip-tiny"), so a workdir moved with its CLIP, or
shipped weights (weights/captioner/, whose CLIP is in clip/), load from any working directory
and any clone. Sidecars of older runs hold an absolute `clip_workdir`; it is still read.

Reading never creates a folder (`Checkpointer(create=False)`). Every expected failure is a
`WeightsError` (a ValueError, so the CLI prints it as one line): a missing folder or
checkpoint, a damaged checkpoint or sidecar, a tokenizer that is missing, unreadable or of
another size than the model's vocabulary; each message names the path and the fix.
`CheckpointMismatchError` (also a ValueError) is kept for arrays that do not fit the model.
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
SHIPPED_CLIP_DIR = "clip"               # shipped weights keep their CLIP in this sub-folder


class WeightsError(ValueError):
  """Caption weights that cannot be used: missing, damaged, or not what the model needs.

  The message is one line naming the path and the fix.
  """


def _read_sidecar(workdir: str, step: int | None, kind: str, what: str, command: str,
                  keys: tuple[str, ...]) -> tuple[ckpt_lib.Checkpointer, int, dict]:
  """(open checkpointer, step, sidecar) of a `kind` checkpoint with `keys`, or WeightsError."""
  fix = f"pass the workdir of `{command}` (or shipped weights, weights/captioner)"
  if not os.path.isdir(workdir):
    raise WeightsError(f"{workdir}: no such folder. Fix: {fix}")
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None, create=False)
  try:
    try:
      step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, kind, what, command)
    except FileNotFoundError as err:
      raise WeightsError(f"{err}. Fix: {fix}") from None
    except ckpt_lib.StorageError as err:
      raise WeightsError(str(err)) from None
    except ckpt_lib.CheckpointMismatchError as err:
      raise WeightsError(str(err)) from None
    if not isinstance(side, dict):
      raise WeightsError(f"{ckpt.step_dir(step)}/sidecar is not a JSON object. Fix: {fix}")
    missing = [k for k in keys if k not in side]
    if missing:
      raise WeightsError(
          f"{ckpt.step_dir(step)}/sidecar lacks {', '.join(repr(k) for k in missing)}: it was "
          f"not written by `{command}` (or was edited). Fix: {fix}")
  except BaseException:
    ckpt.close()
    raise
  return ckpt, step, side


def _restore(ckpt: ckpt_lib.Checkpointer, step: int, like: dict) -> dict:
  try:
    return ckpt_lib.restore_like(ckpt, step, like)
  except ckpt_lib.StorageError as err:
    raise WeightsError(str(err)) from None


def _model_config(cls, d, where: str):
  try:
    return ckpt_lib.config_from_json(cls, d)
  except (TypeError, ValueError, AttributeError) as err:
    raise WeightsError(f"{where}/sidecar holds no valid {cls.__name__} ({err}). Fix: retrain, "
                       "or restore the sidecar the run wrote") from None


def _tokenizer(workdir: str, name: str, vocab_size: int, owner: str):
  """The tokenizer folder `name` of `workdir`, checked against the model's vocabulary."""
  path = os.path.join(workdir, name)
  tok = tok_lib.load_tokenizer(path)
  if len(tok) != vocab_size:
    raise WeightsError(
        f"{path} has {len(tok)} tokens but the {owner}'s vocabulary is {vocab_size}: the "
        "tokenizer folder was replaced after training. Fix: restore the tokenizer/ the run "
        "wrote (its tokenizer.json), or retrain")
  return tok


def clip_workdir_of(workdir: str, sidecar: dict) -> str:
  """The CLIP a captioner of `workdir` was trained on.

  Shipped weights' own `clip/` first; else the sidecar's `clip_workdir`, relative to
  `workdir` (absolute in sidecars of older runs).

  Raises:
    WeightsError: no such CLIP folder (naming where it was looked for and the fix).
  """
  shipped = os.path.join(workdir, SHIPPED_CLIP_DIR)
  if os.path.isdir(os.path.join(shipped, "checkpoints")):
    return shipped
  rel = sidecar.get("clip_workdir")
  if not rel:
    raise WeightsError(f"{workdir}: the sidecar names no clip_workdir and there is no "
                       f"{shipped}. Fix: retrain the captioner, or put its CLIP in {shipped}")
  path = os.path.normpath(os.path.join(workdir, rel))   # an absolute rel stays itself
  if not os.path.isdir(path):
    raise WeightsError(
        f"{workdir} was trained on the CLIP of {path}, which does not exist. Fix: move the "
        f"CLIP workdir back there, or copy it (checkpoints/ and tokenizer/) into {shipped}")
  return path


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
    WeightsError: no such folder or checkpoint, not a CLIP checkpoint, a damaged
      checkpoint or sidecar, a missing tokenizer or one of another size (module docstring).
    checkpoint.CheckpointMismatchError: its arrays don't fit the sidecar's model.
  """
  ckpt, step, side = _read_sidecar(workdir, step, CLIP_KIND, "CLIP", "jaxplore train clip",
                                   ("clip", "tokenizer", "text_len"))
  try:
    cfg = _model_config(clip_lib.CLIPConfig, side["clip"], ckpt.step_dir(step))
    graphdef, params, rest = abstract_clip(cfg)
    like = _restore(ckpt, step, {"params": params, "rest": rest})
  finally:
    ckpt.close()
  graphdef, state = nnx.split(nnx.merge(graphdef, like["params"], like["rest"]))
  tok = _tokenizer(workdir, side["tokenizer"], cfg.text.vocab_size, "CLIP")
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
    WeightsError: no such folder or checkpoint, not a captioner checkpoint, a damaged
      checkpoint or sidecar, a missing tokenizer or one whose size is not the captioner's
      vocab_size (module docstring).
    checkpoint.CheckpointMismatchError: its arrays don't fit the model its sidecar describes
      (the message lists the parameters and the fix).
  """
  ckpt, step, side = _read_sidecar(workdir, step, CAPTIONER_KIND, "captioner",
                                   "jaxplore train captioner",
                                   ("captioner", "tokenizer", "features", "max_objects"))
  try:
    cfg = _model_config(cap_lib.CaptionerConfig, side["captioner"], ckpt.step_dir(step))
    graphdef, params = abstract_captioner(cfg)
    params = _restore(ckpt, step, {"params": params})["params"]
  finally:
    ckpt.close()
  tok = _tokenizer(workdir, side["tokenizer"], cfg.vocab_size, "captioner")
  return LoadedCaptioner(graphdef, params, cfg, tok, side, step)
