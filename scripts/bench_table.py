"""Prints benchmarks/results/<name>.csv as a markdown table (for benchmarks/README.md).

  python scripts/bench_table.py benchmarks/results/env.csv
  python scripts/bench_table.py benchmarks/results/captioner.csv

The columns follow the bench that wrote the CSV (env or captioner).
"""
import csv
import sys

COLUMNS = {
    "env": ["device", "impl", "mode", "batch", "env_steps_per_s", "compile_s",
            "bytes_per_env", "commit"],
    "captioner": ["device", "mode", "size", "dtype", "batch", "beam", "captions_per_s",
                  "tokens_per_s", "step_ms", "compile_s", "flops_per_step", "mfu", "commit"],
}


def _cell(c: str, v: str) -> str:
  if v in ("", None):
    return "-"
  if c in ("env_steps_per_s", "tokens_per_s"):
    return f"{float(v):,.0f}"
  if c == "captions_per_s":
    return f"{float(v):,.1f}"
  if c in ("compile_s", "step_ms"):
    return f"{float(v):.1f}"
  if c == "bytes_per_env":
    return f"{int(v) / 1e6:.2f} MB" if int(v) else "-"
  if c == "flops_per_step":
    return f"{float(v) / 1e9:.1f} G"
  if c == "mfu":
    return f"{100 * float(v):.1f}%"
  return v


def main(path: str) -> None:
  with open(path) as f:
    rows = list(csv.DictReader(f))
  cols = COLUMNS["captioner" if rows and "captions_per_s" in rows[0] else "env"]
  print("| " + " | ".join(cols) + " |")
  print("|" + "---|" * len(cols))
  for r in rows:
    print("| " + " | ".join(_cell(c, r.get(c, "")) for c in cols) + " |")


if __name__ == "__main__":
  main(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/env.csv")
