"""`jaxplore train captioner`: XE then (optionally) SCST on frozen CLIP features.

    from jaxplore.train import config as config_lib, captioner
    cfg = config_lib.load_config("configs/captioner/tiny.py",
                                 ["--config.clip_workdir=runs/clip-tiny"])
    summary = captioner.train(cfg, "runs/captioner-tiny")

Pipeline:
  1. the trained CLIP of `config.clip_workdir` (`train.clip.load_clip`; frozen) and its
     tokenizer (copied into `workdir/tokenizer`, so CLIP-S can score our ids directly);
  2. features, computed once per dataset per run on device in batches of `feature_chunk`
     images (`dataset_features`): "grid" = the CLIP's grid tokens [N, G, F]; "region" = those
     tokens mean-pooled inside each visible instance's true box [N, R, F] + mask + boxes;
  3. XE (`caption.train.xe_train_step`, LAMB under the Noam schedule) for `xe.steps` steps;
     one jitted call scans `log_every` steps (state donated), each drawing `batch_size`
     (image, reference) pairs at random;
  4. SCST (`caption.train.scst_step`, Adam at `scst.lr`, CIDEr-D reward over token ids with
     df from the train references, baseline greedy|mean) for `scst.steps` steps (0 skips
     it). The reward is host n-gram counting, so this phase is one host iteration per step.
  The step counter runs through both phases (SCST step s is global step xe.steps + s).

Warm-up for short runs: the paper warms up over 6,000 of its iterations; a run shorter
than that would never leave warm-up, so the warm-up is min(xe.warmup_steps,
xe.warmup_fraction · xe.steps).

Region boxes (the simplest correct way): captions.json stores, per view, the apartment
('family/split/index'), the pose and the visible instance ids (`objects`), not boxes. The
generator is deterministic, so `instance_boxes` re-renders each view's instance image from
the scene and the pose (the same jitted slot-coded render `caption.views` used) and takes
each listed instance's pixel bounding box; the pose is stored rounded to 0.1 mm / 1e-4 rad,
which moves a box edge by at most a pixel. Slot 0 is always the whole image (box 0,0,1,1),
so a view with no visible object still has one valid region; then up to region.max_objects
instances, most visible first. Pooling: a grid token belongs to a box when its cell centre
lies inside it; a box smaller than a cell takes the cell holding its centre.

Validation (every `eval_every`): greedy captions of the val views scored with CIDEr-D on the
host (`caption.cider`, lower-cased alphanumeric words, df from the val references, as
pycocoevalcap's Cider does; no Java needed) and the val XE loss. `jaxplore evaluate
captioner` gives the COCO numbers (PTB tokenisation, all metrics).

Checkpoints: {params, opt_state, step} in `workdir/checkpoints/<step>`, the sidecar names
the phase ('xe' | 'scst': the optimiser state differs) and holds the CaptionerConfig, so
`load_captioner(workdir)` rebuilds the model alone. Resume is automatic. A non-finite loss
stops training with FloatingPointError keeping the last good checkpoint.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import nnx
from tqdm import tqdm

from jaxplore.caption import captioner as cap_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import decode as decode_lib
from jaxplore.caption import tokenizer as tok_lib
from jaxplore.caption import train as ctrain
from jaxplore.caption.cider import CiderD
from jaxplore.report import curves
from jaxplore.train import checkpoint as ckpt_lib
from jaxplore.train import clip as clip_job
from jaxplore.train.logging import MetricWriter, StepRate

KIND = "jaxplore.captioner"


# ------------------------------------------------------------------------------------------
# Features.


class Features(NamedTuple):
  """Captioner inputs of a dataset (device arrays).

  features: float32 [N, S, F] grid tokens (S = G) or region features (S = R).
  mask: bool [N, R] valid regions, or None (grid). boxes: float32 [N, R, 4] normalised
  (x0, y0, x1, y1), or None (grid).
  """
  features: jax.Array
  mask: jax.Array | None
  boxes: jax.Array | None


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


def dataset_features(clip: clip_job.LoadedCLIP, ds: data_lib.CaptionDataset,
                     kind: str, max_objects: int, chunk: int) -> Features:
  """CLIP grid (or region) features of every image of `ds`, on device (module docstring)."""
  images = clip_job.load_uint8(ds, clip.image_size)

  @jax.jit
  def grid_fn(states, x):
    return nnx.merge(clip.graphdef, *states).encode_image(
        clip_job.normalize_uint8(x), return_grid=True).grid

  grid = jnp.asarray(clip_job.batched(grid_fn, (clip.state,), images, chunk))
  if kind == "grid":
    return Features(grid, None, None)
  if kind != "region":
    raise ValueError(f"features={kind!r}: choose 'grid' or 'region'")
  g = int(round(np.sqrt(grid.shape[1])))
  if g * g != grid.shape[1]:
    raise ValueError(f"the CLIP grid has {grid.shape[1]} tokens, not a square")
  boxes, valid = instance_boxes(ds, max_objects)
  w = jnp.asarray(pooling_weights(boxes, valid, g))
  feats = jnp.einsum("nrg,ngf->nrf", w, grid)
  return Features(feats, jnp.asarray(valid), jnp.asarray(boxes))


# ------------------------------------------------------------------------------------------
# Config -> model.


def model_config(config: ml_collections.ConfigDict, vocab_size: int,
                 feature_dim: int) -> cap_lib.CaptionerConfig:
  """The paper's preset `config.model.size`, with the non-zero overrides of config.model
  and its compute dtype (model.dtype, float32 when absent)."""
  m = config.model
  if m.size not in cap_lib.SIZES:
    raise ValueError(f"model.size={m.size!r}: choose one of {sorted(cap_lib.SIZES)}")
  cfg = cap_lib.captioner_config(m.size, vocab_size, feature_dim, max_len=m.max_len,
                                 kind=config.features)
  over = {k: m[k] for k in ("d_model", "num_heads", "dec_layers", "enc_layers") if m[k]}
  # Compute dtype (parameters stay float32); configs from before the key are float32.
  dtype = m.get("dtype", "float32")
  if dtype not in ("float32", "bfloat16"):
    raise ValueError(f"model.dtype={dtype!r}: choose 'float32' or 'bfloat16' (GPU)")
  cfg = dataclasses.replace(cfg, dtype=dtype, **over)
  if cfg.d_model % cfg.num_heads:
    raise ValueError(f"model d_model={cfg.d_model} is not divisible by num_heads="
                     f"{cfg.num_heads}")
  return cfg


def xe_settings(config) -> ctrain.XEConfig:
  x = config.xe
  warm = max(1, min(x.warmup_steps, int(round(x.warmup_fraction * x.steps))))
  return ctrain.XEConfig(warmup_steps=warm, lr_scale=x.lr_scale,
                         weight_decay=x.weight_decay, label_smoothing=x.label_smoothing,
                         grad_clip=x.grad_clip)


def scst_settings(config, max_len: int) -> ctrain.SCSTConfig:
  s = config.scst
  return ctrain.SCSTConfig(lr=s.lr, num_samples=s.num_samples, baseline=s.baseline,
                           max_len=max_len, temperature=s.temperature)


def _validate(config):
  if config.xe.steps < 1 or config.log_every < 1:
    raise ValueError("xe.steps and log_every must be >= 1")
  for name in ("eval_every", "checkpoint_every"):
    if config[name] < 1 or config[name] % config.log_every:
      raise ValueError(f"{name}={config[name]} must be a positive multiple of log_every="
                       f"{config.log_every}")
  if config.xe.steps % config.log_every:
    raise ValueError(f"xe.steps={config.xe.steps} must be a multiple of log_every="
                     f"{config.log_every} (one jitted call runs log_every XE steps)")
  if config.scst.steps < 0:
    raise ValueError(f"scst.steps={config.scst.steps} must be >= 0")
  if not config.clip_workdir:
    raise ValueError("clip_workdir is empty: set --config.clip_workdir=<a `jaxplore train "
                     "clip` workdir>")


# ------------------------------------------------------------------------------------------
# Jitted pieces and validation.


def make_xe_update(graphdef, tx, batch_size: int, steps: int, label_smoothing: float):
  """update(state, Features, owner [M], tokens [M, L+1], key) -> (state, metrics [steps]).

  Jitted, state {'params', 'opt_state', 'step'} donated; each step draws `batch_size`
  reference captions uniformly (so an image is seen in proportion to its references).
  """
  def update(state, feats: Features, owner, tokens, key):
    def body(st, _):
      idx = jax.random.randint(jax.random.fold_in(key, st["step"]), (batch_size,), 0,
                               tokens.shape[0])
      img = owner[idx]
      pick = lambda x: None if x is None else x[img]
      batch = ctrain.CaptionBatch(feats.features[img], tokens[idx], pick(feats.mask),
                                  pick(feats.boxes))
      p, o, m = ctrain.xe_train_step(graphdef, tx, st["params"], st["opt_state"], batch,
                                     label_smoothing=label_smoothing)
      return dict(params=p, opt_state=o, step=st["step"] + 1), m

    state, m = jax.lax.scan(body, state, None, length=steps)
    m["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                            for x in jax.tree.leaves(state["params"])]))
    return state, m

  return jax.jit(update, donate_argnums=0)


def words(s: str) -> str:
  """Lower-cased alphanumeric words joined by spaces (a Java-free PTB stand-in)."""
  return " ".join(re.findall(r"[a-z0-9]+", s.lower()))


def caption_split(graphdef, params, feats: Features, tokenizer, max_len: int, chunk: int,
                  beam: int = 1) -> list[str]:
  """Captions of every image: greedy (beam 1) or beam search, in fixed-size batches."""
  n = feats.features.shape[0]
  out = []
  for i in range(0, n, chunk):
    sl = lambda x: None if x is None else x[i:i + chunk]
    part = Features(*(sl(x) for x in feats))
    k = part.features.shape[0]
    if k < chunk:  # pad: one compiled shape
      pad = lambda x: None if x is None else jnp.concatenate(
          [x, jnp.repeat(x[-1:], chunk - k, axis=0)])
      part = Features(*(pad(x) for x in part))
    if beam > 1:
      toks = decode_lib.beam_search(graphdef, params, part.features, part.mask, part.boxes,
                                    max_len=max_len, beam_size=beam)[0]
    else:
      toks = decode_lib.greedy_decode(graphdef, params, part.features, part.mask,
                                      part.boxes, max_len=max_len)[0]
    out += tok_lib.decode_ids(tokenizer, np.asarray(toks)[:k])
  return out


# ------------------------------------------------------------------------------------------
# Loading a trained captioner without the training code.


class LoadedCaptioner(NamedTuple):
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
  """
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None)
  try:
    step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, KIND, "captioner",
                                               "jaxplore train captioner")
    cfg = ckpt_lib.config_from_json(cap_lib.CaptionerConfig, side["captioner"])
    graphdef, params = nnx.split(cap_lib.make_captioner(cfg))
    params = ckpt_lib.restore_like(ckpt, step, {"params": params})["params"]
  finally:
    ckpt.close()
  tok = tok_lib.load_tokenizer(os.path.join(workdir, side["tokenizer"]))
  return LoadedCaptioner(graphdef, params, cfg, tok, side, step)


