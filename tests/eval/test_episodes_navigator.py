"""`jaxplore evaluate episodes --agent auto`: the speakers scored on the shipped learned
navigator's episodes (issue 20: the tables re-run with the navigator), on a tiny episode."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore import cli
from jaxplore.eval import episodes as ev
from jaxplore.eval import navigator as navigator_eval
from jaxplore.scenes import generate
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv


def test_the_job_runs_the_shipped_navigator_and_names_it(tmp_path):
  out = tmp_path / "run"
  argv = ["evaluate", "episodes", "--agent", "auto", "--mapper-checkpoint", "none",
          "--episodes", "1", "--steps", "25", "--chunk", "25", "--camera-size", "32",
          "--caption-batch", "8", "--speaker", "always", "--speaker", "depth:1.0",
          "--out", str(out), "--csv", str(tmp_path / "rows.csv")]
  assert cli.main(argv) == 0
  doc = json.loads((out / "episode_000.json").read_text())
  assert doc["agent"] == ev._short(navigator_eval.NAVIGATOR_WEIGHTS) == "weights/navigator"
  assert [c["step"] for c in doc["speakers"]["always"]["captions"]] == list(range(1, 26))
  inputs = np.load(out / "inputs_000.npz")
  pose = inputs["pose"]
  assert pose.shape == (25, 3) and np.isfinite(pose).all()
  # The navigator drove: its trajectory is not the scripted explorer's from the same start.
  env = LocoBotEnv(EnvConfig(camera=CameraConfig(width=32, rows=32)))
  scenes = jax.tree.map(jnp.asarray, generate.generate_batch("small", "val", [0]))
  keys = jax.random.split(jax.random.PRNGKey(0), 1)
  scripted = ev.run_rollouts(ev.make_agent("scripted", env), scenes, keys, 25, 25, 64,
                             progress=False)
  assert np.abs(scripted["pose"][0] - pose).max() > 0.05
  assert "--agent=auto" in (tmp_path / "rows.csv").read_text()


def test_bad_agent_and_chunk_are_clear_errors():
  with pytest.raises(ValueError, match="--agent='teleporter': choose auto, frontier"):
    ev.EpisodesEvalConfig(agent="teleporter")
  with pytest.raises(ValueError, match="--agent"):
    ev.make_agent("teleporter", None)
  nav = navigator_eval.baseline_navigator("frontier", 961)
  with pytest.raises(ValueError, match="multiple of the navigator's goal_every=25"):
    navigator_eval.chunk_fn(None, nav, {}, 30, None)
