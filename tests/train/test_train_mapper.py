"""The mapper training job on CPU: learning, checkpoints, bit-identical resume, model checks,
the NaN stop and the resume its advice asks for."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.mapping import mapper, pose, projection, train
from jaxplore import checkpoint as ckpt_lib
from jaxplore.mapping.load import load_mapping_models
from jaxplore.report.curves import read_jsonl
from jaxplore.train import config as config_lib
from jaxplore.train import mapper as job

TINY = "configs/mapper/tiny.py"
# 4 steps = 2 rollouts of 2 robots x 4 steps, 2 updates of 4 samples each.
SHORT = ["--config.total_steps=4", "--config.checkpoint_every=2", "--config.eval_every=4",
         "--config.log_every=2"]


def _samples(t=2, b=2, side=32, L=21):
  """A fixed [T, B] batch: random images, a wall band ahead as the map target."""
  cam = projection.CameraConfig(rows=side, width=side)
  local = projection.LocalMapConfig(size=L)
  rng = np.random.default_rng(0)
  depth = rng.uniform(0.5, 3.0, (t, b, side, side)).astype(np.float32)
  proj = np.asarray(jax.vmap(jax.vmap(lambda d: projection.project_depth(d, cam, local)))(depth))
  gt = np.zeros((t, b, L, L, 2), np.float32)
  gt[..., 1] = 1.0
  gt[:, :, 3:6, :, 0] = 1.0
  # The target is defined on the anticipation region R of the depth, as the rollouts'
  # targets are (`registration.anticipation_target`); the mapper reports nothing outside R.
  region = np.asarray(jax.vmap(jax.vmap(
      lambda d: projection.anticipation_region(d, cam, local)))(depth)).astype(np.float32)
  gt *= region[..., None]
  s = dict(rgb=rng.integers(0, 256, (t, b, side, side, 3), dtype=np.uint8), depth=depth,
           gt_local=gt, gt_mask=region, prev_local=proj,
           sensor_delta=np.tile(np.float32([0.25, 0, 0]), (t, b, 1)),
           true_delta=np.tile(np.float32([0.22, 0.02, 0.03]), (t, b, 1)),
           pose_valid=np.ones((t, b), np.float32))
  return jax.tree.map(jnp.asarray, s), cam, local


def test_update_lowers_loss_on_a_fixed_batch():
  samples, cam, local = _samples()
  mcfg = mapper.MapperConfig(width=0.125, unet_channels=(32, 64, 128), camera=cam, local=local)
  pcfg = pose.PoseConfig(width=0.25, hidden=32, local=local)
  models, state = train.create(jax.random.key(0), mcfg, pcfg)
  update = job.make_update(models, train.TrainConfig(), batch_size=2)
  losses = []
  for i in range(8):
    state, m = update(state, samples, jax.random.key(i))
    assert m["loss"].shape == (2,) and bool(np.all(m["params_finite"]))
    losses.append(float(np.mean(m["loss"])))
  assert int(state.step) == 16
  assert losses[-1] < 0.85 * losses[0], losses
  assert update._cache_size() == 1


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
  workdir = str(tmp_path_factory.mktemp("mapper_run"))
  summary = job.train(config_lib.load_config(TINY, SHORT), workdir, progress=False)
  return workdir, summary


def test_end_to_end_run_logs_validates_and_checkpoints(first_run):
  workdir, summary = first_run
  assert summary["step"] == 4
  for k in ("val/mapper_iou", "val/projection_iou", "val/pose_trans_err_cm",
            "val/odometry_trans_err_cm"):
    assert np.isfinite(summary[k]), k
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [2, 4]
  side = ck.read_sidecar()
  assert side["mapper"]["local"]["size"] == 41 and side["config"]["seed"] == 0
  ck.close()
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [2, 4]
  # The first rollout + updates (compile included) is timed apart from the steady rate.
  assert [r["step"] for r in rows if "train/steps_per_s" in r] == [4]
  assert summary["train/steps_per_s"] > 0 and summary["train/first_call_s"] > 0
  assert [r["step"] for r in rows if "val/mapper_iou" in r] == [4]
  assert os.listdir(f"{workdir}/tb")  # TensorBoard events written
  assert os.path.getsize(f"{workdir}/curves.png") > 0   # the run's learning curves


def test_wrong_model_for_checkpoint_fails_clearly(first_run):
  workdir, _ = first_run
  cfg = config_lib.load_config(TINY, SHORT + ["--config.mapper.width=0.25"])
  with pytest.raises(ckpt_lib.CheckpointMismatchError,
                     match=r"mapper\.width is 0\.125 there, 0\.25 now.*Fix: resume with "
                           r"--config\.mapper\.width=0\.125 \(the checkpoint's values\)"):
    job.train(cfg, workdir, progress=False)
  # The cell size changes no shape, yet it is another model: refused by name too.
  cfg = config_lib.load_config(TINY, SHORT + ["--config.local.cell_size=0.1",
                                             "--config.total_steps=6"])
  with pytest.raises(ckpt_lib.CheckpointMismatchError) as err:
    job.train(cfg, workdir, progress=False)
  msg = str(err.value)
  assert "mapper.local.cell_size is 0.05 there, 0.1 now" in msg
  assert "pose.local.cell_size is 0.05 there, 0.1 now" in msg
  assert "Fix: resume with --config.local.cell_size=0.05 (the checkpoint's values)" in msg


def test_interrupted_and_resumed_equals_uninterrupted(first_run, tmp_path):
  # The first run went 0 -> 4 (checkpoints at 2 and 4). A run killed after its step-2
  # checkpoint had logged step 4 but not saved it: that is the first run without the
  # checkpoints after 2. Resumed, it must reach the first run's step 4 bit for bit: the
  # rollout's env state is in the checkpoint and every key derives from (seed, step).
  import shutil
  workdir = str(tmp_path / "killed")
  shutil.copytree(first_run[0], workdir)
  for step in os.listdir(f"{workdir}/checkpoints"):
    if step.isdigit() and int(step) > 2:
      shutil.rmtree(f"{workdir}/checkpoints/{step}")
  summary = job.train(config_lib.load_config(TINY, SHORT), workdir, progress=False)
  assert summary["step"] == 4
  want = ckpt_lib.Checkpointer(first_run[0]).restore_raw(4)
  got = ckpt_lib.Checkpointer(workdir).restore_raw(4)
  assert set(got) == set(want) and any(k.startswith("rollout/") for k in got)
  for k in want:   # parameters, Adam moments, the env / policy state of the rollout
    np.testing.assert_array_equal(got[k], want[k], err_msg=k)
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  first = read_jsonl(f"{first_run[0]}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [2, 4]   # step 4 once
  for k in ("train/loss", "train/pose/loss"):
    assert ([r[k] for r in rows if k in r][:2] == [r[k] for r in first if k in r][:2]), k


def test_resume_then_nan_stops_and_keeps_last_good_checkpoint(first_run):
  workdir, _ = first_run
  saved = ckpt_lib.Checkpointer(workdir).restore_raw(4)

  # What a resume restores: step 4 with the saved parameters, into a fresh model's shapes
  # (nothing of the first run's objects is used).
  cfg = config_lib.load_config(TINY, SHORT + ["--config.total_steps=6"])
  models, fresh = train.create(jax.random.key(0), *[job.build_configs(cfg)[k]
                                                     for k in ("mapper", "pose")])
  ck = ckpt_lib.Checkpointer(workdir)
  restored = ckpt_lib.restore_like(ck, 4, {"step": fresh.step, "params": fresh.params,
                                           "opt_state": fresh.opt_state})
  ck.close()
  assert int(restored["step"]) == 4
  for path, x in ckpt_lib.flatten(restored).items():
    np.testing.assert_array_equal(np.asarray(x), saved[path])

  # Resumed with lr = inf, the first update's parameters are non-finite: training must stop
  # with a clear error, and neither that state nor any later one may be written.
  bad = config_lib.load_config(TINY, SHORT + ["--config.total_steps=8",
                                             "--config.checkpoint_every=2",
                                             "--config.optim.learning_rate=inf"])
  with pytest.raises(FloatingPointError,
                     match=r"(?s)non-finite loss or parameters at step 5.*NOT saved.*"
                           r"checkpoints/4.*learning_rate or set optim.max_grad_norm"):
    job.train(bad, workdir, progress=False)
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [2, 4]
  for path, x in ck.restore_raw().items():
    np.testing.assert_array_equal(x, saved[path])
  ck.close()
  # The advice works: with the learning rate back, the same workdir resumes from the last
  # good checkpoint and goes on, logging no step twice. (The first run's program again, so
  # the persistent compilation cache serves it; that clipping on keeps the optimiser
  # state's structure is test_clipping_on_or_off_keeps_the_optimiser_tree_and_off_is_exact.)
  fixed = config_lib.load_config(TINY, SHORT + ["--config.total_steps=6"])
  assert job.train(fixed, workdir, progress=False)["step"] == 6
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [2, 4, 6]
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [2, 4, 6]
  ck.close()


def test_clipping_on_or_off_keeps_the_optimiser_tree_and_off_is_exact():
  params = {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}
  grads = jax.tree.map(lambda x: 0.3 * x - 0.1, params)
  off = train.make_optimizer(train.TrainConfig(max_grad_norm=None))
  on = train.make_optimizer(train.TrainConfig(max_grad_norm=1.0))
  assert jax.tree.structure(off.init(params)) == jax.tree.structure(on.init(params))
  import optax
  adam = optax.adam(train.TrainConfig().learning_rate)
  u_off, _ = off.update(grads, off.init(params), params)
  u_adam, _ = adam.update(grads, adam.init(params), params)
  for a, b in zip(jax.tree.leaves(u_off), jax.tree.leaves(u_adam)):   # inf clipping = none
    np.testing.assert_array_equal(a, b)


def test_max_seconds_stops_validates_and_saves(first_run, tmp_path):
  import shutil
  workdir = str(tmp_path / "copy")
  shutil.copytree(first_run[0], workdir)
  start = ckpt_lib.Checkpointer(workdir).latest_step()
  # A budget already spent after the first rollout: one rollout (2 steps), then stop.
  cfg = config_lib.load_config(TINY, SHORT + ["--config.total_steps=100",
                                             "--config.max_seconds=1e-6"])
  summary = job.train(cfg, workdir, progress=False)
  assert summary["step"] == start + 2
  assert np.isfinite(summary["val/mapper_iou"])
  assert ckpt_lib.Checkpointer(workdir).latest_step() == start + 2


def test_ship_mapper_keeps_only_parameters_and_loads(first_run, tmp_path):
  import importlib.util
  import json
  spec = importlib.util.spec_from_file_location("ship_mapper", "scripts/ship_mapper.py")
  ship = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(ship)
  out = str(tmp_path / "weights")
  ship.main(["--workdir", first_run[0], "--out", out, "--command", "test", "--commit", "abc"])
  src = ckpt_lib.Checkpointer(first_run[0])
  step = src.latest_step()
  raw = src.restore_raw(step)
  shipped = ckpt_lib.Checkpointer(out).restore_raw()
  assert set(shipped) == {k for k in raw if k.startswith("params/")}
  for k, x in shipped.items():
    np.testing.assert_array_equal(x, raw[k])
  map_fn, pose_fn, params, side = load_mapping_models(out)
  assert side["mapper"]["local"]["size"] == 41
  manifest = json.load(open(f"{out}/MANIFEST.json"))
  assert manifest["commit"] == "abc" and manifest["step"] == step
  assert manifest["mapper_parameters"] > 0 and "val/mapper_iou" in manifest["metrics"]
  assert ckpt_lib.files_over_limit(out) == []
  over = ckpt_lib.files_over_limit(out, limit=100)   # the sidecar and data files are > 100 B
  assert over and all(" MB)" in x and x.startswith(out) for x in over)
  # Re-shipping the shipped folder keeps its provenance; --pose-temperature replaces the
  # learned scan-matching temperature and says so.
  again = str(tmp_path / "weights-t")
  ship.main(["--workdir", out, "--out", again, "--pose-temperature", "0.5"])
  re_raw = ckpt_lib.Checkpointer(again).restore_raw()
  np.testing.assert_allclose(re_raw["params/pose/log_temperature"], np.log(0.5), rtol=1e-6)
  for k, x in re_raw.items():
    if k != "params/pose/log_temperature":
      np.testing.assert_array_equal(x, shipped[k])
  re_manifest = json.load(open(f"{again}/MANIFEST.json"))
  assert re_manifest["commit"] == "abc" and re_manifest["command"] == "test"
  assert re_manifest["metrics"] == manifest["metrics"]
  assert "set to 0.5" in re_manifest["notes"]["pose_temperature"]
  with pytest.raises(SystemExit, match="must be > 0"):
    ship.main(["--workdir", out, "--out", str(tmp_path / "bad"), "--pose-temperature", "0"])
  with pytest.raises(SystemExit, match="is --workdir"):
    ship.main(["--workdir", out, "--out", out + "/", "--pose-temperature", "0.5"])
  np.testing.assert_array_equal(ckpt_lib.Checkpointer(out).restore_raw()[
      "params/pose/log_temperature"], shipped["params/pose/log_temperature"])
