"""What every benchmark shares: the commit stamp, the CSV/JSON output of result rows, and
XLA's FLOP count with the peak table that turns it into MFU."""
from __future__ import annotations

import csv
import dataclasses
import datetime
import json
import os
import subprocess
from typing import Any, Callable, Sequence

# Peak dense bf16 FLOP/s per device kind (vendor datasheets, without sparsity). Matched by
# substring of `device.device_kind`, first hit wins (so PCIe before the SXM default).
PEAK_BF16 = (
    ("H100 PCIe", 756e12),
    ("H100", 989e12),     # SXM
    ("H200", 989e12),
    ("A100", 312e12),
)


def commit() -> str:
  """$JAXPLORE_COMMIT if set, else the short git hash of HEAD, else 'unknown'.

  The variable wins because device runs execute a `git archive` snapshot inside a checkout
  whose own HEAD may be stale (weights/mapper/MANIFEST.json's commit_note).
  """
  if os.environ.get("JAXPLORE_COMMIT"):
    return os.environ["JAXPLORE_COMMIT"]
  try:
    return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True,
                                   stderr=subprocess.DEVNULL).strip()
  except Exception:
    return "unknown"


def comma_list(text: str) -> list[str]:
  """'env,eval,' -> ['env', 'eval']: the non-empty names of a comma-separated flag, in order."""
  return [m for m in str(text).split(",") if m]


def batch_sizes(text: str, flag: str = "--batch", example: str = "1,64,1024") -> list[int]:
  """'1,64,1024' -> [1, 64, 1024]: a comma-separated list of positive integers.

  Raises:
    ValueError: empty, not integers, or not all >= 1 (the message names `flag`).
  """
  try:
    sizes = [int(b) for b in str(text).split(",") if b.strip()]
  except ValueError:
    sizes = []
  if not sizes or min(sizes) < 1:
    raise ValueError(f"{flag}={text!r} must list positive batch sizes, e.g. {example}")
  return sizes


def command(name: str, opts: Any, flags: Sequence[str], *, dashes: bool = True,
            omit: Callable[[str, Any], bool] | None = None) -> str:
  """'jaxplore bench NAME --flag=value ...' of a bench's Options fields, in `flags` order.

  Args:
    name: the bench ('env', 'mapper', ...).
    opts: the bench's frozen Options dataclass.
    flags: the field names to record, in the order they are written.
    dashes: write field some_flag as --some-flag (False: --some_flag, as env's CSV rows do).
    omit: omit(field, value) -> True leaves that flag out (e.g. an unset override).
  """
  values = dataclasses.asdict(opts)
  return f"jaxplore bench {name} " + " ".join(
      f"--{k.replace('_', '-') if dashes else k}={values[k]}" for k in flags
      if omit is None or not omit(k, values[k]))


def fmt(x, spec: str) -> str:
  """format(x, spec), or 'null' where the number could not be measured (never invented)."""
  return "null" if x is None else format(x, spec)


def sweep(modes, batches, measure: Callable[[str, int], dict],
          line: Callable[[dict], str], header: str) -> list[dict]:
  """Measures every (mode, batch) point; prints `header`, then `line(row)` per point.

  A point that raises (e.g. out of device memory at a large batch) is reported and skipped,
  so the rest of the sweep still runs; its row is absent, never estimated. Prints the rows'
  MFU note (the FLOP-count method) once at the end.
  """
  print(header, flush=True)
  rows = []
  for mode in modes:
    for b in batches:
      try:
        row = measure(mode, b)
      except Exception as err:  # report, go on
        print(f"{mode} batch {b}: failed: {type(err).__name__}: {str(err)[:300]}", flush=True)
        continue
      rows.append(row)
      print(line(row), flush=True)
  if rows and rows[0].get("mfu_note"):
    print(f"note: {rows[0]['mfu_note']}")
  return rows


