"""`jaxplore train navigator` on the tiny config: runs, resumes bit for bit, compiles once;
`jaxplore evaluate navigator` on its checkpoint and on the baselines; bad configs."""
import json
import os

import jax
import numpy as np
import pytest

from jaxplore import cli
from jaxplore.nav import navigator as nav_lib
from jaxplore.train import config as config_lib
from jaxplore.train import navigator

TINY = os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, "configs", "navigator",
                    "tiny.py")


def _cfg(iterations, *more):
  return config_lib.load_config(TINY, [f"--config.total_frames={100 * iterations}", *more])


def _params(workdir):
  nav, params, side = nav_lib.load_navigator(workdir)
  return jax.tree.map(np.asarray, params), side


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  # The straight run goes 0 -> 2 (checkpoints at 1 and 2). A run killed after logging step 2
  # but before saving it is that run without its step-2 checkpoint; resumed, it must reach
  # the straight run's parameters bit for bit (every key derives from (seed, step)).
  import shutil
  straight = str(tmp_path_factory.mktemp("straight"))
  s2 = navigator.train(_cfg(2), straight, progress=False)
  resumed = str(tmp_path_factory.mktemp("resumed") / "run")
  shutil.copytree(straight, resumed)
  steps = [d for d in os.listdir(os.path.join(resumed, "checkpoints")) if d.isdigit()]
  assert sorted(map(int, steps)) == [1, 2]
  shutil.rmtree(os.path.join(resumed, "checkpoints", "2"))
  s12 = navigator.train(_cfg(2), resumed, progress=False)
  return dict(straight=straight, resumed=resumed, s2=s2, s12=s12)


def test_training_runs_logs_and_checkpoints(runs):
  assert runs["s2"]["step"] == 2 and runs["s12"]["step"] == 2
  rows = [json.loads(l) for l in open(os.path.join(runs["straight"], "metrics.jsonl"))]
  assert [r["step"] for r in rows] == [1, 2]
  for key in ("local/loss", "global/loss", "reward/exploration", "reward/local",
              "episode/area_seen_m2", "train/steps_per_s"):
    assert key in rows[-1] or key == "train/steps_per_s", key
  assert rows[-1]["episode/area_seen_m2"] > 0.1
  assert os.path.getsize(os.path.join(runs["straight"], "curves.png")) > 1000
  # No metric row twice after the resume.
  rows = [json.loads(l) for l in open(os.path.join(runs["resumed"], "metrics.jsonl"))]
  assert [r["step"] for r in rows] == [1, 2]


def test_kill_and_resume_gives_the_same_parameters(runs):
  a, side = _params(runs["straight"])
  b, _ = _params(runs["resumed"])
  assert side["reward"] == "coverage" and side["map_size"] == 961
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)
  fresh = nav_lib.init_params(navigator.navigator_config(_cfg(1)), 961,
                              jax.random.key(0, impl="rbg"))[1]
  moved = [not np.array_equal(x, np.asarray(y))
           for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(fresh))]
  assert any(moved)   # PPO changed the policies


def test_iteration_compiles_once(runs):
  # Two iterations in one train() call (the uninterrupted run): the jitted iteration
  # compiled one program for both; the second iteration's state, the first's output, did
  # not retrace it.
  assert runs["s2"]["step"] == 2 and runs["s2"]["iteration_compiles"] == 1
  assert np.isfinite(runs["s2"]["local/loss"]) and np.isfinite(runs["s2"]["global/loss"])


def test_evaluate_the_trained_navigator_and_a_baseline(runs, tmp_path, capsys):
  for agent in (runs["straight"], "frontier"):
    out = tmp_path / os.path.basename(agent)
    assert cli.main(["evaluate", "navigator", "--checkpoint", agent, "--episodes", "1",
                     "--steps", "25", "--mapper-checkpoint", "none", "--out", str(out),
                     "--csv", str(tmp_path / "table1.csv")]) == 0
    ep = json.loads((out / "episodes.json").read_text())
    assert 0 < ep["summary"]["as_m2"] and 0 <= ep["summary"]["iou"] <= 1
  assert open(tmp_path / "table1.csv").read().count("\n") == 3


def test_bad_configs_fail_clearly():
  with pytest.raises(ValueError, match="unknown reward 'joy'"):
    navigator.build(_cfg(1, "--config.reward.name=joy"))
  with pytest.raises(ValueError, match="larger than the global map"):
    navigator.build(_cfg(1, "--config.navigator.grid=1024"))
  with pytest.raises(ValueError, match="multiple of navigator.goal_every"):
    navigator.build(_cfg(1, "--config.episode_length=30"))
  with pytest.raises(ValueError, match="neither one of"):
    from jaxplore.eval.navigator import NavigatorEvalConfig
    NavigatorEvalConfig(checkpoint="nowhere")


def test_shipped_navigator_keeps_the_policies_only(runs, tmp_path):
  import importlib.util
  root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  spec = importlib.util.spec_from_file_location(
      "ship_navigator", os.path.join(root, "scripts", "ship_navigator.py"))
  ship = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(ship)
  out = str(tmp_path / "weights" / "navigator")
  ship.main(["--workdir", runs["straight"], "--out", out, "--command", "tiny"])
  a, side = _params(runs["straight"])
  b, shipped_side = _params(out)
  assert shipped_side == side
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)
  from jaxplore import checkpoint as ckpt_lib
  raw = ckpt_lib.Checkpointer(out, create=False).restore_raw()
  assert raw and all(k.startswith(("global/", "local/")) for k in raw)   # no optimiser state
  manifest = json.load(open(os.path.join(out, "MANIFEST.json")))
  assert manifest["command"] == "tiny" and manifest["step"] == 2
  assert ckpt_lib.files_over_limit(out) == []
