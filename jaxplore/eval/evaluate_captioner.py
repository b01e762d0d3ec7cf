"""`jaxplore evaluate captioner`: COCO metrics and CLIP-S of a trained captioner on a split.

    from jaxplore.eval.evaluate_captioner import evaluate, rescore
    result = evaluate("runs/captioner-tiny", split="test", beam=3)
    # On a machine without Java: decode + CLIP-S now, the COCO metrics later elsewhere.
    part = evaluate("runs/captioner-tiny", split="test", beam=3, coco=False)
    result = rescore(part["out"])          # no model, no JAX: Java + pycocoevalcap only

Steps: rebuild the captioner from its checkpoint alone (`caption.load.load_captioner`)
and the CLIP it was trained on (sidecar `clip_workdir`, `caption.load.load_clip`); compute the
split's features as in training (grid or regions); decode every view (beam search, or greedy
for beam 1, in fixed-size batches); CLIP-S (Hessel et al. 2021) with our CLIP; then score the
(image id, caption, references) rows with `CaptionScorer` (pycocoevalcap: BLEU-1..4, METEOR,
ROUGE-L, CIDEr-D; SPICE is reported unavailable with its reason, never estimated). The
split's folder is the run config's `data.<split>_dir` (generated first if missing, like
training) unless `data_dir` is given.

pycocoevalcap's PTB tokenizer and METEOR are Java programs. `coco=False` (`--no-coco`) skips
them: the JSON holds every row and the CLIP-S, the COCO metric values are null and its
"coco" field says so and gives the `--rescore` command. `rescore(path)` (`--rescore FILE`)
reads such a JSON and fills in the COCO metrics with the same scorer code as a direct
evaluation, so both give the same numbers.

Grounding (`eval.grounding`, Java-free, so also with --no-coco): each caption's mentioned
objects against the view's ground truth in captions.json: object precision, recall of the
relevant (>= 10 % of the image) objects, room accuracy, CHAIRi, CHAIRs; the same for the
*blind* baseline (each view scored with the caption of a random view of another apartment)
and for the first reference caption; CIDEr-D of the captions and of the blind baseline with
the COCO scorer's tokenisation (`caption.cider.coco_tokenize`, df from the split's
references); and the CLIP-S margin: CLIP-S of each caption with its own view minus with the
blind pairing's view (another apartment's), which is clearly positive only when the captions
(and our CLIP) are about what is in view.

Writes `<out>` (default `<checkpoint>/eval-<split>-beam<k>.json`, `...-nococo.json` with
coco=False): the metrics, the "grounding" block, the run's step, a "coco" field ({"computed":
bool, ...}) and every (image id, caption, references, CIDEr-D, CLIP-S, mentioned,
hallucinated, missed) row. Host code, not jittable.

Errors: `caption.load.WeightsError` for a missing or damaged checkpoint, sidecar or
tokenizer, `caption.data.CaptionFolderError` for a data folder without captions.json (both
ValueErrors, one line naming the path and the fix); `CheckpointMismatchError` for a
checkpoint that does not fit its model or a CLIP whose features don't fit the captioner;
`JavaNotFoundError` (from caption_metrics) without Java; `ValueError` for a `--rescore` file
that is not such a JSON.
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, NamedTuple

import numpy as np

METRICS = ("BLEU-1", "BLEU-2", "BLEU-3", "BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D", "SPICE",
           "CLIP-S")
COCO_METRICS = ("BLEU-1", "BLEU-2", "BLEU-3", "BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D")
NOCOCO_SUFFIX = "-nococo"
# == eval.grounding.METRICS; not imported, so --rescore stays free of JAX (grounding's
# synonym table comes from the scene catalog, which imports JAX).
GROUNDING_METRICS = ("precision", "recall", "room_accuracy", "CHAIRi", "CHAIRs")
ROW_KEYS = ("image_id", "caption", "references", "CIDEr-D", "CLIP-S")


class Models(NamedTuple):
  """A captioner and its CLIP loaded once, with their jitted encoders (`load_models`), so
  several splits are decoded without reloading or recompiling."""
  checkpoint: str
  captioner: Any
  clip: Any
  clip_dir: str
  encoders: tuple
  grid: Any


def load_models(checkpoint: str) -> Models:
  """The captioner of `checkpoint` and the CLIP it was trained on (`caption.load`)."""
  from jaxplore.caption import infer
  from jaxplore.caption.load import clip_workdir_of, load_captioner, load_clip
  cap = load_captioner(checkpoint)
  clip_dir = clip_workdir_of(checkpoint, cap.sidecar)
  clip = load_clip(clip_dir)
  return Models(checkpoint, cap, clip, clip_dir, infer.make_encoders(clip.graphdef),
                infer.make_grid_encoder(clip.graphdef))


def evaluate(checkpoint: str, split: str = "test", beam: int = 3, out: str | None = None,
             data_dir: str | None = None, max_images: int = 0, chunk: int = 32,
             meteor: bool = True, coco: bool = True, matcher: str = "auto",
             models: Models | None = None, grounded: float = 0.0) -> dict:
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
    coco: False computes CLIP-S and grounding only (no Java needed); the COCO metrics are
      null until `rescore(out)`.
    matcher: how mentioned objects are found (`grounding.mentions`: auto, spacy, synonyms).
    models: `load_models(checkpoint)` already loaded (several splits in one process).
    grounded: the CLIP object-head threshold of grounded decoding (`caption.grounded`;
      0 = plain decoding, as Table 2's rows).

  Returns:
    {"metrics": {name: float | None}, "grounding", "SPICE_reason", "coco", "step", "split",
     "beam", "images", "data", "out"}; metric values are fractions (x100 for the paper's
     tables), CLIP-S in [0, 2.5].
  """
  from jaxplore.caption import data as data_lib
  from jaxplore.caption import infer
  from jaxplore.caption import tokenizer as tok_lib
  from jaxplore.caption.load import WeightsError
  from jaxplore.caption.views import ensure_views
  from jaxplore.eval import caption_metrics

  if split not in ("train", "val", "test"):
    raise ValueError(f"--split {split!r}: choose train, val or test")
  if beam < 1:
    raise ValueError(f"--beam {beam} must be >= 1")
  if not 0.0 <= grounded < 1.0:
    raise ValueError(f"--grounded {grounded}: a probability threshold in [0, 1) (0: off)")
  if coco:
    caption_metrics.require_java()  # fail before minutes of decoding, not after
  models = models or load_models(checkpoint)
  cap, clip, clip_dir = models.captioner, models.clip, models.clip_dir
  side = cap.sidecar
  if data_dir is None:
    d = (side.get("config") or {}).get("data")
    if not isinstance(d, dict) or not {"val_dir", "val_count", "family", "size",
                                       "seed"} <= set(d):
      raise WeightsError(f"{checkpoint}: its sidecar holds no data config to find the "
                         f"{split} views. Fix: pass --data DIR (a described-views folder)")
    folder = d.get(f"{split}_dir") or os.path.join(os.path.dirname(d["val_dir"]), split)
    ds = ensure_views(folder, split, d.get(f"{split}_count", d["val_count"]),
                      d["family"], d["size"], d["seed"], d.get("views_per_scene"))
  else:
    ds = data_lib.load_caption_folder(data_dir)
  if max_images:
    ds = data_lib.CaptionDataset(ds.root, ds.image_ids[:max_images],
                                 ds.image_paths[:max_images], ds.captions[:max_images])
  probs_fn = None
  if grounded > 0:
    from jaxplore.caption import grounded as grounded_lib
    probs_fn = grounded_lib.make_object_probabilities(clip.graphdef)
  feats = infer.dataset_features(clip, ds, side["features"], side["max_objects"], chunk,
                                 grid_fn=models.grid, probs_fn=probs_fn)
  infer.check_feature_dim(feats, cap.config, clip_dir)
  cands = infer.caption_split(cap.graphdef, cap.params, feats, cap.tokenizer,
                              cap.config.max_len, chunk, beam=beam, grounded=grounded)

  images = data_lib.load_uint8(ds, clip.image_size)
  ids = tok_lib.encode_captions(clip.tokenizer, cands, clip.text_len)
  # CLIP-S per image, in batches (the CLIP's own image normalisation).
  enc_img, enc_txt = models.encoders
  img = infer.batched(enc_img, (clip.state,), images, chunk)
  txt = infer.batched(enc_txt, (clip.state,), ids, chunk)
  clip_s = caption_metrics.clip_s_from_embeddings(img, txt)
  ref_ids = tok_lib.encode_captions(clip.tokenizer, [r[0] for r in ds.captions],
                                    clip.text_len)
  ref_txt = infer.batched(enc_txt, (clip.state,), ref_ids, chunk)

  suffix = (f"-grounded{grounded:g}" if grounded > 0 else "") + ("" if coco else NOCOCO_SUFFIX)
  out = os.path.abspath(out or os.path.join(checkpoint, f"eval-{split}-beam{beam}{suffix}.json"))
  metrics = {k: None for k in METRICS}
  metrics["CLIP-S"] = float(np.mean(clip_s))
  rows = [{"image_id": i, "caption": c, "references": list(r), "CIDEr-D": None,
           "CLIP-S": float(cs)}
          for i, c, r, cs in zip(ds.image_ids, cands, ds.captions, clip_s)]
  block = split_grounding(ds, cands, img, txt, ref_txt, matcher)
  for row, extra in zip(rows, block.pop("rows")):
    row.update(extra)
  doc = {"metrics": metrics, "grounding": block,
         "SPICE_reason": caption_metrics.SPICE_UNAVAILABLE, "coco": _not_computed(out),
         "step": cap.step, "split": split, "beam": beam, "grounded": grounded,
         "images": len(ds),
         "data": os.path.abspath(ds.root), "out": out, "captions": rows}
  if coco:
    doc = score_document(doc, meteor)
  return _write(doc, out)


