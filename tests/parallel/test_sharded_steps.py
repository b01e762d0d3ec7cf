"""Sharded training steps on 8 host CPU devices give the parameters of the unsharded ones.

Each check runs in a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=8
(`sharded_checks.py`; the flag must be set before jax starts): the captioner's XE update
(batch over 8 devices vs the unsharded jit, and a one-device mesh bit for bit equal to it).
The navigator's PPO iteration (envs, rollout and minibatches over 8 devices vs 1) and the
mapper's update have the same check, run with JAXPLORE_SLOW_TESTS=1: each compiles its
step twice, about two minutes of the default suite's 15 on 2 cores.
"""
import json
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
CHECKS = os.path.join(HERE, "sharded_checks.py")


def run_on_8(*args, timeout=900) -> dict:
  """The JSON line of `sharded_checks.py ARGS` in a process with 8 CPU devices."""
  flags = os.environ.get("XLA_FLAGS", "")
  env = dict(os.environ, JAX_PLATFORMS="cpu", HF_HUB_OFFLINE="1",
             XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=8".strip())
  out = subprocess.run([sys.executable, CHECKS, *args], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
  assert out.returncode == 0, out.stderr[-4000:]
  return json.loads(out.stdout.strip().splitlines()[-1])


def test_batch_errors_name_the_setting_on_8_devices():
  r = run_on_8("errors")
  assert r["check_batch"].startswith("num_envs=6 must be a multiple of the 8 devices")
  assert "set num_envs=8" in r["check_batch"]
  assert r["shard_batch"].startswith("--episodes=12 must be a multiple of the 8 devices")
  # evaluation takes the most devices that share its episodes equally
  assert r["mesh_for_12"] == 6 and r["mesh_for_7"] == 7


def test_captioner_xe_step_sharded_over_8_devices_matches_unsharded():
  r = run_on_8("captioner")
  assert r["one_vs_ref_bit_equal"]   # a one-device mesh: the program of before, exactly
  # Float reduction order differs across 8 devices; Adam-style normalised steps amplify
  # that only where a gradient is ~0, so compare with the size of the update itself.
  assert r["update_size"] > 1e-3
  assert r["eight_vs_ref_max_diff"] < 0.1 * r["update_size"], r
  for a, b in zip(r["loss_ref"], r["loss_eight"]):
    assert b == pytest.approx(a, rel=1e-5)
  # the compiler averaged the gradients (no hand-written collectives) and kept the
  # parameters replicated
  assert r["collectives_eight"]["all-reduce"] >= 1
  assert r["params_sharding_eight"] == {"spec": "P()", "devices": 8}


@pytest.mark.skipif(os.environ.get("JAXPLORE_SLOW_TESTS") != "1",
                    reason="two minutes of compiling the PPO iteration twice on 2 cores; "
                           "JAXPLORE_SLOW_TESTS=1")
def test_navigator_ppo_iteration_sharded_over_8_devices_matches_one_device():
  r = run_on_8("navigator")
  assert r["finite"] and r["update_size"] > 1e-4
  assert r["eight_vs_one_max_diff"] < 0.05 * r["update_size"], r
  assert r["loss_eight"] == pytest.approx(r["loss_one"], rel=1e-3, abs=1e-6)
  assert r["area_eight"] == pytest.approx(r["area_one"], rel=1e-5)   # the same episodes
  assert sum(r["collectives_eight"].values()) >= 1   # partitioned: devices communicate


@pytest.mark.skipif(os.environ.get("JAXPLORE_SLOW_TESTS") != "1",
                    reason="minutes of CNN compilation on 2 cores; JAXPLORE_SLOW_TESTS=1")
def test_mapper_update_sharded_over_8_devices_matches_unsharded():
  r = run_on_8("mapper")
  assert r["eight_vs_ref_max_diff"] < 0.2 * r["update_size"], r
  for a, b in zip(r["loss_ref"], r["loss_eight"]):
    assert b == pytest.approx(a, rel=1e-5)
  assert r["collectives_eight"]["all-reduce"] >= 1
