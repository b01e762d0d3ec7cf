"""Metric writers: JSON lines (`workdir/metrics.jsonl`) and TensorBoard events (`workdir/tb`).

    writer = MetricWriter(workdir, start_step=0)
    writer.write(step, {"train/loss": 0.7, "val/iou": 0.4})
    writer.close()

Host-side only (not jittable): values are converted with float() here, after the jitted
step returned them, never inside it. One JSON object per line, {"step": s, "time": unix
seconds, name: value, ...}, appended so a resumed run continues the same file
(`report.curves.read_jsonl` reads it).

Resume without repeats: a run killed after its last checkpoint has logged steps that the
resumed run will log again (with other values where the data differ). `start_step` (the
restored step) drops those rows: the file is rewritten without the rows of later steps
(atomically: a temporary file, then a rename), and the TensorBoard log gets the event that
`tensorboardX.SummaryWriter(purge_step=start_step + 1)` writes, a SessionLog START at that
step, on which TensorBoard hides the earlier events of steps >= it.

TensorBoard events are written synchronously (tensorboardX's `EventsWriter`, flushed each
`write`) rather than by SummaryWriter's background thread: a full disk then fails the
`write` call with one error, where the thread would die with a traceback and the next
writes would block on its full queue.
"""
from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Mapping

import numpy as np

from jaxplore.checkpoint import storage_error


def _scalar(v: Any) -> float | int | None:
  if v is None:   # a metric with no value yet (e.g. StepRate's steady rate after one call)
    return None
  a = np.asarray(v)
  if a.size != 1 or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
    return None   # arrays and text (e.g. an example caption) are not scalar metrics
  x = a.reshape(()).item()
  if isinstance(x, bool):
    return int(x)
  return x if isinstance(x, int) else float(x)


def drop_rows_after(path: str, step: int) -> int:
  """Rewrites the JSON-lines file `path` without its rows of steps > `step` (and without a
  torn last line); returns the number of rows dropped. Atomic: a reader sees the old file
  or the new one."""
  if not os.path.isfile(path):
    return 0
  with open(path, encoding="utf-8") as f:
    text = f.read()
  lines = text.split("\n")
  keep, dropped = [], 0
  for i, line in enumerate(lines):
    if not line.strip():
      continue
    try:
      row = json.loads(line)
      later = int(row["step"]) > step
    except (ValueError, KeyError, TypeError):
      later = True   # the torn row of a killed writer (or a damaged one)
    if later:
      dropped += 1
    else:
      keep.append(line)
  if dropped:
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
      f.write("".join(line + "\n" for line in keep))
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  return dropped


class _EventFile:
  """Scalars as TensorBoard events in one new file of `folder`, written synchronously."""

  def __init__(self, folder: str, purge_step: int | None):
    from tensorboardX.event_file_writer import EventsWriter
    from tensorboardX.proto.event_pb2 import Event, SessionLog
    from tensorboardX.summary import scalar

    os.makedirs(folder, exist_ok=True)
    self._event, self._scalar = Event, scalar
    # EventsWriter names files by the second: a suffix keeps a resume within the same
    # second from truncating the previous run's file.
    self._writer = EventsWriter(os.path.join(folder, "events"), f".{time.time_ns()}")
    if purge_step is not None:   # what SummaryWriter(purge_step=...) writes first
      self._writer.write_event(Event(step=purge_step, wall_time=time.time(),
                                     session_log=SessionLog(status=SessionLog.START)))
    self._writer.flush()

  def write(self, step: int, values: Mapping[str, float]) -> None:
    for k, x in values.items():
      self._writer.write_event(self._event(wall_time=time.time(), step=step,
                                           summary=self._scalar(k, x)))
    self._writer.flush()

  def close(self) -> None:
    self._writer.close()


class MetricWriter:
  """Writes scalar metrics to JSON lines and TensorBoard; `tensorboard=False` skips TB.

  Args:
    workdir: the run folder (metrics.jsonl and tb/ go there).
    tensorboard: also write TensorBoard events.
    start_step: the step a run starts or resumes from: rows and events of later steps (of a
      run stopped after its last checkpoint) are dropped (module docstring). None appends.

  Raises (every method): checkpoint.StorageError on a file-system failure, one line.
  """

  def __init__(self, workdir: str, tensorboard: bool = True, start_step: int | None = None):
    self.path = os.path.join(workdir, "metrics.jsonl")
    self._file = None
    self._tb = None
    try:
      os.makedirs(workdir, exist_ok=True)
      if start_step is not None:
        drop_rows_after(self.path, start_step)
      self._file = open(self.path, "a", encoding="utf-8")
    except OSError as err:
      raise storage_error(err, self.path) from None
    if tensorboard:
      folder = os.path.join(workdir, "tb")
      try:
        self._tb = _EventFile(folder, None if start_step is None else start_step + 1)
      except OSError as err:
        raise storage_error(err, folder) from None

  def write(self, step: int, metrics: Mapping[str, Any]) -> None:
    """Logs the scalar entries of `metrics` at `step` (non-scalars are skipped)."""
    row: dict[str, Any] = {"step": int(step), "time": round(time.time(), 3)}
    values = {}
    for k, v in metrics.items():
      x = _scalar(v)
      if x is None:
        continue
      values[k] = x
      # JSON has no NaN/Inf: write them as strings so the line stays valid JSON.
      row[k] = x if not isinstance(x, float) or math.isfinite(x) else str(x)
    try:
      self._file.write(json.dumps(row) + "\n")
      self._file.flush()
    except OSError as err:
      raise storage_error(err, self.path) from None
    if self._tb is not None:
      try:
        self._tb.write(int(step), values)
      except OSError as err:
        raise storage_error(err, os.path.join(os.path.dirname(self.path), "tb")) from None

  def close(self) -> None:
    """Closes both files; a failure here (e.g. the disk that failed a write) is ignored, so
    that it never hides the error that ended the run."""
    for f in (self._file, self._tb):
      if f is not None:
        try:
          f.close()
        except OSError:
          pass
    self._file = self._tb = None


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

  def __init__(self, clock=time.perf_counter, start: float | None = None):
    self._clock = clock     # seconds; a parameter so that tests can drive it
    # The wall rate counts from `start` (the first call's start, when the StepRate is made
    # after that call returns), else from now.
    self._t0 = clock() if start is None else start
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