def split_grounding(ds, captions: list[str], image_emb: np.ndarray, text_emb: np.ndarray,
                    ref_emb: np.ndarray, matcher: str = "auto", seed: int = 0) -> dict:
  """The "grounding" block of an evaluation (module docstring), with per-row details.

  Args:
    ds: the split (`caption.data.CaptionDataset`; its captions.json holds the truth).
    captions: the model's N captions.
    image_emb, text_emb, ref_emb: float [N, P] CLIP embeddings of the views, the captions
      and each view's first reference caption (any scale).
    seed: of the blind pairing.

  Returns:
    {"computed": True, "matcher", "captions", "blind", "references": grounding metrics,
     "CIDEr-D", "blind CIDEr-D", "CLIP-S", "CLIP-S other view", "CLIP-S margin",
     "CLIP-S references", "rows": N dicts (truth, mentioned, hallucinated, missed)}, or
    {"computed": False, "reason"} for a folder without per-view objects.
  """
  from jaxplore.caption import cider
  from jaxplore.caption import data as data_lib
  from jaxplore.eval import caption_metrics, grounding

  meta = {int(im["id"]): im for im in data_lib.read_captions_json(ds.root)["images"]}
  if not all("objects" in meta[i] for i in ds.image_ids):
    reason = (f"{ds.root}/captions.json has no per-view 'objects': grounding needs a "
              "described-views folder (`jaxplore data views`)")
    return {"computed": False, "reason": reason, "rows": [{} for _ in ds.image_ids]}
  truths = [grounding.truth_of(meta[i]) for i in ds.image_ids]
  block = grounding.split_grounding(captions, ds.captions, truths, matcher, seed)
  pair = np.asarray(block.pop("blind_pairing"))
  gts = {k: [cider.coco_tokenize(r) for r in refs] for k, refs in enumerate(ds.captions)}
  cands = [cider.coco_tokenize(c) for c in captions]
  own, _ = cider.corpus_cider_d(gts, {k: c for k, c in enumerate(cands)})
  blind, _ = cider.corpus_cider_d(gts, {k: cands[j] for k, j in enumerate(pair)})
  image_emb, text_emb = np.asarray(image_emb), np.asarray(text_emb)
  clip_s = caption_metrics.clip_s_from_embeddings(image_emb, text_emb)
  # The same caption with another apartment's view: what CLIP-S gives without grounding.
  other = caption_metrics.clip_s_from_embeddings(image_emb[pair], text_emb)
  clip_s_refs = caption_metrics.clip_s_from_embeddings(image_emb, ref_emb)
  details = grounding.scored_rows(captions, truths, block["matcher"])
  rows = [dict(truth.to_json(), **d) for truth, d in zip(truths, details)]
  return {"computed": True, **block, "CIDEr-D": own, "blind CIDEr-D": blind,
          "CLIP-S": float(np.mean(clip_s)), "CLIP-S other view": float(np.mean(other)),
          "CLIP-S margin": float(np.mean(np.asarray(clip_s) - other)),
          "CLIP-S references": float(np.mean(clip_s_refs)), "rows": rows}


