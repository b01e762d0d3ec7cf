"""`jaxplore plot curves`: metrics.jsonl of runs -> one PNG, a panel per metric, a line per run."""
import json
import os

import numpy as np
from PIL import Image

from jaxplore import cli
from jaxplore.report import curves


def _run(folder, rows):
  os.makedirs(folder, exist_ok=True)
  with open(os.path.join(folder, "metrics.jsonl"), "w") as f:
    for r in rows:
      f.write(json.dumps(r) + "\n")
  return str(folder)


def _rows(scale):
  rows = [{"step": s, "time": 0.0, "train/loss": scale / s, "train/steps_per_s": 10.0,
           "train/first_call_s": 3.0} for s in range(10, 101, 10)]
  return rows + [{"step": 100, "time": 0.0, "val/iou": 0.5 * scale}]


def _has_color(img, hex_color, tol=40):
  rgb = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)])
  return bool(np.any(np.all(np.abs(img[..., :3].astype(int) - rgb) < tol, axis=-1)))


def test_two_runs_one_png_with_a_line_each(tmp_path, capsys):
  a = _run(tmp_path / "a" / "run", _rows(1.0))
  b = _run(tmp_path / "b" / "run", _rows(2.0))   # same base name: shown as "run (2)"
  runs = curves.load_runs([a, os.path.join(b, "metrics.jsonl")])
  assert list(runs) == ["run", "run (2)"]
  # Timings are left out by default; they can be asked for.
  assert curves.metric_keys(runs) == ["train/loss", "val/iou"]
  assert "train/steps_per_s" in curves.metric_keys(runs, timings=True)
  out = str(tmp_path / "c.png")
  assert cli.main(["plot", "curves", a, b, "--out", out]) == 0
  assert capsys.readouterr().out.strip() == out
  img = np.asarray(Image.open(out).convert("RGB"))
  assert img.shape == (335, 720, 3)   # 2 panels side by side at 100 dpi, title and legend rows
  # Both runs are drawn, each in its own colour (matplotlib's C0 and C1).
  assert _has_color(img, "#1f77b4") and _has_color(img, "#ff7f0e")
  out_keys = str(tmp_path / "k.png")
  assert cli.main(["plot", "curves", a, "--keys", "train/steps_per_s", "--out", out_keys]) == 0
  assert np.asarray(Image.open(out_keys)).shape[1] == 360   # one panel


def test_bad_input_is_a_clear_error(tmp_path, capsys):
  assert cli.main(["plot", "curves", str(tmp_path / "nope")]) == 2
  assert "no metrics.jsonl" in capsys.readouterr().err
  a = _run(tmp_path / "a", _rows(1.0))
  assert cli.main(["plot", "curves", a, "--keys", "val/cider"]) == 2
  err = capsys.readouterr().err
  assert "no run logged val/cider" in err and "train/loss" in err
  assert curves.write_run_curves(_run(tmp_path / "empty", [])) is None
