"""`jaxplore train clip`: our CLIP trained contrastively on the described views.

    from jaxplore.train import config as config_lib, clip
    cfg = config_lib.load_config("configs/clip/tiny.py", ["--config.total_steps=8"])
    summary = clip.train(cfg, "runs/clip-tiny")
    loaded = clip.load_clip("runs/clip-tiny")        # no training code needed

Data: `config.data.{train,val}_dir` name COCO-format described-views folders
(`jaxplore.caption.views`). A folder without `captions.json` is *generated* first with
`generate_views(split, data.{train,val}_count, dir, data.family, data.size, data.seed)`, so a
fresh machine needs no separate data step (generation is deterministic in those arguments).

Tokenizer: a WordPiece tokenizer is trained on the train captions and saved in
`workdir/tokenizer`; a resumed run loads that one instead (the vocabulary fixes the shapes
of the text embedding, so it must not change under a checkpoint).

One call of the jitted `update` runs `log_every` contrastive steps in a `lax.scan` (images
live on device as uint8, normalised inside the step; each step draws `batch_size` distinct
images and one of each image's captions at random), state donated. The host loop (`train`)
is NOT jittable: it checks the losses are finite, logs (JSON lines + TensorBoard), runs the
val retrieval (recall@1/5 image→text and text→image, every reference caption a query) and
checkpoints. Resume is automatic from the latest checkpoint in `workdir` (params, BatchNorm
statistics, optimiser state, step); batches are keyed by `fold_in(seed, step)`, so a resumed
run draws the same batches as an uninterrupted one (bit-identity is not tested).

A non-finite loss or parameters stop training with FloatingPointError; the bad state is never
saved, so the latest checkpoint is the last good one.
"""
from __future__ import annotations

import json
import os
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import nnx
from tqdm import tqdm

from jaxplore.caption import clip as clip_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.report import curves
from jaxplore.train import checkpoint as ckpt_lib
from jaxplore.train.logging import MetricWriter, StepRate

KIND = "jaxplore.clip"
TOKENIZER_DIR = "tokenizer"


# ------------------------------------------------------------------------------------------
# Data.


def ensure_views(folder: str, split: str, count: int, family: str, size: int,
                 seed: int) -> data_lib.CaptionDataset:
  """The described-views folder `folder`, generated first if it has no captions.json."""
  if not os.path.isfile(os.path.join(folder, "captions.json")):
    from jaxplore.caption.views import generate_views
    print(f"generating {count} {family}/{split} views ({size}x{size}, seed {seed}) "
          f"in {folder}", flush=True)
    generate_views(split, count, folder, family=family, size=size, seed=seed,
                   progress=True)
  ds = data_lib.load_caption_folder(folder)
  if len(ds) == 0:
    raise ValueError(f"{folder}/captions.json has no captioned images")
  return ds


def load_uint8(ds: data_lib.CaptionDataset, size: int) -> np.ndarray:
  """uint8 [N, size, size, 3] RGB (4x less device memory than normalised float32)."""
  x = data_lib.load_images(ds.image_paths, size, normalize=False)
  return np.round(x * 255.0).astype(np.uint8)


def normalize_uint8(images: jax.Array) -> jax.Array:
  """uint8 [..., 3] → float32 CLIP-normalised (jittable)."""
  x = images.astype(jnp.float32) / 255.0
  return (x - data_lib.CLIP_MEAN) / data_lib.CLIP_STD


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


