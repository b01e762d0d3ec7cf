"""Copies a trained mapper + pose estimator into weights/ with its parameters only and a manifest.

  python scripts/ship_mapper.py --workdir runs/mapper-half --out weights/mapper \
      --command "jaxplore train mapper --config configs/mapper/half.py --workdir runs/mapper-half"

Keeps the latest step's `params/...` arrays (no optimiser moments: a third of the bytes) and
its JSON sidecar, written with the project's Checkpointer (data files split at 8 MB), so
`train.checkpoint.load_mapping_models(out)` and `jaxplore explore --mapper-checkpoint OUT`
read it. MANIFEST.json: command, commit, device, step, parameter counts and the run's last
train/val metrics (from metrics.jsonl). Refuses to write a file over 16 MB.
"""
import argparse
import json
import os
import shutil
import subprocess

import jax
import numpy as np

from jaxplore.train import checkpoint


def last_metrics(workdir: str) -> dict:
  """The latest value of every key in workdir/metrics.jsonl ({} if there is none)."""
  out = {}
  path = os.path.join(workdir, "metrics.jsonl")
  if os.path.exists(path):
    with open(path) as f:
      for line in f:
        out.update(json.loads(line))
  return out


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--workdir", required=True, help="a `jaxplore train mapper` workdir")
  p.add_argument("--out", default="weights/mapper")
  p.add_argument("--command", required=True, help="the training command, for the manifest")
  p.add_argument("--commit", default=os.environ.get("JAXPLORE_COMMIT"),
                 help="commit of the training code (default: $JAXPLORE_COMMIT or git HEAD)")
  a = p.parse_args(argv)
  src = checkpoint.Checkpointer(a.workdir, max_to_keep=None)
  step = src.latest_step()
  if step is None:
    raise SystemExit(f"--workdir {a.workdir}: no checkpoint there")
  raw = src.restore_raw(step)
  side = src.read_sidecar(step)
  src.close()
  params = {k: v for k, v in raw.items() if k.startswith("params/")}
  if not params:
    raise SystemExit(f"{a.workdir} step {step}: no params/ arrays in the checkpoint")
  if os.path.exists(a.out):
    shutil.rmtree(a.out)
  dst = checkpoint.Checkpointer(a.out, max_to_keep=None)
  dst.save(step, checkpoint._nest(params), side)
  dst.close()
  commit = a.commit or subprocess.check_output(["git", "rev-parse", "--short", "HEAD"],
                                                 text=True).strip()
  count = lambda prefix: int(sum(np.size(v) for k, v in params.items() if k.startswith(prefix)))
  manifest = dict(model="mapper + pose estimator (jaxplore.mapping)", command=a.command,
                  commit=commit, device=f"{jax.devices()[0].platform}:"
                  f"{jax.devices()[0].device_kind}", step=int(step),
                  mapper_parameters=count("params/mapper/"),
                  pose_parameters=count("params/pose/"),
                  metrics=last_metrics(a.workdir), config=side.get("config", {}))
  with open(os.path.join(a.out, "MANIFEST.json"), "w") as f:
    json.dump(manifest, f, indent=1)
  big = checkpoint.files_over_limit(a.out)
  if big:
    raise SystemExit(f"over the 16 MB a shipped file may weigh: {', '.join(big)}; lower "
                     "checkpoint.DATA_FILE_BYTES or ship fewer arrays")
  print(json.dumps({k: v for k, v in manifest.items() if k != "config"}, indent=1))


if __name__ == "__main__":
  main()
