"""`jaxplore train clip`: our CLIP trained contrastively on the described views.

    from jaxplore.train import config as config_lib, clip
    cfg = config_lib.load_config("configs/clip/tiny.py", ["--config.total_steps=8"])
    summary = clip.train(cfg, "runs/clip-tiny")
    loaded = jaxplore.caption.load.load_clip("runs/clip-tiny")   # no training code needed

Data: `config.data.{train,val}_dir` name COCO-format described-views folders
(`jaxplore.caption.views`). A folder without `captions.json` is *generated* first
(`caption.views.ensure_views`), so a fresh machine needs no separate data step (generation
is deterministic in the data.* keys).

Tokenizer: a WordPiece tokenizer is trained on the train captions and saved in
`workdir/tokenizer`; a resumed run loads that one instead (the vocabulary fixes the shapes
of the text embedding, so it must not change under a checkpoint).

One call of the jitted `update` runs `log_every` contrastive steps in a `lax.scan` (images
live on device as uint8, normalised inside the step; each step draws `batch_size` distinct
images and one of each image's captions at random), state donated. The host loop is
`train.loop.run`: the val retrieval (recall@1/5 image->text and text->image, every reference
caption a query), checkpoints of {params, rest (BatchNorm statistics), opt_state, step},
resume, logs, the non-finite stop. Batches are keyed by `fold_in(seed, step)`, so a resumed
run draws the same batches as an uninterrupted one.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from jaxplore import checkpoint as ckpt_lib
from jaxplore.caption import clip as clip_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.caption.infer import batched, make_encoders, normalize_uint8
from jaxplore.caption.load import CLIP_KIND, abstract_clip
from jaxplore.caption.views import ensure_views
from jaxplore.train import loop

TOKENIZER_DIR = "tokenizer"


# ------------------------------------------------------------------------------------------
# Data.


class CaptionTable(NamedTuple):
  """Every reference caption of a dataset, tokenised.

  ids: int32 [M, L] ([BOS] .. [EOS] [PAD]..); owner: int32 [M] image index of each row;
  start, count: int32 [N] first row and number of rows of each image.
  """
  ids: np.ndarray
  owner: np.ndarray
  start: np.ndarray
  count: np.ndarray


def caption_table(ds: data_lib.CaptionDataset, tokenizer, max_len: int) -> CaptionTable:
  counts = np.array([len(c) for c in ds.captions], np.int32)
  flat = [c for caps in ds.captions for c in caps]
  ids = tok_lib.encode_captions(tokenizer, flat, max_len)
  owner = np.repeat(np.arange(len(ds), dtype=np.int32), counts)
  start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
  return CaptionTable(ids, owner, start, counts)


# ------------------------------------------------------------------------------------------
# Config -> model.


def model_config(config: ml_collections.ConfigDict, vocab_size: int) -> clip_lib.CLIPConfig:
  """The CLIPConfig of `config.model` (image side = data.size, text length = text_len)."""
  m = config.model
  v = dict(m.vision)
  v["resnet_layers"] = tuple(v["resnet_layers"])
  vision = clip_lib.VisionConfig(image_size=config.data.size, **v)
  if vision.kind == "vit" and vision.image_size % vision.patch_size:
    raise ValueError(f"data.size={vision.image_size} must be a multiple of "
                     f"model.vision.patch_size={vision.patch_size}")
  text = clip_lib.TextConfig(vocab_size=vocab_size, max_position_embeddings=config.text_len,
                             eos_token_id=tok_lib.EOS_ID, pooling="eos", **dict(m.text))
  return clip_lib.CLIPConfig(vision=vision, text=text, projection_dim=m.projection_dim)


def make_optimizer(config: ml_collections.ConfigDict) -> optax.GradientTransformation:
  """CLIP's AdamW (`clip.make_clip_optimizer`) under linear warm-up + cosine decay."""
  o = config.optim
  sched = optax.warmup_cosine_decay_schedule(
      0.0, o.learning_rate, max(1, min(o.warmup_steps, config.total_steps)),
      max(config.total_steps, o.warmup_steps + 1))
  return clip_lib.make_clip_optimizer(sched, o.weight_decay)


def _validate(config):
  for name in ("total_steps", "log_every", "eval_every", "checkpoint_every"):
    if config[name] < 1:
      raise ValueError(f"{name}={config[name]} must be >= 1")
  for name in ("eval_every", "checkpoint_every", "total_steps"):
    if config[name] % config.log_every:
      raise ValueError(f"{name}={config[name]} must be a multiple of log_every="
                       f"{config.log_every} (one jitted call runs log_every steps)")


# ------------------------------------------------------------------------------------------
# Jitted pieces.


