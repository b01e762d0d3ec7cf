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
images and one of each image's captions at random), state donated.

Two levers make the CLIP look at what is in view (both off in configs/clip/default.py):
  * `hard_negatives = g > 0`: a batch is batch_size / g groups of g views of one room type
    (drawn without replacement from that type's views, the type in proportion to its
    views), so the in-batch negatives of a bedroom are mostly other apartments' bedrooms and
    the room alone no longer tells captions apart: the objects must;
  * `supervision = w > 0`: a linear head on the grid tokens predicts the view's visible
    object categories (max over tokens, sigmoid cross-entropy) and its room type (mean over
    tokens, softmax cross-entropy), from the ground truth in captions.json
    (`caption.clip.supervised_loss`), added to InfoNCE with weight w. The grid tokens are the
    captioner's input, so this is where it learns to see objects. The host loop is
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
from flax import nnx

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore.caption import clip as clip_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.caption.infer import batched, make_encoders, normalize_uint8
from jaxplore.caption.load import CLIP_KIND, abstract_clip
from jaxplore.caption.views import ensure_views
from jaxplore.scenes import catalog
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


def view_labels(ds: data_lib.CaptionDataset) -> tuple[np.ndarray, np.ndarray]:
  """Ground truth of each view for the supervised head and the hard negatives.

  Returns:
    (objects float32 [N, K] multi-hot of the visible categories, K = the catalog's object
     categories in `catalog.OBJECTS` order; rooms int32 [N] `catalog.ROOM_TYPES` index, -1
     unknown).

  Raises:
    ValueError: the folder's captions.json has no per-view objects (not `jaxplore data views`).
  """
  meta = {int(im["id"]): im for im in data_lib.read_captions_json(ds.root)["images"]}
  names = [o.name for o in catalog.OBJECTS]
  col = {n: i for i, n in enumerate(names)}
  objects = np.zeros((len(ds), len(names)), np.float32)
  rooms = np.full(len(ds), -1, np.int32)
  for r, iid in enumerate(ds.image_ids):
    im = meta[iid]
    if "objects" not in im:
      raise ValueError(f"{ds.root}/captions.json image {iid} has no 'objects': supervision "
                       "and hard negatives need a described-views folder (`jaxplore data "
                       "views`)")
    for o in im["objects"]:
      objects[r, col[o["category"]]] = 1.0
    if im.get("room") in catalog.ROOM_ID:
      rooms[r] = catalog.ROOM_ID[im["room"]]
  return objects, rooms


