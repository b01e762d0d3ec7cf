"""`jaxplore evaluate mapper`: the geometric pipelines on one short episode.

One 6-step episode in two chunks of 3 (the chunk loop runs twice), projection and scan
matching (no checkpoint): most of the time is compiling the two pipelines.
"""
import csv

from jaxplore import cli

POSE_KEYS = ("final_m", "final_deg", "mean_m", "mean_deg")


def test_evaluate_mapper_geometric_rows(tmp_path, capsys):
  path = str(tmp_path / "mapper_eval.csv")
  assert cli.main(["evaluate", "mapper", "--checkpoint", "none", "--family", "small",
                   "--episodes", "1", "--steps", "6", "--chunk", "3", "--csv", path]) == 0
  assert "projection |" in capsys.readouterr().out
  with open(path, newline="") as f:
    reader = csv.DictReader(f)
    header, saved = reader.fieldnames, list(reader)
  columns = ["pipeline", "mapper", "iou", "acc_m2", "as_m2", "device", "commit", "command",
             *(f"{p}_{k}" for p in ("pose", "odometry") for k in POSE_KEYS)]
  assert set(columns) <= set(header), header
  assert [r["pipeline"] for r in saved] == ["projection", "scan-match/global"]
  for r in saved:
    assert 0.0 <= float(r["iou"]) <= 1.0, r
    assert int(r["steps"]) == 6 and int(r["episodes"]) == 1
  # The projection pipeline's pose IS raw odometry.
  proj = saved[0]
  for k in POSE_KEYS:
    assert float(proj[f"pose_{k}"]) == float(proj[f"odometry_{k}"]), k
  # Both rows see the same episode, hence the same odometry.
  assert all(saved[1][f"odometry_{k}"] == proj[f"odometry_{k}"] for k in POSE_KEYS)


def test_evaluate_mapper_refuses_too_many_episodes(capsys):
  assert cli.main(["evaluate", "mapper", "--checkpoint", "none", "--episodes", "100000"]) == 2
  assert "val has" in capsys.readouterr().err