def check_feature_dim(feats: Features, cfg: cap_lib.CaptionerConfig, clip_workdir: str):
  if feats.features.shape[-1] != cfg.feature_dim:
    raise ckpt_lib.CheckpointMismatchError(
        f"the CLIP of {clip_workdir} gives {feats.features.shape[-1]}-d features but the "
        f"captioner expects feature_dim={cfg.feature_dim}: use the CLIP it was trained on")


# ------------------------------------------------------------------------------------------
# The host loop.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) the captioner (XE, then SCST); returns a summary. Host loop.

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
  """
  _validate(config)
  d = config.data
  clip = clip_job.load_clip(config.clip_workdir)
  tok_dir = os.path.join(workdir, "tokenizer")
  if not os.path.isfile(os.path.join(tok_dir, "tokenizer.json")):
    shutil.copytree(os.path.join(config.clip_workdir, clip.sidecar["tokenizer"]), tok_dir,
                    dirs_exist_ok=True)
  tokenizer = clip.tokenizer
  train_ds = clip_job.ensure_views(d.train_dir, "train", d.train_count, d.family, d.size,
                                   d.seed)
  val_ds = clip_job.ensure_views(d.val_dir, "val", d.val_count, d.family, d.size, d.seed)
  if config.val.max_images:
    val_ds = data_lib.CaptionDataset(val_ds.root, *(x[:config.val.max_images] for x in (
        val_ds.image_ids, val_ds.image_paths, val_ds.captions)))

  t_feat = time.time()
  feats = dataset_features(clip, train_ds, config.features, config.region.max_objects,
                           config.feature_chunk)
  val_feats = dataset_features(clip, val_ds, config.features, config.region.max_objects,
                               config.feature_chunk)
  t_feat = time.time() - t_feat
  cfg = model_config(config, len(tokenizer), int(feats.features.shape[-1]))
  graphdef, params = nnx.split(cap_lib.make_captioner(cfg, seed=config.seed))
  xe_cfg = xe_settings(config)
  xe_tx = ctrain.make_xe_optimizer(xe_cfg, cfg.d_model)
  scst_cfg = scst_settings(config, cfg.max_len)
  scst_tx = ctrain.make_scst_optimizer(scst_cfg)
  xe_steps, total = config.xe.steps, config.xe.steps + config.scst.steps

  def side(phase):
    return {"kind": KIND, "captioner": ckpt_lib.config_to_json(cfg), "phase": phase,
            "tokenizer": "tokenizer", "clip_workdir": os.path.abspath(config.clip_workdir),
            "features": config.features, "max_objects": config.region.max_objects,
            "xe": ckpt_lib.config_to_json(xe_cfg), "scst": ckpt_lib.config_to_json(scst_cfg),
            "config": json.loads(config.to_json())}

  state = dict(params=params, opt_state=xe_tx.init(params), step=jnp.int32(0))
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=config.max_to_keep)
  writer = MetricWriter(workdir, tensorboard=config.tensorboard)
  try:
    phase = "xe"
    if ckpt.latest_step() is not None:
      phase = ckpt.read_sidecar()["phase"]
      like = state if phase == "xe" else dict(state, opt_state=scst_tx.init(params))
      state = jax.tree.map(jnp.asarray, ckpt.restore(like))
    start = int(state["step"])
    if start > total:
      raise ValueError(f"workdir {workdir} holds step {start} > xe.steps + scst.steps = "
                       f"{total}; raise them or use a fresh workdir")

    owner, tokens = ctrain.tokenize_references(train_ds.captions, tokenizer, cfg.max_len)
    owner, tokens = jnp.asarray(owner), jnp.asarray(tokens)
    _, val_tokens = ctrain.tokenize_references(val_ds.captions, tokenizer, cfg.max_len)
    val_owner = np.repeat(np.arange(len(val_ds)), [len(c) for c in val_ds.captions])
    val_scorer = CiderD({i: [words(c) for c in caps] for i, caps in enumerate(val_ds.captions)})
    k_loop = jax.random.key(config.seed)

    def val_metrics(params):
      caps = caption_split(graphdef, params, val_feats, tokenizer, cfg.max_len,
                           config.val.chunk)
      cider = val_scorer.batch_scores(list(range(len(caps))), [words(c) for c in caps])
      n = min(len(val_tokens), config.val.chunk * 4)  # a fixed slice: comparable numbers
      pick = lambda x: None if x is None else x[val_owner[:n]]
      batch = ctrain.CaptionBatch(val_feats.features[val_owner[:n]],
                                  jnp.asarray(val_tokens[:n]), pick(val_feats.mask),
                                  pick(val_feats.boxes))
      return {"val/cider_d": float(cider.mean()),
              "val/xe_loss": float(ctrain.xe_eval_loss(graphdef, params, batch)),
              "val/example": caps[0]}

    def stop(step_bad, detail):
      good = ckpt.latest_step()
      raise FloatingPointError(
          f"non-finite loss or parameters at step {step_bad} ({detail}); training stopped "
          f"and this state was NOT saved. Last good checkpoint: "
          f"{'none' if good is None else ckpt.step_dir(good)}. Fix: lower xe.lr_scale "
          "(or scst.lr), then rerun with the same --workdir to resume from it.")

    def after_step(step, row, phase):
      writer.write(step, row)
      out = {}
      if step % config.eval_every == 0 or step in (xe_steps, total):
        out = val_metrics(state["params"])
        writer.write(step, {k: v for k, v in out.items() if k != "val/example"})
        if progress:
          tqdm.write(f"step {step}: val CIDEr-D {out['val/cider_d']:.3f}, "
                     f"'{out['val/example']}'")
      if step % config.checkpoint_every == 0 or step in (xe_steps, total):
        # SCST checks only its loss each step; never write parameters it turned non-finite.
        if not all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(state["params"])):
          stop(step, "parameters non-finite before the checkpoint")
        ckpt.save(step, state, side(phase))
      return out

    step, last, last_val = start, {}, {}
    t0 = time.time()
    rate = StepRate()
    bar = tqdm(total=total, initial=start, desc="train captioner", unit="step",
               disable=not progress)
    if step < xe_steps:
      update = make_xe_update(graphdef, xe_tx, config.batch_size, config.log_every,
                              xe_cfg.label_smoothing)
      while step < xe_steps:
        t_call = time.perf_counter()
        state, m = update(state, feats, owner, tokens, k_loop)
        m = jax.device_get(m)
        rate.add(len(m["loss"]), time.perf_counter() - t_call)
        loss = np.asarray(m["loss"])
        if not (np.all(np.isfinite(loss)) and bool(m["params_finite"])):
          bad = step + 1 + (int(np.argmax(~np.isfinite(loss))) if not np.all(
              np.isfinite(loss)) else len(loss) - 1)
          stop(bad, f"XE losses of steps {step + 1}..{step + len(loss)}: {loss.tolist()}")
        step = int(state["step"])
        bar.update(len(loss))
        last = {"train/xe_loss": float(loss.mean()),
                "train/grad_norm": float(np.mean(m["grad_norm"])), **rate.metrics()}
        bar.set_postfix(loss=f"{last['train/xe_loss']:.3f}")
        last_val = after_step(step, last, "xe") or last_val
    if step < total:
      if phase == "xe" or state["opt_state"] is None:
        state = dict(state, opt_state=scst_tx.init(state["params"]))
      phase = "scst"
      refs = ctrain.reference_ids(list(range(len(train_ds))), train_ds.captions, tokenizer)
      reward_fn = ctrain.cider_reward_fn(refs)
      k_scst = jax.random.fold_in(k_loop, 1)
      rows, scst_rate = [], StepRate()
      while step < total:
        k = jax.random.fold_in(k_scst, step)
        idx = np.asarray(jax.random.choice(jax.random.fold_in(k, 1), len(train_ds),
                                           (min(config.scst.batch_size, len(train_ds)),),
                                           replace=False))
        pick = lambda x: None if x is None else x[idx]
        t_call = time.perf_counter()
        try:
          p, o, m = ctrain.scst_step(graphdef, scst_tx, state["params"], state["opt_state"],
                                     feats.features[idx], idx.tolist(), reward_fn, k,
                                     scst_cfg, pick(feats.mask), pick(feats.boxes))
        except FloatingPointError as err:
          stop(step + 1, str(err))
        scst_rate.add(1, time.perf_counter() - t_call)   # scst_step returns host floats
        state = dict(params=p, opt_state=o, step=state["step"] + 1)
        step += 1
        bar.update(1)
        rows.append({f"train/scst_{k_}": float(v) for k_, v in m.items()})
        if step % config.log_every == 0 or step == total:
          last = {**{k_: float(np.mean([r[k_] for r in rows])) for k_ in rows[0]},
                  **scst_rate.metrics("train/scst_")}
          rows = []
          bar.set_postfix(reward=f"{last['train/scst_reward']:.3f}")
          last_val = after_step(step, last, "scst") or last_val
    bar.close()
    if ckpt.latest_step() != step:
      ckpt.save(step, state, side(phase))
    if not last_val:
      last_val = val_metrics(state["params"])
    return {"step": step, "phase": phase, "workdir": os.path.abspath(workdir),
            "checkpoint": ckpt.step_dir(step), "feature_seconds": round(t_feat, 2),
            **last, **last_val, "wall_seconds": round(time.time() - t0, 2),
            "device": jax.devices()[0].device_kind}
  finally:
    writer.close()
    ckpt.close()
    curves.write_run_curves(workdir)   # <workdir>/curves.png, also after a NaN stop