def make_encoders(graphdef):
  """(encode_images(states, uint8 [B,H,W,3]), encode_text(states, ids [B,L])) → normalised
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


def batched(fn, state, x: np.ndarray, chunk: int) -> np.ndarray:
  """fn(state, x[i:i+chunk]) over x, the last chunk padded (one compiled shape)."""
  n = len(x)
  out = []
  for i in range(0, n, chunk):
    part = x[i:i + chunk]
    k = len(part)
    if k < chunk:
      part = np.concatenate([part, np.repeat(part[-1:], chunk - k, axis=0)])
    out.append(np.asarray(fn(state, jnp.asarray(part)))[:k])
  return np.concatenate(out)


def retrieval(enc_img, enc_txt, state, images: np.ndarray, table: CaptionTable,
              chunk: int) -> dict:
  """Val recall@1/5: {'val/i2t_R@1', 'val/i2t_R@5', 'val/t2i_R@1', 'val/t2i_R@5'}."""
  img = batched(enc_img, state, images, chunk)
  txt = batched(enc_txt, state, table.ids, chunk)
  r = clip_lib.retrieval_recall(img, txt, ks=(1, 5), txt_to_img=table.owner)
  return {f"val/{k}": v for k, v in r.items()}


# ------------------------------------------------------------------------------------------
# Loading a trained CLIP without the training code.


class LoadedCLIP(NamedTuple):
  """A trained CLIP: `graphdef, state = nnx.split(model)`, its tokenizer and sizes."""
  graphdef: Any
  state: Any
  tokenizer: Any
  config: clip_lib.CLIPConfig
  text_len: int
  image_size: int
  sidecar: dict


def load_clip(workdir: str, step: int | None = None) -> LoadedCLIP:
  """Rebuilds the CLIP of a `jaxplore train clip` workdir from its sidecar and tokenizer.

  Raises:
    FileNotFoundError: no checkpoint in workdir.
    checkpoint.CheckpointMismatchError: the arrays don't fit the sidecar's model.
  """
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None)
  try:
    step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, KIND, "CLIP", "jaxplore train clip")
    cfg = ckpt_lib.config_from_json(clip_lib.CLIPConfig, side["clip"])
    graphdef, params, rest = nnx.split(clip_lib.make_clip(cfg), nnx.Param, ...)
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


# ------------------------------------------------------------------------------------------
# The host loop.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) our CLIP; returns a summary dict. Not jittable (host loop).

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
  """
  _validate(config)
  d = config.data
  train_ds = ensure_views(d.train_dir, "train", d.train_count, d.family, d.size, d.seed)
  val_ds = ensure_views(d.val_dir, "val", d.val_count, d.family, d.size, d.seed)

  tok_dir = os.path.join(workdir, TOKENIZER_DIR)
  if os.path.isfile(os.path.join(tok_dir, "tokenizer.json")):
    tokenizer = tok_lib.load_tokenizer(tok_dir)
  else:
    tokenizer = tok_lib.train_tokenizer([c for caps in train_ds.captions for c in caps],
                                        vocab_size=config.vocab_size)
    tok_lib.save_tokenizer(tokenizer, tok_dir)
  cfg = model_config(config, len(tokenizer))
  if config.batch_size > len(train_ds):
    raise ValueError(f"batch_size={config.batch_size} > {len(train_ds)} train images: a "
                     "batch draws distinct images; lower batch_size or raise data.train_count")

  tx = make_optimizer(config)
  graphdef, params, rest, opt_state = clip_lib.clip_train_state(
      clip_lib.make_clip(cfg, seed=config.seed), tx)
  state = dict(params=params, rest=rest, opt_state=opt_state, step=jnp.int32(0))
  side = {"kind": KIND, "clip": ckpt_lib.config_to_json(cfg), "tokenizer": TOKENIZER_DIR,
          "text_len": config.text_len, "config": json.loads(config.to_json())}

  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=config.max_to_keep)
  writer = MetricWriter(workdir, tensorboard=config.tensorboard)
  try:
    if ckpt.latest_step() is not None:
      state = jax.tree.map(jnp.asarray, ckpt.restore(state))
    start = int(state["step"])
    if start > config.total_steps:
      raise ValueError(f"workdir {workdir} holds step {start} > total_steps="
                       f"{config.total_steps}; raise total_steps or use a fresh workdir")

    table = caption_table(train_ds, tokenizer, config.text_len)
    val_table = caption_table(val_ds, tokenizer, config.text_len)
    images = jnp.asarray(load_uint8(train_ds, d.size))
    val_images = load_uint8(val_ds, d.size)
    dev = [jnp.asarray(x) for x in (table.ids, table.start, table.count)]
    update = make_update(graphdef, tx, config.batch_size, config.log_every)
    enc_img, enc_txt = make_encoders(graphdef)
    k_loop = jax.random.key(config.seed)

    def val_metrics(st):
      return retrieval(enc_img, enc_txt, (st["params"], st["rest"]), val_images, val_table,
                       config.val_chunk)

    step, last, last_val = start, {}, {}
    t0 = time.time()
    rate = StepRate()
    bar = tqdm(total=config.total_steps, initial=start, desc="train clip", unit="step",
               disable=not progress)
    while step < config.total_steps:
      t_call = time.perf_counter()
      state, m = update(state, images, *dev, k_loop)
      m = jax.device_get(m)
      rate.add(len(m["loss"]), time.perf_counter() - t_call)
      loss = np.asarray(m["loss"])
      if not (np.all(np.isfinite(loss)) and bool(m["params_finite"])):
        bad = step + 1 + int(np.argmax(~np.isfinite(loss))) if not np.all(
            np.isfinite(loss)) else step + len(loss)
        good = ckpt.latest_step()
        raise FloatingPointError(
            f"non-finite loss or parameters at step {bad} (losses of steps {step + 1}.."
            f"{step + len(loss)}: {loss.tolist()}); training stopped and this state was NOT "
            f"saved. Last good checkpoint: "
            f"{'none' if good is None else ckpt.step_dir(good)}. Fix: lower "
            "optim.learning_rate, then rerun with the same --workdir to resume from it.")
      step = int(state["step"])
      bar.update(len(loss))
      last = {"train/loss": float(loss.mean()), **rate.metrics()}
      bar.set_postfix(loss=f"{last['train/loss']:.3f}")
      writer.write(step, last)
      if step % config.eval_every == 0 or step == config.total_steps:
        last_val = val_metrics(state)
        writer.write(step, last_val)
      if step % config.checkpoint_every == 0 or step == config.total_steps:
        ckpt.save(step, state, side)
    bar.close()
    if ckpt.latest_step() != step:
      ckpt.save(step, state, side)
    if not last_val:
      last_val = val_metrics(state)
    return {"step": step, "workdir": os.path.abspath(workdir),
            "checkpoint": ckpt.step_dir(step), "vocab_size": len(tokenizer), **last,
            **last_val, "wall_seconds": round(time.time() - t0, 2),
            "device": jax.devices()[0].device_kind}
  finally:
    writer.close()
    ckpt.close()
    curves.write_run_curves(workdir)   # <workdir>/curves.png, also after a NaN stop
