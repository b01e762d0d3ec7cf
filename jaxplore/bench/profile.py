"""A device-time breakdown of one benchmark point: what bounds it, measured, not inferred.

`capture(log_dir, run)` runs `run()` under the JAX profiler and keeps the Perfetto trace it
writes (`.../plugins/profile/<date>/perfetto_trace.json.gz`, a Chrome trace-event JSON).
`kernel_summary(trace)` reads that trace without TensorBoard or XProf:

- device processes are those whose name contains "/device:" (the host is "/host:CPU");
- kernel threads are the device threads named "Stream ..." (one line per CUDA stream); where
  a device has none, every thread of it counts and the summary says so;
- per kernel name: calls, total and mean microseconds, share of kernel time; per class:
  "matmul" (cuBLAS / CUTLASS GEMM and cuDNN convolution kernels, by name) or "other"
  (XLA fusions, copies, reductions);
- busy: the union of the kernel intervals over the traced window (first kernel start to last
  kernel end), so 1 - busy is the time the device waited on the host or on launches.

The CPU backend records no device kernels, so there the summary reports none (that is a
measurement of the trace, not an estimate); `threads` lists every thread either way, so a
trace whose layout differs from the above is visible rather than silently misread.
"""
from __future__ import annotations

import collections
import csv
import glob
import gzip
import json
import os
import re
from typing import Any, Callable

import jax

from jaxplore.bench import common

# Kernel names of dense matmuls and convolutions on NVIDIA GPUs (cuBLAS, cuBLASLt, CUTLASS,
# cuDNN, XLA's Triton GEMMs); "conv" but not XLA's "convert" fusions. The rest is "other".
_MATMUL = re.compile(r"gemm|xmma|cutlass|cublas|cudnn|wgmma|conv(?!ert)", re.IGNORECASE)


def capture(log_dir: str, run: Callable[[], Any]) -> str:
  """Runs `run()` (blocking on its result) under the profiler; returns the trace's path."""
  os.makedirs(log_dir, exist_ok=True)
  before = set(_traces(log_dir))
  with jax.profiler.trace(log_dir, create_perfetto_trace=True):
    jax.block_until_ready(run())
  new = sorted(set(_traces(log_dir)) - before)
  if not new:
    raise RuntimeError(f"the profiler wrote no perfetto_trace.json.gz under {log_dir}")
  return new[-1]


def point_profiler(profile_dir: str | None, calls: int, *, bench: str, mode: str,
                   batch: int, config: str):
  """None without a folder; else profile(run) for one benchmark point.

  profile(run) traces `calls` calls of run() under profile_dir/<mode>-b<batch>, prints the
  breakdown and appends it to profile_dir/kernels.csv, stamped with bench ('mapper' |
  'captioner'), mode, batch, config (e.g. 'width=0.5 bfloat16'), device and commit.
  """
  if not profile_dir:
    return None
  label = f"{mode}-b{batch}"

  def profile(run):
    def many():
      out = None
      for _ in range(calls):
        out = run()
      return out
    summary = kernel_summary(capture(os.path.join(profile_dir, label), many))
    print(report(summary, f"{label} ({calls} calls)"), flush=True)
    write_csv(summary, os.path.join(profile_dir, "kernels.csv"), bench=bench, mode=mode,
              batch=batch, config=config, traced_calls=calls,
              device=jax.devices()[0].device_kind, commit=common.commit())
  return profile


def _traces(log_dir: str) -> list[str]:
  return glob.glob(os.path.join(log_dir, "plugins", "profile", "*", "perfetto_trace.json.gz"))


def kernel_class(name: str) -> str:
  """'matmul' for GEMM / convolution kernels, else 'other'."""
  return "matmul" if _MATMUL.search(name) else "other"


def _union_us(intervals: list[tuple[float, float]]) -> float:
  """Total length of the union of [start, end) intervals."""
  total, end = 0.0, None
  for s, e in sorted(intervals):
    if end is None or s > end:
      total += e - s
      end = e
    elif e > end:
      total += e - end
      end = e
  return total


