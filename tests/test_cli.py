"""End to end: `jaxplore explore` and `jaxplore scene` write what they promise."""
import json
import os

from jaxplore import cli


def test_explore_writes_report(tmp_path):
  out = tmp_path / "run"
  assert cli.main(["explore", "--steps", "20", "--frame-every", "10", "--out", str(out)]) == 0
  summary = json.loads((out / "episode.json").read_text())
  for key in ("steps", "collisions", "area_seen_m2", "area_seen_percent", "path_length_m"):
    assert key in summary
  assert summary["steps"] == 20 and summary["area_seen_m2"] > 1.0
  assert 0 < summary["area_seen_percent"] <= 100
  for name in ("report.html", "floorplan.png", "area.png", "frame_000.png"):
    assert os.path.getsize(out / name) > 0
  assert "floorplan.png" in (out / "report.html").read_text()


def test_scene_command(tmp_path):
  assert cli.main(["scene", "--split", "val", "--index", "1", "--views", "2",
                   "--out", str(tmp_path)]) == 0
  assert {"floorplan.png", "view_0.png", "view_1.png"} <= set(os.listdir(tmp_path))


def test_bad_input_is_a_clear_error(capsys):
  assert cli.main(["explore", "--steps", "0"]) == 2
  assert "--steps=0 must be >= 1" in capsys.readouterr().err
  assert cli.main(["scene", "--index", "100000", "--out", "/tmp/x"]) == 2
  assert "valid indices" in capsys.readouterr().err
