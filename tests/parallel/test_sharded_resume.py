"""A checkpoint written on 8 devices resumes on 1 and vice versa (train.loop restores into
the job's target shardings), and the scaling bench runs on 1, 2, 4, 8 devices of one host.

The 8-device halves run in subprocesses (`sharded_checks.py`, 8 host CPU devices); the
1-device halves run here. The toy job (`sharded_checks.toy_job`) has what the real ones
have: a batch-sharded carry (the mapper's robots), replicated parameters updated by a
reduction across the envs, keys per env and step.
"""
import csv
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import sharded_checks  # noqa: E402
from test_sharded_steps import ROOT, run_on_8  # noqa: E402


def _final(path):
  f = np.load(path)
  return {k: f[k] for k in f.files}


def test_checkpoints_resume_across_device_counts(tmp_path):
  straight, a, b = (str(tmp_path / n) for n in ("straight", "8to1", "1to8"))
  r = run_on_8("toy", straight, "4", str(tmp_path / "straight.npz"))
  assert r["step"] == 4 and r["devices"] == 8
  assert r["placed"]["carry"] == {"spec": "P('data',)", "devices": 8}
  assert r["placed"]["w"] == {"spec": "P()", "devices": 8}
  # 8 devices -> 1
  assert run_on_8("toy", a, "2", str(tmp_path / "half.npz"))["step"] == 2
  resumed = sharded_checks.toy(a, "4", str(tmp_path / "8to1.npz"))
  assert resumed["devices"] == 1 and resumed["step"] == 4
  assert resumed["placed"]["carry"]["devices"] == 1   # restored into the 1-device mesh
  # 1 device -> 8
  assert sharded_checks.toy(b, "2", str(tmp_path / "one.npz"))["step"] == 2
  r = run_on_8("toy", b, "4", str(tmp_path / "1to8.npz"))
  assert r["step"] == 4 and r["placed"]["carry"] == {"spec": "P('data',)",
                                                     "devices": 8}
  ref = _final(tmp_path / "straight.npz")
  for name in ("8to1", "1to8"):
    got = _final(tmp_path / f"{name}.npz")
    assert int(got["step"]) == 4
    np.testing.assert_allclose(got["carry"], ref["carry"], rtol=1e-6, err_msg=name)
    np.testing.assert_allclose(got["w"], ref["w"], rtol=1e-5, err_msg=name)
  assert np.abs(ref["w"]).max() > 0.1   # the steps did move the parameters


def test_scaling_bench_on_1_2_4_8_devices(tmp_path):
  out = tmp_path / "scaling.csv"
  flags = os.environ.get("XLA_FLAGS", "")
  env = dict(os.environ, JAX_PLATFORMS="cpu", HF_HUB_OFFLINE="1",
             XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=8".strip())
  cmd = [sys.executable, "-m", "jaxplore.cli", "bench", "captioner", "--devices", "1,2,4,8,16",
         "--batch", "2", "--steps", "2", "--size", "tiny", "--d-model", "32", "--heads", "2",
         "--layers", "1", "--tokens", "4", "--feature-dim", "8", "--max-len", "6",
         "--vocab", "32", "--csv", str(out)]
  res = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-4000:]
  assert "devices=16: not available (this host has 8 cpu devices)" in res.stdout
  rows = list(csv.DictReader(open(out)))
  assert [int(r["devices"]) for r in rows] == [1, 2, 4, 8]
  for r in rows:
    assert r["bench"] == "captioner" and r["unit"] == "tokens"
    assert int(r["batch"]) == 2 * int(r["devices"])           # --batch is per device
    assert float(r["rate"]) > 0 and r["baseline_devices"] == "1"
    assert np.isclose(float(r["efficiency"]),
                      float(r["speedup"]) / int(r["devices"]))
    assert np.isfinite(float(r["loss"])) and r["command"].startswith("jaxplore bench")
  assert float(rows[0]["speedup"]) == 1.0
