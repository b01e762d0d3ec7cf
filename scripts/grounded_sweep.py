"""Object precision / recall of grounded decoding against its threshold (`caption.grounded`).

    python scripts/grounded_sweep.py --checkpoint weights/captioner --data data/views-look \
        --beam 3 --out benchmarks/results/grounded_sweep.csv

Per split and threshold, three decodings scored with `eval.grounding` (the evaluation's
matcher), so what each lever of `caption.grounded` buys shows: "choose" (the first of K
plain beams that names only supported objects), "constrain" (decoding constrained to the
supported objects, the best beam), "grounded" (what `caption_split(grounded=T)` does: the
candidates of both decodings and the truncated plain beams, rescored by the captioner).
Threshold 0 is plain beam search. Fluency is measured beside grounding, since constrained
decoding can write nonsense that names nothing: CIDEr-D (jaxplore's scorer on COCO
tokens), the share of `grounded.degenerate` captions and words per caption. Also scores
the object head alone as a tagger (its supported set as the "mentions"), the captioner's
detector.
The threshold chosen on val (`grounded.choose_threshold`: the worst val split furthest
inside the issue's goals) is printed; `jaxplore evaluate captioner --grounded T` then scores
test with it. The views folders are `python -m jaxplore.caption.views` output
(DATA/<split>/parts/<family>, as scripts/gpu_captioner.sh makes them).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys

import numpy as np
from tqdm import tqdm

from jaxplore.caption import cider
from jaxplore.caption import data as data_lib
from jaxplore.caption import grounded, infer
from jaxplore.eval import evaluate_captioner as ev
from jaxplore.eval import grounding


def head_as_tagger(supported, truths) -> dict:
  """Grounding metrics of the object head's supported sets read as captions' mentions."""
  return grounding.aggregate([grounding.caption_counts(s, frozenset(), t)
                              for s, t in zip(supported, truths)])


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", default="weights/captioner")
  p.add_argument("--data", default="data/views-look")
  p.add_argument("--splits", default="val/small,val/large,test/small,test/large")
  p.add_argument("--beam", type=int, default=8)
  p.add_argument("--thresholds", default="0,0.7,0.8,0.85,0.9")
  p.add_argument("--matcher", default="auto", choices=("auto", "spacy", "synonyms"))
  p.add_argument("--chunk", type=int, default=32)
  p.add_argument("--out", default="benchmarks/results/grounded_sweep.csv")
  argv = sys.argv[1:] if argv is None else list(argv)
  a = p.parse_args(argv)
  command = " ".join(["python scripts/grounded_sweep.py", *argv])

  models = ev.load_models(a.checkpoint)
  cap, clip = models.captioner, models.clip
  probs_fn = grounded.make_object_probabilities(clip.graphdef)
  thresholds = [float(t) for t in a.thresholds.split(",")]
  commit = os.environ.get("JAXPLORE_COMMIT") or subprocess.run(
      ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
  rows = []
  for name in tqdm(a.splits.split(","), desc="splits"):
    split, family = name.split("/")
    ds = data_lib.load_caption_folder(os.path.join(a.data, split, "parts", family))
    meta = {int(im["id"]): im for im in data_lib.read_captions_json(ds.root)["images"]}
    truths = [grounding.truth_of(meta[i]) for i in ds.image_ids]
    feats = infer.dataset_features(clip, ds, cap.sidecar["features"],
                                   cap.sidecar["max_objects"], a.chunk, grid_fn=models.grid,
                                   probs_fn=probs_fn)
    args = (cap.graphdef, cap.params, feats, cap.tokenizer, cap.config.max_len, a.chunk)
    plain = infer.caption_beams(*args, a.beam)
    gts = {k: [cider.coco_tokenize(r) for r in refs] for k, refs in enumerate(ds.captions)}
    probs = np.asarray(feats.object_probs)
    for t in thresholds:
      ok = grounded.supported_sets(probs, t)
      constrained = infer.caption_beams(*args, a.beam, ok) if t > 0 else plain
      tag = head_as_tagger(ok, truths)
      for mode in ("choose", "constrain", "grounded"):
        if mode == "choose":
          texts = [b[j] for b, j in zip(plain, grounded.choose(plain, ok))]
        elif mode == "constrain":
          texts = [b[0] for b in constrained]
        else:
          texts = infer.caption_split(*args, beam=a.beam, grounded=t) if t > 0 else \
              [b[0] for b in plain]
        m = grounding.grounding_metrics(texts, truths, a.matcher)
        own, _ = cider.corpus_cider_d(gts, {k: cider.coco_tokenize(c)
                                            for k, c in enumerate(texts)})
        rows.append({"split": name, "mode": mode, "beam": a.beam, "threshold": t,
                     "views": len(ds), **{k: round(float(m[k]), 4) for k in grounding.METRICS},
                     "mentions_per_caption": round(float(m["mentions_per_caption"]), 4),
                     "CIDEr-D": round(100 * own, 1),
                     "degenerate": round(float(np.mean([grounded.degenerate(c)
                                                        for c in texts])), 4),
                     "words_per_caption": round(float(np.mean([len(c.split())
                                                               for c in texts])), 2),
                     "head_precision": round(float(tag["precision"]), 4),
                     "head_recall": round(float(tag["recall"]), 4),
                     "captioner": a.checkpoint, "commit": commit, "command": command})
        print(json.dumps({k: rows[-1][k] for k in ("split", "mode", "threshold", "precision",
                                                     "recall", "CHAIRs", "CIDEr-D",
                                                     "degenerate", "head_precision")}),
              flush=True)
  val = [r for r in rows if r["split"].startswith("val/") and r["mode"] == "grounded"]

  best, margins = grounded.choose_threshold(
      lambda t: [r for r in val if r["threshold"] == t], thresholds)
  for t, margin in margins:
    print(f"threshold {t}: the worst val split is {margin:+.4f} inside the goals", flush=True)
  print(f"chosen on val: threshold {best} (the worst val split furthest inside the goals "
        f"{grounded.GOALS})", flush=True)
  os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
  with open(a.out, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
  print(f"wrote {a.out}")


if __name__ == "__main__":
  main()
