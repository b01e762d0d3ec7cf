"""`jaxplore train captioner`: XE then (optionally) SCST on frozen CLIP features.

    from jaxplore.train import config as config_lib, captioner
    cfg = config_lib.load_config("configs/captioner/tiny.py",
                                 ["--config.clip_workdir=runs/clip-tiny"])
    summary = captioner.train(cfg, "runs/captioner-tiny")

Pipeline:
  1. the trained CLIP of `config.clip_workdir` (`caption.load.load_clip`; frozen) and its
     tokenizer (copied into `workdir/tokenizer`, so CLIP-S can score our ids directly);
  2. features, computed once per dataset per run on device in batches of `feature_chunk`
     images (`caption.infer.dataset_features`): "grid" = the CLIP's grid tokens [N, G, F];
     "region" = those tokens mean-pooled inside each visible instance's true box [N, R, F]
     + mask + boxes;
  3. XE (`caption.train.xe_train_step`, LAMB under the Noam schedule) for `xe.steps` steps;
     one jitted call scans `log_every` steps (state donated), each drawing `batch_size`
     (image, reference) pairs at random;
  4. SCST (`caption.train.scst_step`, Adam at `scst.lr`, CIDEr-D reward over token ids with
     df from the train references, baseline greedy|mean) for `scst.steps` steps (0 skips
     it). The reward is host n-gram counting, so this phase is one host call per step.
     `scst.recall_weight` / `scst.hallucination_weight` add a grounding term from each
     train view's ground truth (`caption.train.grounded_reward_fn`: + recall of the relevant
     objects, − one per named object that is not in view); `scst.max_images` > 0 limits
     SCST to the first train views (its CIDEr-D tables are built on the first SCST step).
  The step counter runs through both phases (SCST step s is global step xe.steps + s); the
  host loop is `train.loop.run`, which validates and checkpoints at the end of XE too.

Warm-up for short runs: the paper warms up over 6,000 of its iterations; a run shorter
than that would never leave warm-up, so the warm-up is min(xe.warmup_steps,
xe.warmup_fraction · xe.steps).

Validation (every `eval_every`): greedy captions of the val views scored with CIDEr-D on the
host (`caption.cider`, with the COCO scorer's tokenisation `cider.coco_tokenize` and df from
the val references, as pycocoevalcap's Cider does; no Java needed), their grounding
(`eval.grounding`: val/precision, val/recall, val/chair_s, val/room_accuracy, with the
describer's synonym matcher) and the val XE loss. `jaxplore evaluate captioner` gives the COCO
numbers (PTB tokenisation, all metrics).

Checkpoints: {params, opt_state, step} in `workdir/checkpoints/<step>`; the sidecar names
the phase ('xe' | 'scst': the optimiser state differs), holds the CaptionerConfig and the
CLIP's workdir relative to this one (`clip_workdir`, e.g. "../clip-tiny"), so
`caption.load.load_captioner(workdir)` rebuilds the model alone from any working directory. Resume is automatic; keys
derive from (seed, step). A non-finite loss stops training with FloatingPointError keeping
the last good checkpoint.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import time

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import nnx

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore.caption import captioner as cap_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import train as ctrain
from jaxplore.caption.cider import CiderD, coco_tokenize
from jaxplore.caption.infer import Features, caption_split, dataset_features
from jaxplore.caption.load import CAPTIONER_KIND, abstract_captioner, load_clip
from jaxplore.caption.views import ensure_views
from jaxplore.train import loop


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
  # Configs from before the grounding reward have no weights: the plain CIDEr-D reward.
  return ctrain.SCSTConfig(lr=s.lr, num_samples=s.num_samples, baseline=s.baseline,
                           max_len=max_len, temperature=s.temperature,
                           recall_weight=float(s.get("recall_weight", 0.0)),
                           hallucination_weight=float(s.get("hallucination_weight", 0.0)))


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


def make_xe_update(graphdef, tx, batch_size: int, steps: int, label_smoothing: float,
                   mesh=None):
  """update(state, Features, owner [M], tokens [M, L+1], key) -> (state, metrics [steps]).

  Jitted, state {'params', 'opt_state', 'step'} donated; each step draws `batch_size`
  reference captions uniformly (so an image is seen in proportion to its references).
  mesh: a 'data' mesh (`jaxplore.parallel`): each step's batch is sharded over its devices,
  everything else replicated (XLA averages the gradients).
  """
  def update(state, feats: Features, owner, tokens, key):
    def body(st, _):
      idx = jax.random.randint(jax.random.fold_in(key, st["step"]), (batch_size,), 0,
                               tokens.shape[0])
      img = owner[idx]
      pick = lambda x: None if x is None else x[img]
      batch = ctrain.CaptionBatch(feats.features[img], tokens[idx], pick(feats.mask),
                                  pick(feats.boxes))
      batch = parallel.constrain(batch, mesh)
      p, o, m = ctrain.xe_train_step(graphdef, tx, st["params"], st["opt_state"], batch,
                                     label_smoothing=label_smoothing)
      return dict(params=p, opt_state=o, step=st["step"] + 1), m

    state, m = jax.lax.scan(body, state, None, length=steps)
    m["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                            for x in jax.tree.leaves(state["params"])]))
    return state, m

  if mesh is None:
    return jax.jit(update, donate_argnums=0)
  rep = parallel.replicated(mesh)
  return jax.jit(update, donate_argnums=0, in_shardings=rep, out_shardings=rep)


def words(s: str) -> str:
  """The COCO scorer's tokens of a caption joined by spaces (`cider.coco_tokenize`)."""
  return coco_tokenize(s)