def _not_computed(path: str) -> dict:
  return {"computed": False,
          "reason": "--no-coco: pycocoevalcap's PTB tokenizer and METEOR need Java, so BLEU, "
                    "METEOR, ROUGE-L and CIDEr-D were not computed (null); CLIP-S was",
          "how": f"on a machine with Java: jaxplore evaluate captioner --rescore {path}"}


def score_document(doc: dict, meteor: bool = True) -> dict:
  """Fills the COCO metrics of an evaluation document from its rows (CLIP-S kept).

  Args:
    doc: {"metrics": {...}, "captions": [{"image_id", "caption", "references", "CLIP-S",
      ...}], ...}, as `evaluate` builds it (checked by `check_document`).
    meteor: False leaves METEOR null.

  Returns:
    A new document: metrics BLEU-1..4, METEOR, ROUGE-L, CIDEr-D (fractions), SPICE None with
    its reason, per-row CIDEr-D, "coco": {"computed": True}.
  """
  from jaxplore.eval import caption_metrics

  rows = doc["captions"]
  refs = {r["image_id"]: list(r["references"]) for r in rows}
  cands = {r["image_id"]: r["caption"] for r in rows}
  scorer = caption_metrics.CaptionScorer(meteor=meteor)
  try:
    scores = scorer.score(refs, cands)
  finally:
    scorer.close()
  metrics = dict(doc["metrics"])
  metrics.update({k: scores[k] for k in COCO_METRICS})
  metrics["SPICE"] = None
  # per_image follows the references' key order, i.e. the rows' order.
  new_rows = [dict(r, **{"CIDEr-D": float(c)})
              for r, c in zip(rows, scores["per_image"]["CIDEr-D"])]
  return dict(doc, metrics=metrics, SPICE_reason=scores["SPICE_reason"],
              coco={"computed": True}, captions=new_rows)


