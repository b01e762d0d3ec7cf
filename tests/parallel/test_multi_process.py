"""Two processes (hosts) on localhost: jax.distributed started by `parallel.initialize` from
the coordinator variables, each process building its own block of the host data, one
global mesh over both processes' devices, checkpoints written once (orbax multi-host) and
resumed by a single process on one device with the numbers of a one-device run."""
import json
import os
import socket
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import sharded_checks  # noqa: E402
from test_sharded_steps import CHECKS, ROOT  # noqa: E402


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def test_two_processes_train_and_one_device_resumes(tmp_path):
  workdir, port = str(tmp_path / "run"), _free_port()
  flags = os.environ.get("XLA_FLAGS", "")
  procs = []
  for pid in range(2):
    env = dict(os.environ, JAX_PLATFORMS="cpu", HF_HUB_OFFLINE="1",
               XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=4".strip(),
               JAX_COORDINATOR_ADDRESS=f"localhost:{port}", JAX_NUM_PROCESSES="2",
               JAX_PROCESS_ID=str(pid))
    procs.append(subprocess.Popen(
        [sys.executable, CHECKS, "multi", workdir, "2", str(tmp_path / f"p{pid}.npz")],
        env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
  results = []
  for p in procs:
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-4000:]
    results.append(json.loads(out.strip().splitlines()[-1]))
  for pid, r in enumerate(results):
    assert r["started"] and r["process"] == pid and r["processes"] == 2
    assert r["local_devices"] == 4 and r["devices"] == 8
    assert r["mine"] == list(range(5 * pid, 5 * pid + 5))   # its own block of the items
    assert r["pool"] == list(range(10))                      # ... gathered on every host
    assert r["envs"] == list(range(8)) and r["envs_sharding"]["devices"] == 8
    assert r["step"] == 2 and r["placed"]["carry"] == {"spec": "P('data',)", "devices": 8}
  # Logged once (the primary), checkpointed once per step.
  rows = [json.loads(l) for l in open(os.path.join(workdir, "metrics.jsonl"))]
  assert [r["step"] for r in rows] == [1, 2]
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["1", "2"]
  # One process, one device, resumes the two-process checkpoint.
  assert sharded_checks.toy(workdir, "4", str(tmp_path / "resumed.npz"))["step"] == 4
  sharded_checks.toy(str(tmp_path / "straight"), "4", str(tmp_path / "straight.npz"))
  got, ref = np.load(tmp_path / "resumed.npz"), np.load(tmp_path / "straight.npz")
  np.testing.assert_allclose(got["carry"], ref["carry"], rtol=1e-6)
  np.testing.assert_allclose(got["w"], ref["w"], rtol=1e-5)
  rows = [json.loads(l) for l in open(os.path.join(workdir, "metrics.jsonl"))]
  assert [r["step"] for r in rows] == [1, 2, 3, 4]
