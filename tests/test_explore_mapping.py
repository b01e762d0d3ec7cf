"""`jaxplore explore` maps inside its rollout; `jaxplore bench mapper` runs on CPU."""
import glob
import json
import math
import os

import pytest

from jaxplore.explore import ExploreConfig, explore

NEW_KEYS = ("map_iou", "map_iou_free", "map_iou_occupied", "map_acc_m2", "map_as_m2",
            "map_as_percent", "pose_final_m", "pose_mean_m", "pose_final_deg", "pose_mean_deg",
            "odometry_final_m", "odometry_mean_m", "odometry_final_deg", "odometry_mean_deg")


def test_explore_reports_map_and_pose_metrics(tmp_path):
  out = str(tmp_path / "ep")
  # The scripted agent: any chunk (a navigator's chunk is whole 25-step goal windows).
  summary = explore(ExploreConfig(steps=20, chunk=10, frame_every=10, out=out,
                                mapper_checkpoint="none", agent="scripted"))
  with open(os.path.join(out, "episode.json")) as f:
    ep = json.load(f)
  for k in NEW_KEYS:
    assert k in ep and math.isfinite(ep[k]), k
  assert 0.0 < ep["map_iou"] <= 1.0 and 0.0 <= ep["map_iou_occupied"] <= 1.0
  assert 0.0 < ep["map_acc_m2"] <= ep["apartment_area_m2"]
  assert 1.0 < ep["map_as_m2"] <= ep["apartment_area_m2"]
  assert 0.0 < ep["map_as_percent"] <= 100.0
  # Raw odometry is the estimate when no pose estimator is loaded; noise makes it drift a bit.
  assert ep["pose_final_m"] == ep["odometry_final_m"]
  assert 0.0 < ep["pose_final_m"] < 1.0 and 0.0 <= ep["pose_mean_deg"] < 30.0
  assert ep["mapper"].startswith("geometric")
  for name in ("maps.png", "trajectories.png", "report.html"):
    assert os.path.getsize(os.path.join(out, name)) > 1000, name
  html = open(os.path.join(out, "report.html")).read()
  assert "maps.png" in html and "trajectories.png" in html
  assert summary["map_iou"] == ep["map_iou"]


def test_explore_refuses_a_missing_checkpoint(tmp_path):
  with pytest.raises(ValueError, match="mapper-checkpoint"):
    explore(ExploreConfig(steps=1, out=str(tmp_path / "x"),
                        mapper_checkpoint=str(tmp_path / "nothing")))


def test_bench_mapper_runs_on_cpu(tmp_path):
  from jaxplore.bench import mapper as bench
  csv_path, prof = str(tmp_path / "b.csv"), str(tmp_path / "prof")
  # --profile traces one more call per point (bench.profile; the train modes thread their
  # donated state through it), then the rows are the same.
  # One train mode only: the cost-volume "train" step compiles for 30 s here and
  # tests/mapping/test_train.py already trains that pipeline.
  rows = bench.main(bench.Options(batch="1", steps=1, width=0.125,
                                  modes="geometric,scan-match,neural,neural-cnn,train-cnn",
                                  dtype="float32", csv=csv_path, json=False,
                                  profile=prof, profile_calls=1))
  assert [r["mode"] for r in rows] == ["geometric", "scan-match", "neural", "neural-cnn",
                                       "train-cnn"]
  for r in rows:
    assert math.isfinite(r["frames_per_s"]) and r["frames_per_s"] > 0
    assert math.isfinite(r["compile_s"])
    assert r["flops_per_frame"] > 0   # XLA counts on CPU (bench.common.xla_flops)
    assert r["mfu"] is None and "MFU" in r["mfu_note"]   # CPU: no peak in the table
    assert r["commit"] and r["device"]
    assert r["command"] == ("jaxplore bench mapper --batch=1 --steps=1 --width=0.125 "
                            "--modes=geometric,scan-match,neural,neural-cnn,train-cnn "
                            "--dtype=float32")
  geometric, scan, neural, neural_cnn, train_cnn = (r["flops_per_frame"] for r in rows)
  assert scan > geometric and neural > geometric   # the cost volume is extra work
  # Without the cost volume the same pipeline counts fewer FLOPs; backward is extra work.
  assert neural_cnn < neural and train_cnn > neural_cnn
  assert open(csv_path).read().count("\n") == 6
  for mode in ("geometric", "train-cnn"):
    assert glob.glob(os.path.join(prof, f"{mode}-b1", "plugins", "profile", "*",
                                  "perfetto_trace.json.gz"))
  header = open(os.path.join(prof, "kernels.csv")).readline()
  assert header.startswith("bench,mode,batch,config,traced_calls,device,commit,kernel,")
  assert bench.peak_flops("NVIDIA H100 80GB HBM3") == 989e12
  assert bench.peak_flops("NVIDIA H200") == 989e12
  assert bench.peak_flops("cpu") is None


def test_select_mapping_resolves_auto_choices(monkeypatch, tmp_path):
  from jaxplore.mapping import pipelines
  from jaxplore.sim.env import EnvConfig
  camera = EnvConfig().camera
  # The shipped scan-matching checkpoint (no CNN head) gets the projection as pose input,
  # the CNN one of weights/mapper-cpu-small its own local maps.
  p = pipelines.select_mapping("weights/mapper-cpu-l101", camera)
  assert p.cfg.pose_input == "projection" and p.cfg.local.size == 101
  p = pipelines.select_mapping("weights/mapper-cpu-small", camera)
  assert p.cfg.pose_input == "local" and p.cfg.local.size == 61
  p = pipelines.select_mapping("weights/mapper-cpu-small", camera, pose_input="projection")
  assert p.cfg.pose_input == "projection"
  # --mapper-checkpoint auto without weights/mapper/: the scan matcher, not raw odometry.
  monkeypatch.setattr(pipelines, "DEFAULT_WEIGHTS", str(tmp_path / "no-weights"))
  p = pipelines.select_mapping("auto", camera)
  assert p.name == "geometric projection + scan matching"
  assert p.map_fn is None and p.params == {"pose": None}
  with pytest.raises(ValueError, match="pose_input must be one of"):
    pipelines.select_mapping("none", camera, pose_input="sideways")
