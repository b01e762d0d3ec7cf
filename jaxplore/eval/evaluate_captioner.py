"""`jaxplore evaluate captioner`: COCO metrics and CLIP-S of a trained captioner on a split.

    from jaxplore.eval.evaluate_captioner import evaluate
    result = evaluate("runs/captioner-tiny", split="test", beam=3)

Steps: rebuild the captioner from its checkpoint alone (`train.captioner.load_captioner`)
and the CLIP it was trained on (sidecar `clip_workdir`, `train.clip.load_clip`); compute the
split's features as in training (grid or regions); decode every view (beam search, or greedy
for beam 1, in fixed-size batches); score with `CaptionScorer` (pycocoevalcap: BLEU-1..4,
METEOR, ROUGE-L, CIDEr-D; SPICE is reported unavailable with its reason, never estimated)
and CLIP-S (Hessel et al. 2021) with our CLIP. The split's folder is the run config's
`data.<split>_dir` (generated first if missing, like training) unless `data_dir` is given.

Writes `<out>` (default `<checkpoint>/eval-<split>-beam<k>.json`): the metrics, the run's
step and every (image id, caption, references) row. Host code, not jittable.

Errors: `CheckpointMismatchError` for a checkpoint that does not fit its model or a CLIP whose
features don't fit the captioner; `JavaNotFoundError` (from caption_metrics) without Java.
"""
from __future__ import annotations

import json
import os

import numpy as np

METRICS = ("BLEU-1", "BLEU-2", "BLEU-3", "BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D", "SPICE",
           "CLIP-S")


def evaluate(checkpoint: str, split: str = "test", beam: int = 3, out: str | None = None,
             data_dir: str | None = None, max_images: int = 0, chunk: int = 32,
             meteor: bool = True) -> dict:
  """Decodes `split` with the captioner of `checkpoint` and scores it.

  Args:
    checkpoint: a `jaxplore train captioner` workdir (its latest step is used).
    split: 'train' | 'val' | 'test'.
    beam: beam size (1 = greedy).
    out: JSON path (default inside the checkpoint folder).
    data_dir: COCO-format folder overriding the config's `data.<split>_dir`.
    max_images: evaluate only the first views (0 = all).
    chunk: images per decode call.
    meteor: False skips METEOR (its JVM is the slow part of the scorer).

  Returns:
    {"metrics": {name: float | None}, "SPICE_reason", "step", "split", "beam", "images",
     "out"}; metric values are fractions (x100 for the paper's tables), CLIP-S in [0, 2.5].
  """
  from jaxplore.caption import data as data_lib
  from jaxplore.caption import tokenizer as tok_lib
  from jaxplore.eval import caption_metrics
  from jaxplore.train import captioner as cap_job
  from jaxplore.train import clip as clip_job

  if split not in ("train", "val", "test"):
    raise ValueError(f"--split {split!r}: choose train, val or test")
  if beam < 1:
    raise ValueError(f"--beam {beam} must be >= 1")
  caption_metrics.require_java()  # fail before minutes of decoding, not after
  cap = cap_job.load_captioner(checkpoint)
  side = cap.sidecar
  clip = clip_job.load_clip(side["clip_workdir"])
  d = side["config"]["data"]
  if data_dir is None:
    folder = d.get(f"{split}_dir") or os.path.join(os.path.dirname(d["val_dir"]), split)
    ds = clip_job.ensure_views(folder, split, d.get(f"{split}_count", d["val_count"]),
                               d["family"], d["size"], d["seed"])
  else:
    ds = data_lib.load_caption_folder(data_dir)
  if max_images:
    ds = data_lib.CaptionDataset(ds.root, ds.image_ids[:max_images],
                                 ds.image_paths[:max_images], ds.captions[:max_images])
  feats = cap_job.dataset_features(clip, ds, side["features"], side["max_objects"], chunk)
  cap_job.check_feature_dim(feats, cap.config, side["clip_workdir"])
  cands = cap_job.caption_split(cap.graphdef, cap.params, feats, cap.tokenizer,
                                cap.config.max_len, chunk, beam=beam)

  scorer = caption_metrics.CaptionScorer(meteor=meteor)
  try:
    scores = scorer.score(ds.references(), dict(zip(ds.image_ids, cands)))
  finally:
    scorer.close()
  images = clip_job.load_uint8(ds, clip.image_size)
  ids = tok_lib.encode_captions(clip.tokenizer, cands, clip.text_len)
  # CLIP-S per image, in batches (the CLIP's own image normalisation).
  enc_img, enc_txt = clip_job.make_encoders(clip.graphdef)
  img = clip_job.batched(enc_img, (clip.state,), images, chunk)
  txt = clip_job.batched(enc_txt, (clip.state,), ids, chunk)
  clip_s = caption_metrics.clip_s_from_embeddings(img, txt)

  metrics = {k: scores[k] for k in METRICS if k in scores}
  metrics["CLIP-S"] = float(np.mean(clip_s))
  out = out or os.path.join(checkpoint, f"eval-{split}-beam{beam}.json")
  result = {"metrics": metrics, "SPICE_reason": scores["SPICE_reason"], "step": cap.step,
            "split": split, "beam": beam, "images": len(ds), "data": os.path.abspath(ds.root),
            "out": os.path.abspath(out)}
  rows = [{"image_id": i, "caption": c, "references": r, "CIDEr-D": float(s),
           "CLIP-S": float(cs)}
          for i, c, r, s, cs in zip(ds.image_ids, cands, ds.captions,
                                    scores["per_image"]["CIDEr-D"], clip_s)]
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  with open(out, "w") as f:
    json.dump(dict(result, captions=rows), f, indent=1)
  return result


def format_table(result: dict) -> str:
  """A two-column text table of the metrics (x100 like the paper, CLIP-S as is)."""
  lines = [f"captioner step {result['step']}, {result['split']} ({result['images']} views), "
           f"beam {result['beam']}", f"{'metric':<10} {'value':>8}"]
  for k in METRICS:
    v = result["metrics"].get(k)
    if v is None:
      lines.append(f"{k:<10} {'n/a':>8}")
    else:
      lines.append(f"{k:<10} {v if k == 'CLIP-S' else 100 * v:>8.2f}")
  lines.append(f"SPICE n/a: {result['SPICE_reason']}")
  lines.append(f"written: {result['out']}")
  return "\n".join(lines)


def cli(a) -> None:
  """`jaxplore evaluate captioner`: prints the table and writes the JSON."""
  from jaxplore.eval.caption_metrics import JavaNotFoundError
  try:
    result = evaluate(a.checkpoint, split=a.split, beam=a.beam, out=a.out, data_dir=a.data,
                      max_images=a.max_images)
  except JavaNotFoundError as err:  # bad environment, reported like bad input (exit 2)
    raise ValueError(str(err)) from err
  print(format_table(result))