def room_pools(rooms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Views of each room type, for hard-negative batches.

  Args:
    rooms: int [N] room type per view (-1 unknown: its own pool, the last row).

  Returns:
    (pool int32 [R + 1, P] view indices padded with 0, count int32 [R + 1]).
  """
  types = np.where(rooms < 0, len(catalog.ROOM_TYPES), rooms)
  groups = [np.flatnonzero(types == t) for t in range(len(catalog.ROOM_TYPES) + 1)]
  width = max(1, max(len(g) for g in groups))
  pool = np.zeros((len(groups), width), np.int32)
  for t, g in enumerate(groups):
    pool[t, :len(g)] = g
  return pool, np.array([len(g) for g in groups], np.int32)


def sample_batch(key: jax.Array, n: int, batch_size: int, group: int, pool=None,
                 count=None) -> jax.Array:
  """int32 [batch_size] distinct view indices of one training batch (jittable).

  group 0: a uniform draw without replacement. group g > 0: batch_size / g groups, each of
  g views of one room type drawn without replacement from its pool (`room_pools`), the type
  drawn with probability proportional to its views among the types with >= g views.
  Views repeat across groups only when two groups draw the same type (rare for large
  pools): a repeat is a false negative of InfoNCE, as a near-duplicate view is anyway.
  """
  if group == 0:
    return jax.random.permutation(key, n)[:batch_size]
  k_type, k_pick = jax.random.split(key)
  groups = batch_size // group
  ok = count >= group
  logits = jnp.where(ok, jnp.log(jnp.maximum(count, 1).astype(jnp.float32)), -jnp.inf)
  types = jax.random.categorical(k_type, logits, shape=(groups,))
  valid = jnp.arange(pool.shape[1])[None] < count[types][:, None]            # [G, P]
  scores = jnp.where(valid, jax.random.uniform(k_pick, (groups, pool.shape[1])), -1.0)
  _, slot = jax.lax.top_k(scores, group)                                    # [G, g]
  return jnp.take_along_axis(pool[types], slot, axis=1).reshape(-1)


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
  head = float(config.get("supervision", 0.0)) > 0
  return clip_lib.CLIPConfig(vision=vision, text=text, projection_dim=m.projection_dim,
                             object_classes=len(catalog.OBJECTS) if head else 0,
                             room_classes=len(catalog.ROOM_TYPES) if head else 0)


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
  g = int(config.get("hard_negatives", 0))
  if g < 0 or (g and config.batch_size % g):
    raise ValueError(f"hard_negatives={g} must be 0 (off) or a divisor of batch_size="
                     f"{config.batch_size} (views per room-type group)")
  if float(config.get("supervision", 0.0)) < 0:
    raise ValueError(f"supervision={config.supervision} must be >= 0 (0 = off)")
  for name in ("eval_every", "checkpoint_every", "total_steps"):
    if config[name] % config.log_every:
      raise ValueError(f"{name}={config[name]} must be a multiple of log_every="
                       f"{config.log_every} (one jitted call runs log_every steps)")


# ------------------------------------------------------------------------------------------
# Jitted pieces.


def make_update(graphdef, tx, batch_size: int, steps: int, group: int = 0,
                supervision: float = 0.0, mesh=None):
  """update(state, images u8 [N,H,W,3], ids [M,L], start [N], count [N], key, labels)
  -> (state, {'loss', 'contrastive', 'objects', 'rooms': [steps], 'params_finite': []}).
  Jitted, state donated.

  state = {'params', 'rest', 'opt_state', 'step'}. Each step draws `batch_size` distinct
  images (`sample_batch`: uniform, or room-type groups of `group` views: hard negatives;
  duplicates would be false negatives of InfoNCE) and one random caption of each.
  labels = (objects float32 [N, K], rooms int32 [N], pool [R+1, P], pool count [R+1])
  (`view_labels`, `room_pools`); `supervision` > 0 adds the head's losses.
  mesh: a 'data' mesh (`jaxplore.parallel`): each step's batch is sharded over its devices,
  everything else replicated (XLA gathers the embeddings for InfoNCE, sums the BatchNorm
  statistics and averages the gradients across devices).
  """
  def update(state, images, ids, start, count, key, labels):
    objects, rooms, pool, pool_count = labels

    def body(st, _):
      # Keyed by the global step, so a resumed run draws the same batches.
      k = jax.random.fold_in(key, st["step"])
      k1, k2 = jax.random.split(k)
      idx = sample_batch(k1, images.shape[0], batch_size, group, pool, pool_count)
      pick = jax.random.randint(k2, (batch_size,), 0, count[idx])
      x, tok, obj, room = parallel.constrain(
          (normalize_uint8(images[idx]), ids[start[idx] + pick], objects[idx], rooms[idx]),
          mesh)
      params, rest, opt, m = clip_lib.clip_train_step(
          graphdef, tx, st["params"], st["rest"], st["opt_state"], x, tok, obj, room,
          supervision=supervision)
      return dict(params=params, rest=rest, opt_state=opt, step=st["step"] + 1), m

    state, m = jax.lax.scan(body, state, None, length=steps)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                for x in jax.tree.leaves(state["params"])]))
    return state, {**m, "params_finite": finite}

  if mesh is None:
    return jax.jit(update, donate_argnums=0)
  rep = parallel.replicated(mesh)
  return jax.jit(update, donate_argnums=0, in_shardings=rep, out_shardings=rep)


def make_head_eval(graphdef, chunk: int):
  """head_eval(states, images u8 [N,H,W,3], objects [N, K], rooms [N]) -> the supervised
  head's val metrics: {'val/object_precision', 'val/object_recall' (sigmoid > 0.5, micro over
  the N·K labels), 'val/room_accuracy' (views with a known room)}."""
  @jax.jit
  def logits(states, x):
    model = nnx.merge(graphdef, *states)
    f = model.encode_image(normalize_uint8(x), return_grid=True)
    lo, lr = model.object_logits(f.grid)
    return jnp.concatenate([lo, lr], axis=-1)

  def head_eval(states, images, objects, rooms):
    out = batched(logits, states, images, chunk)
    k = objects.shape[1]
    pred = out[:, :k] > 0
    tp = float((pred & (objects > 0)).sum())
    known = rooms >= 0
    room_ok = (out[:, k:].argmax(-1) == rooms)[known]
    return {"val/object_precision": tp / max(1.0, float(pred.sum())),
            "val/object_recall": tp / max(1.0, float((objects > 0).sum())),
            "val/room_accuracy": float(room_ok.mean()) if room_ok.size else 0.0}

  return head_eval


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
  vps = d.get("views_per_scene")
  train_ds, val_ds = parallel.primary_first(lambda: (   # one process writes shared folders
      ensure_views(d.train_dir, "train", d.train_count, d.family, d.size, d.seed, vps),
      ensure_views(d.val_dir, "val", d.val_count, d.family, d.size, d.seed, vps)), "views")

  tok_dir = os.path.join(workdir, TOKENIZER_DIR)
  if not parallel.is_primary():   # the primary trains and saves the tokenizer; then load it
    parallel.sync("clip-tokenizer")
  if os.path.isfile(os.path.join(tok_dir, "tokenizer.json")):
    tokenizer = tok_lib.load_tokenizer(tok_dir)
  else:
    tokenizer = tok_lib.train_tokenizer([c for caps in train_ds.captions for c in caps],
                                        vocab_size=config.vocab_size)
    try:
      tok_lib.save_tokenizer(tokenizer, tok_dir)
    except OSError as err:
      raise ckpt_lib.storage_error(err, tok_dir) from None
  if parallel.is_primary():
    parallel.sync("clip-tokenizer")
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
  group = int(config.get("hard_negatives", 0))
  supervision = float(config.get("supervision", 0.0))
  if group or supervision:
    objects, rooms = view_labels(train_ds)
    pool, pool_count = room_pools(rooms)
    if group and not (pool_count >= group).any():
      raise ValueError(f"hard_negatives={group}: no room type has {group} train views; lower "
                       "it or raise data.train_count")
  else:   # unused by the step: placeholders of one view
    objects, rooms = np.zeros((1, len(catalog.OBJECTS)), np.float32), np.zeros(1, np.int32)
    pool, pool_count = np.zeros((1, 1), np.int32), np.ones(1, np.int32)
  labels = tuple(jnp.asarray(x) for x in (objects, rooms, pool, pool_count))
  # Batches are sharded over every device; the data they are drawn from is replicated.
  mesh = parallel.make_mesh()
  parallel.check_batch(config.batch_size, mesh, "batch_size")
  images, dev, labels = parallel.replicate((images, dev, labels), mesh)
  update = make_update(graphdef, tx, config.batch_size, config.log_every, group, supervision,
                       mesh)
  enc_img, enc_txt = make_encoders(graphdef)
  k_loop = jax.random.key(config.seed)
  val_sup = None
  if supervision:
    val_objects, val_rooms = view_labels(val_ds)
    val_sup = make_head_eval(graphdef, config.val_chunk)

  def train_call(state, step):
    state, m = update(state, images, *dev, k_loop, labels)
    metrics = {"train/loss": m["loss"]}
    if supervision:
      metrics.update({f"train/{k}": m[k] for k in ("contrastive", "objects", "rooms")})
    return loop.Step(state=state, loss=m["loss"], params_finite=m["params_finite"],
                     metrics=metrics)

  def val_metrics(state):
    out = retrieval(enc_img, enc_txt, (state["params"], state["rest"]), val_images,
                    val_table, config.val_chunk)
    if val_sup is not None:
      out.update(val_sup((state["params"], state["rest"]), val_images, val_objects,
                         val_rooms))
    return out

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
      shardings=lambda s: parallel.replicated(mesh), advice="lower optim.learning_rate"))
  return {**summary, "vocab_size": vocab}
