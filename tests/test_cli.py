"""End to end: `jaxplore explore` and `jaxplore scene` write what they promise."""
import json
import os

from jaxplore import cli


def test_explore_writes_report(tmp_path, capsys):
  """The main job on the shipped weights: report, metrics, and the speaker's captions."""
  out = tmp_path / "run"
  assert cli.main(["explore", "--steps", "50", "--frame-every", "25", "--out", str(out)]) == 0
  printed = capsys.readouterr()
  summary = json.loads((out / "episode.json").read_text())
  # weights/captioner/ ships with the repo, so the default speaker (--speaker auto: the
  # verified speaker with the small preset) drafts captions of the views it proposes and
  # speaks those that pass its check; each spoken caption is printed and shown in the report.
  from jaxplore import speaker
  steps = [c["step"] for c in summary["captions"]]
  assert summary["speaker"] == speaker.parse_speaker("verified", "small").spec
  assert steps == sorted(steps) and steps and len(set(steps)) == len(steps)
  assert all(1 <= s <= 50 for s in steps) and summary["captions_spoken"] == len(steps)
  assert len(steps) <= summary["drafts_captioned"] <= 50
  said: set[str] = set()
  preset = speaker.PRESETS["small"]
  # Each spoken caption names a landmark not yet said (at min_clip_s), or fits its view very
  # well (a repeat at repeat_clip_s).
  for c in summary["captions"]:
    new = bool(set(c["nouns"]) - said) and c["clip_s"] >= preset["min_clip_s"]
    assert new or c["clip_s"] >= preset["repeat_clip_s"], c
    said |= set(c["nouns"])
  assert not summary["landmarks_named_not_present"] or speaker.PRESETS["small"][
      "max_ungrounded"] > 0
  html = (out / "report.html").read_text()
  for c in summary["captions"]:
    assert c["caption"].strip() and c["caption"] in html
    assert f"step {c['step']}: {c['caption']}" in printed.out + printed.err
  for key in ("steps", "collisions", "area_seen_m2", "area_seen_percent", "path_length_m",
              "Loq_percent", "Cov", "Div", "CLIP-S", "ED-S"):
    assert key in summary
  assert summary["steps"] == 50 and summary["area_seen_m2"] > 1.0
  assert 0 < summary["area_seen_percent"] <= 100
  # The default agent is the shipped navigator (weights/navigator), its goals on the report.
  assert summary["agent"].endswith("weights/navigator (coverage)") and summary["global_goals"] == 2
  assert os.path.getsize(out / "goals.png") > 0 and "goals.png" in html
  # explore's numbers, pinned (CPU, 2 cores, measured at 547c85b with the shipped navigator;
  # the map's at ca1ca8f with the anticipation mapper): a change of code that moves them
  # changes results and must say so (update these with the measured reason in
  # benchmarks/README.md). The tolerances allow another CPU's float rounding, not a
  # different trajectory.
  pinned = dict(area_seen_m2=(28.33, 0.3), map_iou=(0.1162, 0.005), map_acc_m2=(25.067, 0.3),
                map_as_m2=(18.705, 0.2), pose_final_m=(0.0625, 0.005),
                map_outside_free_m2=(0.0, 0.1), path_length_m=(4.546, 0.05))
  for key, (value, tol) in pinned.items():
    assert abs(summary[key] - value) <= tol, (key, summary[key], value)
  # the captions the shipped captioner, decoded grounded at its manifest's threshold, and
  # the verified speaker's small preset speak here (3 with plain decoding, before 080a6a0:
  # benchmarks/README.md, "Grounded decoding")
  assert summary["caption_grounded"] == 0.85
  assert summary["collisions"] == 1 and summary["captions_spoken"] == 2
  b = summary["map_state_bytes"]    # every per-env map, counted from the arrays
  # uint8 maps of 961² cells x 2 channels; 3 bit maps of 961 rows of ceil(961 / 8) bytes.
  assert b["global_map"] == b["pose_map"] == b["oracle_map"] == 961 * 961 * 2
  assert b["navigator_maps"] == 3 * 961 * 121
  assert b["total"] == sum(v for k, v in b.items() if k != "total")
  for name in ("report.html", "floorplan.png", "area.png", "frame_000.png", "episode.mp4",
               "captions_map.png"):
    assert os.path.getsize(out / name) > 0
  assert "floorplan.png" in html and "episode.mp4" in html


def test_scene_command(tmp_path):
  assert cli.main(["scene", "--split", "val", "--index", "1", "--views", "2",
                   "--out", str(tmp_path)]) == 0
  assert {"floorplan.png", "view_0.png", "view_1.png"} <= set(os.listdir(tmp_path))


def test_missing_captioner_is_a_clear_error(tmp_path, capsys):
  assert cli.main(["explore", "--steps", "5", "--captioner-checkpoint", str(tmp_path / "nope"),
                   "--out", str(tmp_path / "x")]) == 2
  assert "no checkpoints/ folder" in capsys.readouterr().err


def test_bad_input_is_a_clear_error(capsys):
  assert cli.main(["explore", "--steps", "0"]) == 2
  assert "--steps=0 must be >= 1" in capsys.readouterr().err
  assert cli.main(["explore", "--config.caption_grounded=1.5"]) == 2
  assert "caption_grounded=1.5: a threshold below 1" in capsys.readouterr().err
  assert cli.main(["scene", "--index", "100000", "--out", "/tmp/x"]) == 2
  assert "valid indices" in capsys.readouterr().err


def test_explore_frontier_agent_reports_goals(tmp_path, capsys):
  """--agent frontier: the Table 1 baseline drives; its goals are on the report's map."""
  out = tmp_path / "frontier"
  # The geometric mapper with raw odometry: the goals, not the map's quality, are checked
  # here (the shipped mapper is compiled and pinned in test_explore_writes_report).
  assert cli.main(["explore", "--agent", "frontier", "--steps", "30", "--frame-every", "30",
                   "--captioner-checkpoint", "none", "--mapper-checkpoint", "none",
                   "--config.video=False", "--out", str(out)]) == 0
  summary = json.loads((out / "episode.json").read_text())
  assert summary["agent"] == "frontier goals + planner" and summary["steps"] == 30
  assert summary["area_seen_m2"] > 1.0 and 0 < summary["map_iou"] <= 1
  goals = json.loads((out / "goals.json").read_text())
  assert goals["goal_every"] == 25
  # 30 steps = two windows (decisions at steps 0 and 25); one goal run if kept, else two.
  runs = goals["goals"]
  assert summary["global_goals"] == len(runs) and 1 <= len(runs) <= 2
  assert runs[0]["step"] == 0 and [g["number"] for g in runs] == list(range(1, len(runs) + 1))
  assert sum(g["windows"] for g in runs) == 2
  for g in runs:     # map-frame metres of the goal cell (c = 480, 0.05 m cells)
    assert g["xy_m"] == [round((g["cell"][1] - 480) * 0.05, 3),
                         round((g["cell"][0] - 480) * 0.05, 3)]
  html = (out / "report.html").read_text()
  assert os.path.getsize(out / "goals.png") > 0 and 'src="goals.png"' in html
  assert "frontier goals + planner" in html


def test_bad_agent_is_a_clear_error(tmp_path, capsys):
  assert cli.main(["explore", "--agent", str(tmp_path / "nope"), "--steps", "5"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "--agent=" in err[0]
  for choice in ("auto", "frontier", "random", "scripted", "navigator folder"):
    assert choice in err[0]
