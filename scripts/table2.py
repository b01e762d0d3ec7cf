"""Collects `jaxplore evaluate captioner` results into the paper's Table 2 (CSV + markdown).

  python scripts/table2.py runs/table2 --csv benchmarks/results/table2.csv \
      --command "bash scripts/table2_cpu.sh"

Each sub-folder of the root is one captioner run holding `eval-test-beam<k>.json`; a row
gives the model's sizes (from the checkpoint's sidecar), its XE/SCST steps and the metrics
x 100 (CLIP-S as is, in [0, 2.5]). SPICE is unavailable offline and stays empty.
"""
import argparse
import csv
import datetime
import glob
import json
import os

from jaxplore.bench import common
from jaxplore.checkpoint import Checkpointer

COLUMNS = ("BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D", "SPICE", "CLIP-S")


def read_sidecar(run_dir: str) -> dict:
  """The run's checkpoint sidecar, or its `sidecar.json` copy (--export-sidecars) where the
  checkpoints did not travel (a GPU run whose weights stayed on the device)."""
  path = os.path.join(run_dir, "sidecar.json")
  if os.path.exists(path):
    with open(path) as f:
      return json.load(f)
  ckpt = Checkpointer(run_dir, create=False)
  try:
    return ckpt.read_sidecar()
  finally:
    ckpt.close()


def export_sidecars(root: str) -> None:
  """Writes <run>/sidecar.json for every run under root that has checkpoints."""
  for run in sorted(os.listdir(root)):
    if os.path.isdir(os.path.join(root, run, "checkpoints")):
      side = read_sidecar(os.path.join(root, run))
      with open(os.path.join(root, run, "sidecar.json"), "w") as f:
        json.dump(side, f)


def rows(root: str, beam: int) -> list[dict]:
  out = []
  for run in sorted(os.listdir(root)):
    path = os.path.join(root, run, f"eval-test-beam{beam}.json")
    if not os.path.exists(path):
      continue
    with open(path) as f:
      result = json.load(f)
    side = read_sidecar(os.path.join(root, run))
    cap = side["captioner"]
    row = dict(model=run, features=side["features"], dec_layers=cap["dec_layers"],
               enc_layers=cap["enc_layers"], d_model=cap["d_model"], heads=cap["num_heads"],
               step=result["step"], phase=side["phase"], images=result["images"], beam=beam)
    for name in COLUMNS:
      v = result["metrics"].get(name)
      row[name] = "" if v is None else round(v if name == "CLIP-S" else 100 * v, 2)
    out.append(row)
  return out


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("root")
  p.add_argument("--beam", type=int, default=3)
  p.add_argument("--csv", default=None)
  p.add_argument("--command", default="")
  p.add_argument("--commit", default=None, help="the commit trained (default: HEAD now)")
  p.add_argument("--device", default="cpu (2 cores)", help="where the runs trained")
  p.add_argument("--export-sidecars", action="store_true",
                 help="only write <run>/sidecar.json for each run (to carry them off a GPU)")
  a = p.parse_args()
  if a.export_sidecars:
    export_sidecars(a.root)
    return
  table = rows(a.root, a.beam)
  if not table:
    raise SystemExit(f"no eval-test-beam{a.beam}.json under {a.root}/*/")
  stamp = dict(device=a.device, commit=a.commit or common.commit(), command=a.command,
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
  print("| model | dec layers, d, heads | XE steps | " + " | ".join(COLUMNS) + " |")
  print("|---|---|---|" + "---|" * len(COLUMNS))
  for r in table:
    print(f"| {r['model']} | {r['dec_layers']}, {r['d_model']}, {r['heads']} | {r['step']} | "
          + " | ".join(str(r[c]) if r[c] != "" else "n/a" for c in COLUMNS) + " |")
  if a.csv:
    new = not os.path.exists(a.csv)
    with open(a.csv, "a", newline="") as f:
      w = csv.DictWriter(f, list(table[0]) + list(stamp))
      if new:
        w.writeheader()
      w.writerows(dict(r, **stamp) for r in table)


if __name__ == "__main__":
  main()
