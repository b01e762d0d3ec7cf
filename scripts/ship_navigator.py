"""Copies a trained navigator into weights/ with its policies only and a manifest.

  python scripts/ship_navigator.py --workdir runs/nav-cpu --out weights/navigator \
      --command "jaxplore train navigator --config configs/navigator/cpu.py ..." \
      --table1 benchmarks/results/table1.csv

Keeps the latest step's policy arrays (`global/...`, `local/...`: no optimiser moments) and
its JSON sidecar (navigator config, map size, reward), written with the project's
Checkpointer, so `nav.navigator.load_navigator(out)`, `jaxplore evaluate navigator
--checkpoint OUT` and `jaxplore explore --agent OUT` (the default when weights/navigator
exists) read it. MANIFEST.json: command, commit, device, step, parameter counts, the run's
last training metrics (metrics.jsonl) and, with --table1, the Table 1 rows whose agent is
this workdir. Refuses to write a file over 16 MB.
"""
import argparse
import csv
import json
import os
import shutil

import jax
import numpy as np

from jaxplore import checkpoint
from jaxplore.report import curves
from jaxplore.bench import common as bench_common
from jaxplore.nav import navigator as nav_lib

POLICIES = ("global/", "local/")


def table1_rows(path: str, workdir: str) -> list[dict]:
  """The rows of a Table 1 CSV whose agent names `workdir` (by its folder name)."""
  name = os.path.basename(os.path.normpath(workdir))
  with open(path, newline="") as f:
    return [r for r in csv.DictReader(f) if name in r.get("agent", "")]


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--workdir", required=True, help="a `jaxplore train navigator` workdir")
  p.add_argument("--out", default="weights/navigator")
  p.add_argument("--command", required=True, help="the training command, for the manifest")
  p.add_argument("--commit", default=None,
                 help="commit of the training code (default: $JAXPLORE_COMMIT or git HEAD)")
  p.add_argument("--table1", default=None, help="a Table 1 CSV to copy this run's rows from")
  a = p.parse_args(argv)
  if os.path.realpath(a.out) == os.path.realpath(a.workdir):
    raise SystemExit(f"--out {a.out} is --workdir: write to another folder, then move it")
  src = checkpoint.Checkpointer(a.workdir, max_to_keep=None, create=False)
  step = src.latest_step()
  if step is None:
    raise SystemExit(f"--workdir {a.workdir}: no checkpoint there")
  raw = src.restore_raw(step)
  side = src.read_sidecar(step)
  src.close()
  if side.get("kind") != nav_lib.KIND:
    raise SystemExit(f"--workdir {a.workdir}: a {side.get('kind')!r} checkpoint, not a "
                     f"navigator ({nav_lib.KIND!r}); pass a `jaxplore train navigator` workdir")
  params = {k: v for k, v in raw.items() if k.startswith(POLICIES)}
  if os.path.exists(a.out):
    shutil.rmtree(a.out)
  dst = checkpoint.Checkpointer(a.out, max_to_keep=None)
  dst.save(step, checkpoint.nest(params), side)
  dst.close()
  nav_lib.load_navigator(a.out)    # what explore and the evaluation will do: fail here first
  count = lambda prefix: int(sum(np.size(v) for k, v in params.items() if k.startswith(prefix)))
  manifest = dict(model=f"navigator (jaxplore.nav), reward {side.get('reward')}",
                  command=a.command, commit=a.commit or bench_common.commit(),
                  device=f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
                  step=int(step), global_parameters=count("global/"),
                  local_parameters=count("local/"), map_size=side.get("map_size"),
                  mapping_checkpoint=side.get("mapping_checkpoint"),
                  metrics=curves.latest_values(a.workdir),
                  table1=table1_rows(a.table1, a.workdir) if a.table1 else [])
  with open(os.path.join(a.out, "MANIFEST.json"), "w") as f:
    json.dump(manifest, f, indent=1)
  big = checkpoint.files_over_limit(a.out)
  if big:
    raise SystemExit(f"over the 16 MB a shipped file may weigh: {', '.join(big)}")
  print(json.dumps({k: v for k, v in manifest.items() if k != "metrics"}, indent=1))


if __name__ == "__main__":
  main()