def check_document(doc, path: str) -> None:
  """Raises ValueError unless `doc` is an `evaluate captioner` JSON with rows to score."""
  def bad(why):
    return ValueError(f"{path} is not a `jaxplore evaluate captioner` JSON (as --no-coco "
                      f"writes): {why}")
  if not isinstance(doc, dict):
    raise bad(f"the top level is a {type(doc).__name__}, not an object")
  missing = [k for k in ("metrics", "captions") if k not in doc]
  if missing:
    raise bad(f"no {' or '.join(repr(k) for k in missing)} field")
  if not isinstance(doc["metrics"], dict) or not isinstance(doc["metrics"].get("CLIP-S"),
                                                            (int, float)):
    raise bad("'metrics' has no numeric 'CLIP-S'")
  rows = doc["captions"]
  if not isinstance(rows, list) or not rows:
    raise bad("'captions' is not a non-empty list of rows")
  seen = set()
  for i, r in enumerate(rows):
    if not isinstance(r, dict) or any(k not in r for k in ("image_id", "caption",
                                                           "references")):
      raise bad(f"captions[{i}] lacks image_id, caption or references")
    if not isinstance(r["caption"], str):
      raise bad(f"captions[{i}].caption is not a string")
    refs = r["references"]
    if not isinstance(refs, list) or not refs or not all(isinstance(x, str) for x in refs):
      raise bad(f"captions[{i}].references is not a non-empty list of strings")
    if r["image_id"] in seen:
      raise bad(f"image_id {r['image_id']!r} appears twice")
    seen.add(r["image_id"])
  if "images" in doc and doc["images"] != len(rows):
    raise bad(f"'images' is {doc['images']} but there are {len(rows)} caption rows")


def rescore(path: str, out: str | None = None, meteor: bool = True) -> dict:
  """Computes the COCO metrics of a `--no-coco` evaluation JSON (no model, no JAX).

  Args:
    path: a JSON written by `evaluate(..., coco=False)` (a complete one is rescored too).
    out: where to write the completed JSON (default: next to `path`, without its
      "-nococo" suffix, e.g. eval-test-beam3.json; `<name>-rescored.json` otherwise).
    meteor: False leaves METEOR null.

  Returns:
    The document without its rows, as `evaluate` returns it.
  """
  from jaxplore.eval import caption_metrics

  try:
    with open(path) as f:
      doc = json.load(f)
  except FileNotFoundError as err:
    raise ValueError(f"--rescore {path}: no such file") from err
  except (json.JSONDecodeError, UnicodeDecodeError) as err:
    raise ValueError(f"--rescore {path}: not JSON ({err})") from err
  check_document(doc, path)
  caption_metrics.require_java()
  if out is None:
    stem, ext = os.path.splitext(os.path.abspath(path))
    stem = stem[:-len(NOCOCO_SUFFIX)] if stem.endswith(NOCOCO_SUFFIX) else stem + "-rescored"
    out = stem + (ext or ".json")
  out = os.path.abspath(out)
  doc = score_document(doc, meteor)
  doc["coco"] = {"computed": True, "rescored_from": os.path.abspath(path)}
  return _write(dict(doc, out=out), out)


