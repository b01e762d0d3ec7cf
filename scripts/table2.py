"""Collects `jaxplore evaluate captioner` results into the paper's Table 2 (CSV + markdown).

  python scripts/table2.py runs/table2 --csv benchmarks/results/table2.csv \
      --command "bash scripts/table2_cpu.sh"

Each sub-folder of the root is one captioner run holding `eval-test-beam<k>.json` (or only
its `-nococo` form, whose COCO columns stay empty); a row gives the model's sizes (from the
checkpoint's sidecar), its XE/SCST steps and the metrics x 100 (CLIP-S as is, in [0, 2.5]).
SPICE is unavailable offline and stays empty. The grounding columns (issue 19,
`eval.grounding`) come from the evaluation's "grounding" block: object precision and recall,
room accuracy, CHAIRi, CHAIRs (x 100), the blind baseline's precision, recall, CHAIRs and
CIDEr-D (each view scored with the caption of a random view of another apartment), and the
CLIP-S margin (own view minus another apartment's view); empty for evaluations made before
the block existed.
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
# (column, block entry, metric or None, scale): x 100 for ratios, CLIP-S margin as is.
GROUNDING = (("precision", "captions", "precision", 100), ("recall", "captions", "recall", 100),
             ("room_acc", "captions", "room_accuracy", 100),
             ("CHAIRi", "captions", "CHAIRi", 100), ("CHAIRs", "captions", "CHAIRs", 100),
             ("blind_precision", "blind", "precision", 100),
             ("blind_recall", "blind", "recall", 100), ("blind_CHAIRs", "blind", "CHAIRs", 100),
             ("blind_CIDEr-D", "blind CIDEr-D", None, 100),
             ("CLIP-S_margin", "CLIP-S margin", None, 1))
GROUNDING_COLUMNS = tuple(g[0] for g in GROUNDING)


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


def grounding_columns(result: dict) -> dict:
  """The grounding columns of an evaluation result ("" where it has no grounding block)."""
  block = result.get("grounding") or {}
  out = {}
  for name, entry, metric, scale in GROUNDING:
    v = block.get(entry) if block.get("computed") else None
    if metric is not None:
      v = v.get(metric) if isinstance(v, dict) else None
    out[name] = "" if v is None else round(scale * v, 2 if scale == 100 else 3)
  return out


def row_of(model: str, result: dict, side: dict, beam: int) -> dict:
  """One Table 2 row: sizes from the sidecar, metrics (x 100, CLIP-S as is), grounding."""
  cap = side["captioner"]
  row = dict(model=model, features=side["features"], dec_layers=cap["dec_layers"],
             enc_layers=cap["enc_layers"], d_model=cap["d_model"], heads=cap["num_heads"],
             step=result["step"], phase=side["phase"], images=result["images"], beam=beam,
             grounded=result.get("grounded") or 0)
  for name in COLUMNS:
    v = result["metrics"].get(name)
    row[name] = "" if v is None else round(v if name == "CLIP-S" else 100 * v, 2)
  row.update(grounding_columns(result))
  return row


def rows(root: str, beam: int) -> list[dict]:
  out = []
  for run in sorted(os.listdir(root)):
    path = os.path.join(root, run, f"eval-test-beam{beam}.json")
    if not os.path.exists(path):
      path = os.path.join(root, run, f"eval-test-beam{beam}-nococo.json")
    if not os.path.exists(path):
      continue
    with open(path) as f:
      result = json.load(f)
    out.append(row_of(run, result, read_sidecar(os.path.join(root, run)), beam))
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
  cols = COLUMNS + GROUNDING_COLUMNS
  print("| model | dec layers, d, heads | steps | " + " | ".join(cols) + " |")
  print("|---|---|---|" + "---|" * len(cols))
  for r in table:
    print(f"| {r['model']} | {r['dec_layers']}, {r['d_model']}, {r['heads']} | {r['step']} | "
          + " | ".join(str(r[c]) if r[c] != "" else "n/a" for c in cols) + " |")
  if a.csv:
    append_rows(a.csv, [dict(r, **stamp) for r in table])


def append_rows(path: str, new_rows: list[dict]) -> None:
  """Appends rows to a CSV; a file whose header lacks some of their columns (the grounding
  columns, for rows written before them) is rewritten with the union, old rows blank there."""
  fields = list(new_rows[0])
  old_rows, old_fields = [], []
  if os.path.exists(path):
    with open(path, newline="") as f:
      reader = csv.DictReader(f)
      old_fields = list(reader.fieldnames or [])
      old_rows = list(reader)
  if old_fields and all(k in old_fields for k in fields):
    with open(path, "a", newline="") as f:
      csv.DictWriter(f, old_fields, restval="").writerows(new_rows)
    return
  union = old_fields + [k for k in fields if k not in old_fields]
  # Stamp columns (device, commit, command, date) stay last.
  stamp = [k for k in ("device", "commit", "command", "date") if k in union]
  union = [k for k in union if k not in stamp] + stamp
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, union, restval="")
    w.writeheader()
    w.writerows(old_rows + new_rows)


if __name__ == "__main__":
  main()
