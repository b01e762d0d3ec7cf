"""Copies a trained mapper + pose estimator into weights/ with its parameters only and a manifest.

  python scripts/ship_mapper.py --workdir runs/mapper-half --out weights/mapper \
      --command "jaxplore train mapper --config configs/mapper/half.py --workdir runs/mapper-half"

Keeps the latest step's `params/...` arrays (no optimiser moments: a third of the bytes) and
its JSON sidecar, written with the project's Checkpointer (data files split at 8 MB), so
`mapping.load.load_mapping_models(out)` and `jaxplore explore --mapper-checkpoint OUT`
read it. MANIFEST.json: command, commit, device, step, parameter counts and the run's last
train/val metrics (from metrics.jsonl). Refuses to write a file over 16 MB.

--workdir may be a shipped folder (one with MANIFEST.json): its command, commit, device and
metrics carry over, so re-shipping keeps the run's provenance.
--pose-temperature T replaces the learned scan-matching temperature (params/pose/
log_temperature) by T and says so in the manifest. With pose_grad_to_mapper off (every
config) the pose loss never reaches the mapper and the data never use the estimator, so the
result is the run the config would have made with learn_temperature = False at T.
"""
import argparse
import json
import os
import shutil

import jax
import numpy as np

from jaxplore.bench import common as bench_common
from jaxplore import checkpoint
from jaxplore.report import curves


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--workdir", required=True, help="a `jaxplore train mapper` workdir")
  p.add_argument("--out", default="weights/mapper")
  p.add_argument("--command", default=None,
                 help="the training command, for the manifest (required unless --workdir "
                      "is a shipped folder)")
  p.add_argument("--commit", default=None,
                 help="commit of the training code (default: $JAXPLORE_COMMIT or git HEAD)")
  p.add_argument("--pose-temperature", type=float, default=None,
                 help="replace the learned scan-matching temperature by this value")
  a = p.parse_args(argv)
  if os.path.realpath(a.out) == os.path.realpath(a.workdir):
    # --out is emptied before it is written: in place, a failed write would lose the weights.
    raise SystemExit(f"--out {a.out} is --workdir: write to another folder, then move it")
  if a.pose_temperature is not None and not a.pose_temperature > 0:
    raise SystemExit(f"--pose-temperature {a.pose_temperature}: must be > 0")
  shipped = {}
  if os.path.exists(os.path.join(a.workdir, "MANIFEST.json")):
    with open(os.path.join(a.workdir, "MANIFEST.json")) as f:
      shipped = json.load(f)
  if a.command is None and "command" not in shipped:
    raise SystemExit("--command is required: the training command, for the manifest")
  src = checkpoint.Checkpointer(a.workdir, max_to_keep=None, create=False)
  step = src.latest_step()
  if step is None:
    raise SystemExit(f"--workdir {a.workdir}: no checkpoint there")
  raw = src.restore_raw(step)
  side = src.read_sidecar(step)
  src.close()
  params = {k: v for k, v in raw.items() if k.startswith("params/")}
  if not params:
    raise SystemExit(f"{a.workdir} step {step}: no params/ arrays in the checkpoint")
  notes = dict(shipped.get("notes", {}))
  if a.pose_temperature is not None:
    key = "params/pose/log_temperature"
    if key not in params:
      raise SystemExit(f"--pose-temperature: {a.workdir} has no {key} (not a scan-matching "
                       "pose estimator with a learned temperature)")
    learned = float(np.exp(np.asarray(params[key])))
    params[key] = np.asarray(np.log(a.pose_temperature), np.asarray(params[key]).dtype)
    notes["pose_temperature"] = (f"set to {a.pose_temperature:g} by ship_mapper.py "
                                 f"--pose-temperature (the run had learned {learned:.4g})")
  if os.path.exists(a.out):
    shutil.rmtree(a.out)
  dst = checkpoint.Checkpointer(a.out, max_to_keep=None)
  dst.save(step, checkpoint.nest(params), side)
  dst.close()
  commit = a.commit or shipped.get("commit") or bench_common.commit()
  device = shipped.get("device") or f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}"
  count = lambda prefix: int(sum(np.size(v) for k, v in params.items() if k.startswith(prefix)))
  manifest = dict(model="mapper + pose estimator (jaxplore.mapping)",
                  command=a.command or shipped["command"], commit=commit, device=device,
                  step=int(step), mapper_parameters=count("params/mapper/"),
                  pose_parameters=count("params/pose/"),
                  metrics=curves.latest_values(a.workdir) or shipped.get("metrics", {}),
                  config=side.get("config", {}))
  if shipped.get("commit_note"):
    notes["commit"] = shipped["commit_note"]
  if notes:
    manifest["notes"] = notes
  with open(os.path.join(a.out, "MANIFEST.json"), "w") as f:
    json.dump(manifest, f, indent=1)
  big = checkpoint.files_over_limit(a.out)
  if big:
    raise SystemExit(f"over the 16 MB a shipped file may weigh: {', '.join(big)}; lower "
                     "checkpoint.DATA_FILE_BYTES or ship fewer arrays")
  print(json.dumps({k: v for k, v in manifest.items() if k != "config"}, indent=1))


if __name__ == "__main__":
  main()
