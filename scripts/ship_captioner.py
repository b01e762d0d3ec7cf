"""Copies a trained captioner (+ its CLIP) into weights/captioner/ with a MANIFEST.json.

  python scripts/ship_captioner.py --captioner runs/captioner-cpu --clip runs/clip-cpu \
      --command "bash scripts/train_cpu_captioner.sh"

Only the latest checkpoint of each is kept; each file must stay under 16 MB.
"""
import argparse
import json
import os
import shutil

from jaxplore.bench import common as bench_common
from jaxplore import checkpoint


def _latest(workdir: str) -> str:
  steps = sorted(int(s) for s in os.listdir(os.path.join(workdir, "checkpoints")) if s.isdigit())
  return str(steps[-1])


def _copy_run(src: str, dst: str) -> str:
  step = _latest(src)
  os.makedirs(os.path.join(dst, "checkpoints"), exist_ok=True)
  shutil.copytree(os.path.join(src, "checkpoints", step), os.path.join(dst, "checkpoints", step))
  shutil.copytree(os.path.join(src, "tokenizer"), os.path.join(dst, "tokenizer"))
  return step


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--captioner", required=True)
  p.add_argument("--clip", required=True)
  p.add_argument("--command", required=True)
  p.add_argument("--out", default="weights/captioner")
  a = p.parse_args()
  if os.path.exists(a.out):
    shutil.rmtree(a.out)
  cap_step = _copy_run(a.captioner, a.out)
  clip_step = _copy_run(a.clip, os.path.join(a.out, "clip"))
  evals = {}
  for name in os.listdir(a.captioner):
    if name.startswith("eval-") and name.endswith(".json"):
      with open(os.path.join(a.captioner, name)) as f:
        e = json.load(f)
      evals[name[:-5]] = {k: v for k, v in e.items() if k not in ("captions", "per_image")}
  clip_val = {}
  with open(os.path.join(a.clip, "metrics.jsonl")) as f:
    for line in f:
      row = json.loads(line)
      clip_val.update({k: v for k, v in row.items() if k.startswith("val/")})
  commit = bench_common.commit()
  manifest = dict(command=a.command, commit=commit, captioner_step=int(cap_step),
                  clip_step=int(clip_step), device="cpu (2 cores)", clip_val=clip_val,
                  captioner_eval=evals)
  with open(os.path.join(a.out, "MANIFEST.json"), "w") as f:
    json.dump(manifest, f, indent=2)
  big = checkpoint.files_over_limit(a.out)
  if big:
    raise SystemExit(f"over the 16 MB a shipped file may weigh: {', '.join(big)}; lower "
                     "checkpoint.DATA_FILE_BYTES or ship fewer arrays")
  print(json.dumps(manifest, indent=2)[:3000])


if __name__ == "__main__":
  main()