def _truths(ds: data_lib.CaptionDataset) -> list | None:
  """Each view's `grounding.ViewTruth`, or None for a folder without per-view objects."""
  from jaxplore.eval import grounding
  meta = {int(im["id"]): im for im in data_lib.read_captions_json(ds.root)["images"]}
  if not all("objects" in meta[i] for i in ds.image_ids):
    return None
  return [grounding.truth_of(meta[i]) for i in ds.image_ids]


@jax.jit
def _params_finite(params) -> jax.Array:
  return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(params)]))


# ------------------------------------------------------------------------------------------
# The job.


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) the captioner (XE, then SCST); returns a summary. Host loop.

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: workdir holds a checkpoint of a different model.
    checkpoint.StorageError: a folder cannot be written or read (one line: path and fix).
  """
  _validate(config)
  ckpt_lib.check_writable(workdir)
  d = config.data
  clip = load_clip(config.clip_workdir)
  tok_dir = os.path.join(workdir, "tokenizer")
  if parallel.is_primary() and not os.path.isfile(os.path.join(tok_dir, "tokenizer.json")):
    try:
      shutil.copytree(os.path.join(config.clip_workdir, clip.sidecar["tokenizer"]), tok_dir,
                      dirs_exist_ok=True)
    except OSError as err:
      raise ckpt_lib.storage_error(err, tok_dir) from None
  tokenizer = clip.tokenizer
  vps = d.get("views_per_scene")
  train_ds, val_ds = parallel.primary_first(lambda: (   # one process writes shared folders
      ensure_views(d.train_dir, "train", d.train_count, d.family, d.size, d.seed, vps),
      ensure_views(d.val_dir, "val", d.val_count, d.family, d.size, d.seed, vps)), "views")
  if config.val.max_images:
    val_ds = data_lib.CaptionDataset(val_ds.root, *(x[:config.val.max_images] for x in (
        val_ds.image_ids, val_ds.image_paths, val_ds.captions)))

  t_feat = time.time()
  feats = dataset_features(clip, train_ds, config.features, config.region.max_objects,
                           config.feature_chunk)
  val_feats = dataset_features(clip, val_ds, config.features, config.region.max_objects,
                               config.feature_chunk)
  t_feat = time.time() - t_feat
  vocab, feature_dim = len(tokenizer), int(feats.features.shape[-1])
  cfg = model_config(config, vocab, feature_dim)
  graphdef, _ = abstract_captioner(cfg)
  xe_cfg = xe_settings(config)
  xe_tx = ctrain.make_xe_optimizer(xe_cfg, cfg.d_model)
  scst_cfg = scst_settings(config, cfg.max_len)
  scst_tx = ctrain.make_scst_optimizer(scst_cfg)
  xe_steps, total = config.xe.steps, config.xe.steps + config.scst.steps
  xe_opt = jax.tree.structure(jax.eval_shape(xe_tx.init, abstract_captioner(cfg)[1]))

  def phase_of(state) -> str:
    # The optimiser state says which phase wrote it (LAMB's chain differs from Adam's).
    return "xe" if jax.tree.structure(state["opt_state"]) == xe_opt else "scst"

  def init():
    _, params = nnx.split(cap_lib.make_captioner(cfg, seed=config.seed))
    return dict(params=params, opt_state=xe_tx.init(params), step=jnp.int32(0))

  def like(side):
    abstract = jax.eval_shape(init)
    if side.get("phase") == "scst":
      abstract["opt_state"] = jax.eval_shape(scst_tx.init, abstract["params"])
    return abstract

  owner, tokens = ctrain.tokenize_references(train_ds.captions, tokenizer, cfg.max_len)
  owner, tokens = jnp.asarray(owner), jnp.asarray(tokens)
  # XE batches are sharded over every device; the data they are drawn from is replicated.
  mesh = parallel.make_mesh()
  parallel.check_batch(config.batch_size, mesh, "batch_size")
  feats, owner, tokens = parallel.replicate((feats, owner, tokens), mesh)
  _, val_tokens = ctrain.tokenize_references(val_ds.captions, tokenizer, cfg.max_len)
  val_owner = np.repeat(np.arange(len(val_ds)), [len(c) for c in val_ds.captions])
  val_scorer = CiderD({i: [words(c) for c in caps] for i, caps in enumerate(val_ds.captions)})
  k_loop = jax.random.key(config.seed)
  k_scst = jax.random.fold_in(k_loop, 1)
  xe_update = make_xe_update(graphdef, xe_tx, config.batch_size, config.log_every,
                             xe_cfg.label_smoothing, mesh)
  scst_reward = []   # built on the first SCST step (host n-gram tables of the references)
  # SCST draws from the first scst.max_images train views (0: all): the CIDEr-D tables of
  # 24,000 views' references take longer to build than a short SCST phase runs.
  n_scst = min(len(train_ds), int(config.scst.get("max_images", 0)) or len(train_ds))

  def train_call(state, step):
    if step < xe_steps:
      state, m = xe_update(state, feats, owner, tokens, k_loop)
      return loop.Step(state=state, loss=m["loss"], params_finite=m["params_finite"],
                       metrics={"train/xe_loss": m["loss"], "train/grad_norm": m["grad_norm"]})
    if phase_of(state) == "xe":   # SCST starts: its own optimiser
      state = dict(state, opt_state=scst_tx.init(state["params"]))
    if not scst_reward:
      refs = ctrain.reference_ids(list(range(n_scst)), train_ds.captions[:n_scst], tokenizer)
      reward = ctrain.cider_reward_fn(refs)
      if scst_cfg.recall_weight or scst_cfg.hallucination_weight:
        truths = _truths(train_ds)
        if truths is None:
          raise ValueError(f"scst.recall_weight / hallucination_weight need the train views' "
                           f"ground truth, and {train_ds.root}/captions.json has no "
                           "'objects': use a `jaxplore data views` folder")
        reward = ctrain.grounded_reward_fn(
            reward, tokenizer,
            {i: (t.visible, t.relevant) for i, t in enumerate(truths[:n_scst])},
            scst_cfg.recall_weight, scst_cfg.hallucination_weight)
      scst_reward.append(reward)
    k = jax.random.fold_in(k_scst, step)
    idx = np.asarray(jax.random.choice(jax.random.fold_in(k, 1), n_scst,
                                       (min(config.scst.batch_size, n_scst),),
                                       replace=False))
    pick = lambda x: None if x is None else x[idx]
    p, o, m = ctrain.scst_step(graphdef, scst_tx, state["params"], state["opt_state"],
                               feats.features[idx], idx.tolist(), scst_reward[0], k,
                               scst_cfg, pick(feats.mask), pick(feats.boxes))
    # SCST's step checks its loss; the parameters are checked here, every step.
    return loop.Step(state=dict(params=p, opt_state=o, step=state["step"] + 1),
                     loss=np.float32([m["loss"]]), params_finite=_params_finite(p),
                     metrics={f"train/scst_{k_}": float(v) for k_, v in m.items()},
                     rate="train/scst_", show="train/scst_reward")

  val_truths = _truths(val_ds)

  def val_metrics(state):
    params = state["params"]
    caps = caption_split(graphdef, params, val_feats, tokenizer, cfg.max_len,
                         config.val.chunk)
    cider = val_scorer.batch_scores(list(range(len(caps))), [words(c) for c in caps])
    ground = {}
    if val_truths is not None:
      from jaxplore.eval import grounding
      g = grounding.grounding_metrics(caps, val_truths, "synonyms")
      ground = {f"val/{k}": float(g[m]) for k, m in (
          ("precision", "precision"), ("recall", "recall"), ("chair_s", "CHAIRs"),
          ("room_accuracy", "room_accuracy")) if g[m] is not None}
    n = min(len(val_tokens), config.val.chunk * 4)  # a fixed slice: comparable numbers
    pick = lambda x: None if x is None else x[val_owner[:n]]
    batch = ctrain.CaptionBatch(val_feats.features[val_owner[:n]],
                                jnp.asarray(val_tokens[:n]), pick(val_feats.mask),
                                pick(val_feats.boxes))
    return {"val/cider_d": float(cider.mean()),
            "val/xe_loss": float(ctrain.xe_eval_loss(graphdef, params, batch)),
            **ground, "val/example": caps[0]}

  def sidecar(state):
    return {"kind": CAPTIONER_KIND, "captioner": ckpt_lib.config_to_json(cfg),
            "phase": phase_of(state), "tokenizer": "tokenizer",
            # Relative to this workdir: the pair moves together (caption.load).
            "clip_workdir": os.path.relpath(os.path.abspath(config.clip_workdir),
                                            os.path.abspath(workdir)),
            "features": config.features, "max_objects": config.region.max_objects,
            "xe": ckpt_lib.config_to_json(xe_cfg), "scst": ckpt_lib.config_to_json(scst_cfg)}

  summary = loop.run(loop.Job(
      name="captioner", workdir=workdir, config=config, total_steps=total,
      log_every=config.log_every, eval_every=config.eval_every,
      checkpoint_every=config.checkpoint_every, init=init, train=train_call,
      step_of=lambda s: int(s["step"]), sidecar=sidecar,
      models=lambda c: {"captioner": ckpt_lib.config_to_json(
          model_config(c, vocab, feature_dim))},
      evaluate=val_metrics, like=like, stops=(xe_steps,),
      shardings=lambda s: parallel.replicated(mesh),
      max_seconds=float(config.get("max_seconds", 0.0)), max_to_keep=config.max_to_keep,
      tensorboard=config.tensorboard, progress=progress,
      advice="lower xe.lr_scale (or scst.lr)",
      eval_message=lambda step, v: (
          f"step {step}: val CIDEr-D {v['val/cider_d']:.3f}"
          + (f", precision {v['val/precision']:.2f}" if "val/precision" in v else "")
          + (f", recall {v['val/recall']:.2f}" if "val/recall" in v else "")
          + (f", CHAIRs {v['val/chair_s']:.2f}" if "val/chair_s" in v else "")
          + f", '{v['val/example']}'")))
  # SCST runs from step xe.steps on, so a run past it ended in SCST.
  phase = "scst" if summary["step"] > xe_steps else "xe"
  return {**summary, "phase": phase, "feature_seconds": round(t_feat, 2)}