def append_csv(path: str, rows: list[dict]) -> None:
  """Appends rows to a CSV whose columns are the union of every row's keys (first-seen order).

  Rows of one bench may differ in keys (a stage delta only where there is a previous stage);
  missing values are written empty. A file whose header lacks some of the new keys is
  rewritten once with the wider header, its old rows kept as they were.
  """
  fields = list(dict.fromkeys(k for r in rows for k in r))
  old_rows: list[dict] = []
  rewrite = not os.path.exists(path)
  if not rewrite:
    with open(path, newline="") as f:
      reader = csv.DictReader(f)
      header = list(reader.fieldnames or [])
      if set(fields) <= set(header):
        fields = header
      else:
        old_rows, rewrite = list(reader), True
        fields = header + [k for k in fields if k not in header]
  with open(path, "w" if rewrite else "a", newline="") as f:
    w = csv.DictWriter(f, fieldnames=fields, restval="")
    if rewrite:
      w.writeheader()
    w.writerows(old_rows + rows)


def finish(rows: list[dict], command: str, csv_path: str | None, print_json: bool) -> list[dict]:
  """Stamps rows with date, commit and command; appends them to csv_path; prints JSON."""
  stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
  sha = commit()
  for r in rows:
    r.update(date=stamp, commit=sha, command=command)
  if csv_path and rows:
    append_csv(csv_path, rows)
  if print_json:
    print(json.dumps(rows, indent=1))
  return rows


def peak_flops(device_kind: str) -> float | None:
  """Peak dense bf16 FLOP/s of a device kind, or None if unknown (CPU)."""
  for name, peak in PEAK_BF16:
    if name.lower() in device_kind.lower():
      return peak
  return None


def xla_flops(lowered) -> float | None:
  """XLA's FLOP count of a lowered program, `jax.jit(f).lower(...)` (None if none is given).

  Counted on the lowered, not the compiled, module: the GPU backend turns convolutions and
  matmuls into cuDNN / cuBLAS custom calls that its cost analysis does not count (an H100
  row of the paper-size mapper read 0.1 GFLOP/frame compiled, 10.1 lowered; CPU agrees with
  the lowered count within 0.1 %). The lowered count is the same on every backend. Where the
  backend has no lowered cost analysis (CUDA through the PJRT plugin, jax 0.11 on an H100:
  `Lowered.cost_analysis()` is None), the lowered HLO is counted by the CPU client's HLO
  cost analysis, the same count CPU gives.
  """
  try:
    cost = lowered.cost_analysis()
  except Exception:  # some backends do not implement it: try the CPU count below
    cost = None
  if isinstance(cost, (list, tuple)):
    cost = cost[0] if cost else None
  if not cost or cost.get("flops") is None:
    cost = _cpu_hlo_cost(lowered)
  f = (cost or {}).get("flops")
  return float(f) if f is not None and f >= 0 else None


def _cpu_hlo_cost(lowered) -> dict | None:
  """The CPU client's HLO cost analysis of a lowered module (None where it can't be had:
  no CPU backend, e.g. JAX_PLATFORMS=cuda; then MFU is reported null, never guessed)."""
  try:
    import jax
    from jax._src.lib import _jax  # the analysis Lowered.cost_analysis itself calls
    cpu_client = jax.local_devices(backend="cpu")[0].client
    return _jax.hlo_module_cost_analysis(
        cpu_client, lowered.compiler_ir("hlo").as_hlo_module())
  except Exception:
    return None


def mfu(achieved_flops_per_s: float | None, device_kind: str, dtype: str):
  """(peak FLOP/s, MFU, note): MFU = achieved / bf16 dense peak, None where unknown.

  The note says why MFU is null (a device without a known peak, CPU included; no FLOP
  count), or that float32 compute is measured against the bf16 peak.
  """
  peak = peak_flops(device_kind)
  value = (achieved_flops_per_s / peak
           if achieved_flops_per_s is not None and peak is not None else None)
  note = ""
  if peak is None:
    note = f"no peak FLOP/s known for device kind {device_kind!r} (CPU): MFU not reported"
  elif achieved_flops_per_s is None:
    note = "XLA gave no FLOP count: MFU not reported"
  elif dtype != "bfloat16":
    note = f"{dtype} compute against the bf16 dense peak"
  return peak, value, note
