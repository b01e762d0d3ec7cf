"""Prints benchmarks/results/<name>.csv as a markdown table (for benchmarks/README.md).

  python scripts/bench_table.py benchmarks/results/env.csv
"""
import csv
import sys


def main(path: str) -> None:
  with open(path) as f:
    rows = list(csv.DictReader(f))
  cols = ["device", "impl", "mode", "batch", "env_steps_per_s", "compile_s", "bytes_per_env",
          "commit"]
  print("| " + " | ".join(cols) + " |")
  print("|" + "---|" * len(cols))
  for r in rows:
    cells = []
    for c in cols:
      v = r.get(c, "")
      if c == "env_steps_per_s":
        v = f"{float(v):,.0f}"
      elif c == "compile_s":
        v = f"{float(v):.1f}"
      elif c == "bytes_per_env":
        v = f"{int(v) / 1e6:.2f} MB" if int(v) else "-"
      cells.append(v)
    print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
  main(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/env.csv")
