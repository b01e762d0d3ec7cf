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
from jaxplore.train.checkpoint import Checkpointer

COLUMNS = ("BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D", "SPICE", "CLIP-S")


def rows(root: str, beam: int) -> list[dict]:
  out = []
  for run in sorted(os.listdir(root)):
    path = os.path.join(root, run, f"eval-test-beam{beam}.json")
    if not os.path.exists(path):
      continue
    with open(path) as f:
      result = json.load(f)
    ckpt = Checkpointer(os.path.join(root, run))
    side = ckpt.read_sidecar()
    ckpt.close()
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
  a = p.parse_args()
  table = rows(a.root, a.beam)
  if not table:
    raise SystemExit(f"no eval-test-beam{a.beam}.json under {a.root}/*/")
  stamp = dict(device="cpu (2 cores)", commit=a.commit or common.commit(), command=a.command,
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