def kernel_summary(trace_path: str, top: int = 15) -> dict:
  """Device-time breakdown of a Perfetto trace (module docstring).

  Returns a dict: window_us, busy_us, busy_fraction (None without kernels), kernel_us,
  by_class {class: us}, kernels [{name, class, calls, total_us, mean_us, share}] (the `top`
  longest), threads [{process, thread, events, total_us, counted}], note.
  """
  with gzip.open(trace_path, "rt") as f:
    data = json.load(f)
  events = data["traceEvents"] if isinstance(data, dict) else data
  process, thread = {}, {}
  for e in events:
    if e.get("ph") == "M" and e.get("name") == "process_name":
      process[e["pid"]] = e.get("args", {}).get("name", "")
    elif e.get("ph") == "M" and e.get("name") == "thread_name":
      thread[(e["pid"], e.get("tid"))] = e.get("args", {}).get("name", "")
  spans = [e for e in events if e.get("ph") == "X" and "dur" in e]
  devices = {pid for pid, name in process.items() if "/device:" in name}
  streams = {k for k, name in thread.items() if k[0] in devices and name.startswith("Stream")}
  note = ""
  if devices and not streams:
    note = "no 'Stream' threads: every device thread counted as kernels"
  elif not devices:
    note = "no device process in the trace (the CPU backend records no device kernels)"

  def counted(key):
    return key in streams if streams else key[0] in devices

  per_thread = collections.defaultdict(lambda: [0, 0.0])
  per_kernel = collections.defaultdict(lambda: [0, 0.0])
  intervals = []
  for e in spans:
    key = (e["pid"], e.get("tid"))
    per_thread[key][0] += 1
    per_thread[key][1] += float(e["dur"])
    if counted(key):
      per_kernel[e["name"]][0] += 1
      per_kernel[e["name"]][1] += float(e["dur"])
      intervals.append((float(e["ts"]), float(e["ts"]) + float(e["dur"])))
  kernel_us = sum(t for _, t in per_kernel.values())
  by_class = collections.defaultdict(float)
  for name, (_, t) in per_kernel.items():
    by_class[kernel_class(name)] += t
  window = (max(e for _, e in intervals) - min(s for s, _ in intervals)) if intervals else 0.0
  busy = _union_us(intervals)
  kernels = sorted(per_kernel.items(), key=lambda kv: -kv[1][1])[:top]
  return dict(
      window_us=window, busy_us=busy, busy_fraction=busy / window if window else None,
      kernel_us=kernel_us, by_class=dict(by_class),
      kernels=[dict(name=n, **{"class": kernel_class(n)}, calls=c, total_us=t, mean_us=t / c,
                    share=t / kernel_us) for n, (c, t) in kernels],
      threads=[dict(process=process.get(p, str(p)), thread=thread.get((p, t), str(t)),
                    events=n, total_us=us, counted=counted((p, t)))
               for (p, t), (n, us) in sorted(per_thread.items(), key=lambda kv: -kv[1][1])],
      note=note)


def report(summary: dict, label: str) -> str:
  """A few printable lines of `kernel_summary`'s result."""
  s = summary
  lines = [f"profile {label}: " + (s["note"] or "")]
  if s["kernel_us"]:
    cls = ", ".join(f"{k} {v / s['kernel_us']:.0%}" for k, v in sorted(s["by_class"].items()))
    lines.append(f"  window {s['window_us'] / 1e3:.2f} ms, device busy {s['busy_fraction']:.0%}, "
                 f"kernel time {s['kernel_us'] / 1e3:.2f} ms ({cls})")
    for k in s["kernels"]:
      lines.append(f"  {k['share']:6.1%} {k['total_us'] / 1e3:9.3f} ms {k['calls']:6d}x "
                   f"{k['class']:>6}  {k['name'][:90]}")
  return "\n".join(lines)


def write_csv(summary: dict, path: str, **stamp) -> None:
  """Appends one row per listed kernel, `stamp`'s columns first (the same keys on every call
  to one file: point_profiler's)."""
  new = not os.path.exists(path)
  with open(path, "a", newline="") as f:
    w = csv.writer(f)
    if new:
      w.writerow(list(stamp) + ["kernel", "class", "kernel_calls", "total_us", "mean_us",
                                "share", "window_us", "busy_fraction"])
    for k in summary["kernels"]:
      w.writerow(list(stamp.values()) + [k["name"], k["class"], k["calls"],
                                         round(k["total_us"], 3), round(k["mean_us"], 3),
                                         round(k["share"], 5), round(summary["window_us"], 3),
                                         summary["busy_fraction"]])
