"""What every benchmark shares: the commit stamp and the CSV/JSON output of result rows."""
from __future__ import annotations

import csv
import datetime
import json
import os
import subprocess


def commit() -> str:
  """Short git hash of HEAD, or $JAXPLORE_COMMIT where the tree has no .git (device runs)."""
  try:
    return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True,
                                   stderr=subprocess.DEVNULL).strip()
  except Exception:
    return os.environ.get("JAXPLORE_COMMIT", "unknown")


def finish(rows: list[dict], command: str, csv_path: str | None, print_json: bool) -> list[dict]:
  """Stamps rows with date, commit and command; appends them to csv_path; prints JSON."""
  stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
  sha = commit()
  for r in rows:
    r.update(date=stamp, commit=sha, command=command)
  if csv_path and rows:
    new = not os.path.exists(csv_path)
    with open(csv_path, "a", newline="") as f:
      w = csv.DictWriter(f, fieldnames=list(rows[0]))
      if new:
        w.writeheader()
      w.writerows(rows)
  if print_json:
    print(json.dumps(rows, indent=1))
  return rows