def _write(doc: dict, out: str) -> dict:
  """Writes the document (rows included) to `out`; returns it without its rows."""
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  with open(out, "w") as f:
    json.dump(doc, f, indent=1)
  return {k: v for k, v in doc.items() if k != "captions"}


def format_table(result: dict) -> str:
  """A two-column text table of the metrics (x100 like the paper, CLIP-S as is)."""
  g = result.get
  grounded = f", grounded {g('grounded')}" if g("grounded") else ""
  lines = [f"captioner step {g('step', '?')}, {g('split', '?')} ({g('images', '?')} views), "
           f"beam {g('beam', '?')}{grounded}", f"{'metric':<10} {'value':>8}"]
  for k in METRICS:
    v = result["metrics"].get(k)
    if v is None:
      lines.append(f"{k:<10} {'n/a':>8}")
    else:
      lines.append(f"{k:<10} {v if k == 'CLIP-S' else 100 * v:>8.2f}")
  lines.append(f"SPICE n/a: {g('SPICE_reason', '')}")
  lines += format_grounding(g("grounding"))
  coco = g("coco") or {}
  if coco.get("computed") is False:
    lines.append(f"COCO metrics n/a: {coco['reason']}; {coco['how']}")
  if coco.get("rescored_from"):
    lines.append(f"rescored from: {coco['rescored_from']}")
  lines.append(f"written: {result['out']}")
  return "\n".join(lines)


def _pct(v) -> str:
  return "n/a" if v is None else f"{100 * v:.1f}"


def format_grounding(block: dict | None) -> list[str]:
  """Text lines of an evaluation's "grounding" block (percentages; CLIP-S as is)."""
  if not block:
    return []
  if not block.get("computed"):
    return [f"grounding n/a: {block.get('reason', '')}"]
  G = GROUNDING_METRICS
  lines = [f"grounding ({block['matcher']} matcher)  " + " ".join(f"{k:>13}" for k in G)]
  for name in ("captions", "blind", "references"):
    m = block[name]
    lines.append(f"  {name:<10}" + " " * 14 + " ".join(f"{_pct(m[k]):>13}" for k in G)
                 + f"   ({m['mentions_per_caption'] or 0:.2f} objects named per caption)")
  lines.append(f"CIDEr-D (COCO tokens): {100 * block['CIDEr-D']:.1f}, blind "
               f"{100 * block['blind CIDEr-D']:.1f}")
  lines.append(f"CLIP-S own view {block['CLIP-S']:.3f}, another apartment's view "
               f"{block['CLIP-S other view']:.3f}, margin {block['CLIP-S margin']:+.3f}; "
               f"first reference {block['CLIP-S references']:.3f}")
  return lines


@dataclasses.dataclass(frozen=True)
class Request:
  """What `jaxplore evaluate captioner` asks for: a checkpoint to decode and score, or a
  --no-coco JSON to rescore (`rescore`), never both.

  Attributes:
    checkpoint: a `jaxplore train captioner` workdir (decode, CLIP-S, COCO metrics).
    rescore: a `--no-coco` evaluation JSON whose COCO metrics to compute.
    coco: False skips the Java scorers (CLIP-S only); only with `checkpoint`.
    split, beam, data, max_images, out, grounded: as `evaluate` (out also for `rescore`).
  """
  checkpoint: str | None = None
  rescore: str | None = None
  coco: bool = True
  split: str = "test"
  beam: int = 3
  data: str | None = None
  max_images: int = 0
  out: str | None = None
  grounded: float = 0.0


def run(req: Request) -> dict:
  """Evaluates or rescores as `req` asks; returns the result `format_table` prints.

  Raises:
    ValueError: a request that names both or neither of checkpoint and rescore, or no Java
      where the COCO metrics need it (the message says how to go without).
  """
  from jaxplore.eval.caption_metrics import JavaNotFoundError
  try:
    if req.rescore:
      if req.checkpoint or not req.coco:
        raise ValueError("--rescore FILE scores a --no-coco JSON on its own: give neither "
                         "--checkpoint nor --no-coco with it")
      return rescore(req.rescore, out=req.out)
    if not req.checkpoint:
      raise ValueError("give --checkpoint DIR (decode and score a split) or --rescore FILE "
                       "(score a --no-coco JSON)")
    return evaluate(req.checkpoint, split=req.split, beam=req.beam, out=req.out,
                    data_dir=req.data, max_images=req.max_images, coco=req.coco,
                    grounded=req.grounded)
  except JavaNotFoundError as err:  # bad environment, reported like bad input (exit 2)
    raise ValueError(f"{err} Or decode with --no-coco here and run --rescore FILE where "
                     "Java is.") from err