def make_update(graphdef, tx, batch_size: int, steps: int):
  """update(state, images u8 [N,H,W,3], ids [M,L], start [N], count [N], key)
  -> (state, {'loss': [steps], 'params_finite': []}). Jitted, state donated.

  state = {'params', 'rest', 'opt_state', 'step'}. Each step draws `batch_size` distinct
  images (a random permutation's head: duplicates would be false negatives of InfoNCE) and
  one random caption of each.
  """
  def update(state, images, ids, start, count, key):
    def body(st, _):
      # Keyed by the global step, so a resumed run draws the same batches.
      k = jax.random.fold_in(key, st["step"])
      k1, k2 = jax.random.split(k)
      idx = jax.random.permutation(k1, images.shape[0])[:batch_size]
      pick = jax.random.randint(k2, (batch_size,), 0, count[idx])
      x = normalize_uint8(images[idx])
      params, rest, opt, m = clip_lib.clip_train_step(graphdef, tx, st["params"], st["rest"],
                                                      st["opt_state"], x, ids[start[idx] + pick])
      return dict(params=params, rest=rest, opt_state=opt, step=st["step"] + 1), m["loss"]

    state, loss = jax.lax.scan(body, state, None, length=steps)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                for x in jax.tree.leaves(state["params"])]))
    return state, {"loss": loss, "params_finite": finite}

  return jax.jit(update, donate_argnums=0)


def retrieval(enc_img, enc_txt, state, images: np.ndarray, table: CaptionTable,
              chunk: int) -> dict:
  """Val recall@1/5: {'val/i2t_R@1', 'val/i2t_R@5', 'val/t2i_R@1', 'val/t2i_R@5'}."""
  img = batched(enc_img, state, images, chunk)
  txt = batched(enc_txt, state, table.ids, chunk)
  r = clip_lib.retrieval_recall(img, txt, ks=(1, 5), txt_to_img=table.owner)
  return {f"val/{k}": v for k, v in r.items()}


# ------------------------------------------------------------------------------------------
# The job.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) our CLIP; returns a summary dict. Not jittable (host loop).

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
    checkpoint.StorageError: a folder cannot be written or read (one line: path and fix).
  """
  _validate(config)
  ckpt_lib.check_writable(workdir)
  d = config.data
  train_ds = ensure_views(d.train_dir, "train", d.train_count, d.family, d.size, d.seed)
  val_ds = ensure_views(d.val_dir, "val", d.val_count, d.family, d.size, d.seed)

  tok_dir = os.path.join(workdir, TOKENIZER_DIR)
  if os.path.isfile(os.path.join(tok_dir, "tokenizer.json")):
    tokenizer = tok_lib.load_tokenizer(tok_dir)
  else:
    tokenizer = tok_lib.train_tokenizer([c for caps in train_ds.captions for c in caps],
                                        vocab_size=config.vocab_size)
    try:
      tok_lib.save_tokenizer(tokenizer, tok_dir)
    except OSError as err:
      raise ckpt_lib.storage_error(err, tok_dir) from None
  vocab = len(tokenizer)
  cfg = model_config(config, vocab)
  if config.batch_size > len(train_ds):
    raise ValueError(f"batch_size={config.batch_size} > {len(train_ds)} train images: a "
                     "batch draws distinct images; lower batch_size or raise data.train_count")

  tx = make_optimizer(config)
  graphdef, _, _ = abstract_clip(cfg)

  def init():
    _, params, rest, opt_state = clip_lib.clip_train_state(
        clip_lib.make_clip(cfg, seed=config.seed), tx)
    return dict(params=params, rest=rest, opt_state=opt_state, step=jnp.int32(0))

  table = caption_table(train_ds, tokenizer, config.text_len)
  val_table = caption_table(val_ds, tokenizer, config.text_len)
  images = jnp.asarray(data_lib.load_uint8(train_ds, d.size))
  val_images = data_lib.load_uint8(val_ds, d.size)
  dev = [jnp.asarray(x) for x in (table.ids, table.start, table.count)]
  update = make_update(graphdef, tx, config.batch_size, config.log_every)
  enc_img, enc_txt = make_encoders(graphdef)
  k_loop = jax.random.key(config.seed)

  def train_call(state, step):
    state, m = update(state, images, *dev, k_loop)
    return loop.Step(state=state, loss=m["loss"], params_finite=m["params_finite"],
                     metrics={"train/loss": m["loss"]})

  def val_metrics(state):
    return retrieval(enc_img, enc_txt, (state["params"], state["rest"]), val_images,
                     val_table, config.val_chunk)

  side = {"kind": CLIP_KIND, "clip": ckpt_lib.config_to_json(cfg), "tokenizer": TOKENIZER_DIR,
          "text_len": config.text_len}
  summary = loop.run(loop.Job(
      name="clip", workdir=workdir, config=config, total_steps=config.total_steps,
      log_every=config.log_every, eval_every=config.eval_every,
      checkpoint_every=config.checkpoint_every, init=init, train=train_call,
      step_of=lambda s: int(s["step"]), sidecar=lambda s: side,
      models=lambda c: {"clip": ckpt_lib.config_to_json(model_config(c, vocab))},
      evaluate=val_metrics, max_seconds=float(config.get("max_seconds", 0.0)),
      max_to_keep=config.max_to_keep, tensorboard=config.tensorboard, progress=progress,
      advice="lower optim.learning_rate"))
  return {**summary, "vocab_size": vocab}
