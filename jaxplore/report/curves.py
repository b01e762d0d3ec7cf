"""Learning curves: the metrics.jsonl of one or more training runs as one PNG (host, Agg).

    jaxplore plot curves runs/captioner-a runs/captioner-b --out curves.png
    jaxplore plot curves runs/mapper --keys train/loss,val/mapper_iou

Every trainer (mapper, CLIP, captioner) also writes `<workdir>/curves.png` when it stops,
so a run leaves a picture of itself. One panel per metric, x = training step, one line per
run. By default the panels are every logged metric except timings (`*_s`, `*_per_s`).
"""
from __future__ import annotations

import json
import math
import os
import sys
from typing import Mapping, Sequence

_TIMING_SUFFIXES = ("_s", "_per_s", "_seconds")


def read_jsonl(path: str) -> list[dict]:
  """All rows of a metrics.jsonl file (`train.logging.MetricWriter` writes them).

  A last line without its newline is a row a killed run was writing: it is left out.
  """
  with open(path, encoding="utf-8") as f:
    lines = f.read().split("\n")
  # split() leaves "" after a final newline, or the torn row of a killed writer.
  return [json.loads(line) for line in lines[:-1] if line.strip()]


def latest_values(workdir: str) -> dict:
  """The latest value of every key in workdir/metrics.jsonl ({} if there is none): what a
  shipped model's MANIFEST.json records of its run."""
  path = os.path.join(workdir, "metrics.jsonl")
  out: dict = {}
  if os.path.isfile(path):
    for row in read_jsonl(path):
      out.update(row)
  return out


def metrics_path(run: str) -> str:
  """The metrics.jsonl of `run`: a training --workdir or the file itself."""
  path = os.path.join(run, "metrics.jsonl") if os.path.isdir(run) else run
  if not os.path.isfile(path):
    raise ValueError(f"no metrics.jsonl at {run!r}: pass a training --workdir (the folder "
                     "with metrics.jsonl in it) or the metrics.jsonl file itself")
  return path


def load_runs(runs: Sequence[str]) -> dict[str, list[dict]]:
  """{run name: its rows}; the name is the workdir's base name (made unique if repeated)."""
  out: dict[str, list[dict]] = {}
  for run in runs:
    path = metrics_path(run)
    name = os.path.basename(os.path.dirname(os.path.abspath(path))) or path
    base, i = name, 2
    while name in out:
      name, i = f"{base} ({i})", i + 1
    out[name] = read_jsonl(path)
  return out


def metric_keys(runs: Mapping[str, list[dict]], timings: bool = False) -> list[str]:
  """The numeric metric names of `runs`, in first-logged order (timings left out by default)."""
  keys: dict[str, None] = {}
  for rows in runs.values():
    for row in rows:
      for k, v in row.items():
        if k in ("step", "time") or isinstance(v, bool) or not isinstance(v, (int, float)):
          continue
        if not timings and k.endswith(_TIMING_SUFFIXES):
          continue
        keys.setdefault(k, None)
  return list(keys)


def plot_curves(runs: Mapping[str, list[dict]], out: str, keys: Sequence[str] | None = None,
                title: str | None = None) -> str:
  """Draws one panel per metric in `keys` (default: metric_keys) and saves `out` (PNG).

  Args:
    runs: {run name: metrics.jsonl rows}, e.g. from load_runs.
    out: the .png path to write (its folder is created).
    keys: metric names; each must be logged by at least one run.
  Returns: `out`.
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  available = metric_keys(runs, timings=True)
  keys = list(keys) if keys else metric_keys(runs)
  missing = [k for k in keys if k not in available]
  if missing:
    raise ValueError(f"no run logged {', '.join(missing)}; the logged metrics are: "
                     f"{', '.join(available) or 'none'}")
  if not keys:
    raise ValueError("the runs have no metrics logged yet (metrics.jsonl has no rows)")
  cols = min(len(keys), 4)
  rows_n = math.ceil(len(keys) / cols)
  fig, axes = plt.subplots(rows_n, cols, figsize=(3.6 * cols, 2.7 * rows_n + 0.65),
                           squeeze=False)
  # One colour per run in every panel, and one step axis for all panels, so that a point
  # logged once (e.g. a final validation) sits where it belongs in the run.
  color = {name: f"C{i % 10}" for i, name in enumerate(runs)}
  last_step = max((r["step"] for rows in runs.values() for r in rows), default=1)
  for ax, key in zip(axes.flat, keys):
    for name, rows in runs.items():
      pts = [(r["step"], r[key]) for r in rows
             if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)]
      if pts:
        xs, ys = zip(*pts)
        # Few points (e.g. validation every N steps) read better with markers.
        ax.plot(xs, ys, marker="o" if len(pts) <= 20 else None, ms=3, lw=1.2,
                color=color[name])
    ax.set_title(key, fontsize=9)
    ax.set_xlabel("step", fontsize=8)
    ax.set_xlim(0, last_step * 1.03)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
  for ax in list(axes.flat)[len(keys):]:
    ax.axis("off")
  handles = [plt.Line2D([], [], color=c, marker="o", ms=3, lw=1.2) for c in color.values()]
  # The title on the top line and the legend on its own line under it: side by side, a long
  # title ran into the legend.
  h = fig.get_figheight()
  fig.suptitle(title or "", fontsize=10, x=0.01, y=1 - 0.05 / h, ha="left", va="top")
  fig.legend(handles, list(color), loc="upper right", bbox_to_anchor=(1, 1 - 0.3 / h),
             fontsize=8, ncol=min(len(runs), 4), frameon=False)
  fig.tight_layout(rect=(0, 0, 1, 1 - 0.6 / h))
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  fig.savefig(out, dpi=100)
  plt.close(fig)
  return out


def write_run_curves(workdir: str) -> str | None:
  """`<workdir>/curves.png` from the run's own metrics.jsonl; None if nothing is logged yet.

  Called by the trainers when they stop (also on a non-finite-loss stop). A failure to draw
  is reported on stderr and never hides the training result or error.
  """
  try:
    runs = load_runs([workdir])
    if not metric_keys(runs):
      return None
    return plot_curves(runs, os.path.join(workdir, "curves.png"),
                       title=os.path.basename(os.path.abspath(workdir)))
  except Exception as err:  # noqa: BLE001 - a picture must not lose a training run
    print(f"jaxplore: could not draw {workdir}/curves.png: {err}", file=sys.stderr)
    return None
