"""Metric writers: JSON lines (`workdir/metrics.jsonl`) and TensorBoard events (`workdir/tb`).

    writer = MetricWriter(workdir)
    writer.write(step, {"train/loss": 0.7, "val/iou": 0.4})
    writer.close()

Host-side only (not jittable): values are converted with float() here, after the jitted
step returned them, never inside it. One JSON object per line, {"step": s, "time": unix
seconds, name: value, ...}, appended so a resumed run continues the same file.
"""
from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Mapping

import numpy as np


def _scalar(v: Any) -> float | int | None:
  if v is None:   # a metric with no value yet (e.g. StepRate's steady rate after one call)
    return None
  a = np.asarray(v)
  if a.size != 1:
    return None
  x = a.reshape(()).item()
  if isinstance(x, bool):
    return int(x)
  return x if isinstance(x, int) else float(x)


class MetricWriter:
  """Writes scalar metrics to JSON lines and TensorBoard; `tensorboard=False` skips TB."""

  def __init__(self, workdir: str, tensorboard: bool = True):
    os.makedirs(workdir, exist_ok=True)
    self.path = os.path.join(workdir, "metrics.jsonl")
    self._file = open(self.path, "a", encoding="utf-8")
    self._tb = None
    if tensorboard:
      from tensorboardX import SummaryWriter
      self._tb = SummaryWriter(os.path.join(workdir, "tb"))

  def write(self, step: int, metrics: Mapping[str, Any]) -> None:
    """Logs the scalar entries of `metrics` at `step` (non-scalars are skipped)."""
    row: dict[str, Any] = {"step": int(step), "time": round(time.time(), 3)}
    for k, v in metrics.items():
      x = _scalar(v)
      if x is None:
        continue
      # JSON has no NaN/Inf: write them as strings so the line stays valid JSON.
      row[k] = x if not isinstance(x, float) or math.isfinite(x) else str(x)
      if self._tb is not None:
        self._tb.add_scalar(k, x, int(step))
    self._file.write(json.dumps(row) + "\n")
    self._file.flush()

  def close(self) -> None:
    self._file.close()
    if self._tb is not None:
      self._tb.close()


class StepRate:
  """Training speed with compilation kept apart from it.

      rate = StepRate()
      t = time.perf_counter(); state, m = update(...); m = jax.device_get(m)
      rate.add(steps=len(m["loss"]), seconds=time.perf_counter() - t)
      writer.write(step, {**metrics, **rate.metrics()})

  The first call of a run's jitted update includes XLA's compilation (seconds to minutes),
  so its time is reported alone as `train/first_call_s` and its steps are left out of
  `train/steps_per_s`, the steady rate over the later calls (null until there is one).
  `train/wall_steps_per_s` is the rate over the run's wall clock since the StepRate was
  made: compilation, validation and checkpoints included. `seconds` must end after the
  results are on the host (e.g. `jax.device_get`), or asynchronous dispatch hides the work.
  """

  def __init__(self, clock=time.perf_counter):
    self._clock = clock     # seconds; a parameter so that tests can drive it
    self._t0 = clock()
    self.first_call_s: float | None = None
    self.steps = 0          # steps of the calls after the first
    self.seconds = 0.0      # their time, s
    self.total_steps = 0    # every call's steps

  def add(self, steps: int, seconds: float) -> None:
    self.total_steps += steps
    if self.first_call_s is None:
      self.first_call_s = seconds
    else:
      self.steps += steps
      self.seconds += seconds

  def metrics(self, prefix: str = "train/") -> dict[str, float | None]:
    wall = max(self._clock() - self._t0, 1e-9)
    return {prefix + "steps_per_s": self.steps / self.seconds if self.steps else None,
            prefix + "first_call_s": self.first_call_s,
            prefix + "wall_steps_per_s": self.total_steps / wall}


def read_jsonl(path: str) -> list[dict]:
  """All rows of a metrics.jsonl file."""
  with open(path, encoding="utf-8") as f:
    return [json.loads(line) for line in f if line.strip()]
