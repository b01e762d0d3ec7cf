"""The CLIP and captioner training jobs and the captioner evaluation, on CPU, tiny configs.

One tiny CLIP run and one tiny captioner run (module fixtures) are shared by the tests:
checkpoints, resume, shape mismatch, NaN stop, XE learning, SCST, `evaluate captioner`.
"""
import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from jaxplore import checkpoint as ckpt_lib
from jaxplore.caption import data as data_lib
from jaxplore.caption import infer
from jaxplore.caption.load import load_clip
from jaxplore.report.curves import read_jsonl
from jaxplore.train import captioner as cap_job
from jaxplore.train import clip as clip_job
from jaxplore.train import config as config_lib

CLIP_TINY = "configs/clip/tiny.py"
CAP_TINY = "configs/captioner/tiny.py"


@pytest.fixture(scope="module")
def views(tmp_path_factory):
  root = tmp_path_factory.mktemp("views")
  return {"train": str(root / "train"), "val": str(root / "val")}


def _clip_cfg(views, *extra):
  return config_lib.load_config(CLIP_TINY, [
      f"--config.data.train_dir={views['train']}", f"--config.data.val_dir={views['val']}",
      "--config.total_steps=8", "--config.checkpoint_every=4", "--config.eval_every=8",
      "--config.log_every=4", *extra])


@pytest.fixture(scope="module")
def clip_run(views, tmp_path_factory):
  workdir = str(tmp_path_factory.mktemp("clip_run"))
  summary = clip_job.train(_clip_cfg(views), workdir, progress=False)
  return workdir, summary


def test_clip_run_generates_data_validates_and_checkpoints(views, clip_run):
  workdir, summary = clip_run
  assert summary["step"] == 8
  assert len(data_lib.load_caption_folder(views["train"])) == 32  # generated on first use
  for k in ("val/i2t_R@1", "val/i2t_R@5", "val/t2i_R@1", "val/t2i_R@5"):
    assert 0.0 <= summary[k] <= 1.0, k
  assert summary["val/i2t_R@5"] >= summary["val/i2t_R@1"]
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [4, 8]
  ck.close()
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [4, 8]
  # The first call's time (compile included) is its own number, not part of the rate.
  assert [r["step"] for r in rows if "train/steps_per_s" in r] == [8]
  assert all(r["train/first_call_s"] > 0 and r["train/wall_steps_per_s"] > 0
             for r in rows if "train/loss" in r)
  assert [r["step"] for r in rows if "val/t2i_R@1" in r] == [8]
  assert os.listdir(f"{workdir}/tb") and os.path.isfile(f"{workdir}/tokenizer/tokenizer.json")
  assert os.path.getsize(f"{workdir}/curves.png") > 0   # the run's learning curves


def test_load_clip_rebuilds_the_trained_model(clip_run):
  workdir, _ = clip_run
  loaded = load_clip(workdir)
  raw = ckpt_lib.Checkpointer(workdir).restore_raw(8)
  flat = ckpt_lib.flatten(loaded.state)
  assert flat and all(("params/" + p) in raw for p in flat)
  for p, x in flat.items():
    np.testing.assert_array_equal(np.asarray(x), raw["params/" + p])
  assert loaded.image_size == 64 and len(loaded.tokenizer) == loaded.config.text.vocab_size
  enc_img, _ = infer.make_encoders(loaded.graphdef)
  e = np.asarray(enc_img((loaded.state,), np.zeros((2, 64, 64, 3), np.uint8)))
  np.testing.assert_allclose(np.linalg.norm(e, axis=-1), 1.0, rtol=1e-5)


def test_clip_wrong_shape_checkpoint_fails_clearly(views, clip_run):
  workdir, _ = clip_run
  with pytest.raises(ckpt_lib.CheckpointMismatchError,
                     match=r"clip\.projection_dim is 32 there, 16 now.*Fix: resume with "
                           r"--config\.model\.projection_dim=32 \(the checkpoint's values\)"):
    clip_job.train(_clip_cfg(views, "--config.model.projection_dim=16"), workdir,
                   progress=False)


def test_clip_resume_then_nan_stops_and_keeps_last_good_checkpoint(views, clip_run):
  workdir, _ = clip_run
  saved = ckpt_lib.Checkpointer(workdir).restore_raw(8)
  summary = clip_job.train(_clip_cfg(views, "--config.total_steps=12"), workdir,
                           progress=False)
  assert summary["step"] == 12
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [4, 8, 12]
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [4, 8, 12]
  for p, x in ck.restore_raw(8).items():  # step 8 untouched by the resumed run
    np.testing.assert_array_equal(x, saved[p])
  good = ck.restore_raw(12)
  ck.close()
  bad = _clip_cfg(views, "--config.total_steps=20", "--config.optim.learning_rate=inf")
  with pytest.raises(FloatingPointError,
                     match=r"(?s)non-finite loss or parameters at step 1[3-6].*NOT saved.*"
                           r"checkpoints/12.*learning_rate"):
    clip_job.train(bad, workdir, progress=False)
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [4, 8, 12]
  for p, x in ck.restore_raw().items():
    np.testing.assert_array_equal(x, good[p])
  ck.close()


# ------------------------------------------------------------------------------ captioner
def _cap_cfg(views, clip_workdir, *extra):
  return config_lib.load_config(CAP_TINY, [
      f"--config.clip_workdir={clip_workdir}", f"--config.data.train_dir={views['train']}",
      f"--config.data.val_dir={views['val']}", "--config.scst.steps=2", *extra])


@pytest.fixture(scope="module")
def cap_run(views, clip_run, tmp_path_factory):
  workdir = str(tmp_path_factory.mktemp("cap_run"))
  summary = cap_job.train(_cap_cfg(views, clip_run[0]), workdir, progress=False)
  return workdir, summary


def test_captioner_xe_lowers_the_loss_then_scst_runs(cap_run):
  workdir, summary = cap_run
  assert summary["step"] == 26 and summary["phase"] == "scst"
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  xe = [r["train/xe_loss"] for r in rows if "train/xe_loss" in r]
  assert len(xe) == 6 and xe[-1] < 0.6 * xe[0], xe
  assert [r["step"] for r in rows if "train/steps_per_s" in r] == [8, 12, 16, 20, 24]
  assert [r["step"] for r in rows if "train/scst_reward" in r] == [26]
  scst = [r for r in rows if "train/scst_reward" in r][0]
  assert scst["train/scst_steps_per_s"] > 0 and scst["train/scst_first_call_s"] > 0
  assert [r["step"] for r in rows if "val/cider_d" in r] == [12, 24, 26]
  assert np.isfinite(summary["val/cider_d"]) and summary["val/cider_d"] >= 0
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [12, 24, 26]
  assert ck.read_sidecar(24)["phase"] == "xe" and ck.read_sidecar(26)["phase"] == "scst"
  assert os.path.getsize(f"{workdir}/curves.png") > 0
  ck.close()


def test_evaluate_reports_every_metric_and_no_coco_then_rescore_equals_it(
    views, cap_run, tmp_path, monkeypatch, capsys):
  # One direct evaluation serves both checks (each costs a decode and a METEOR JVM).
  import subprocess
  import sys
  from jaxplore import cli
  from jaxplore.eval import evaluate_captioner as ev
  workdir, _ = cap_run
  out = str(tmp_path / "direct.json")
  rc = cli.main(["evaluate", "captioner", "--checkpoint", workdir, "--split", "val",
                 "--data", views["val"], "--beam", "2", "--max-images", "8", "--out", out])
  assert rc == 0
  printed = capsys.readouterr().out
  assert "CIDEr-D" in printed and "SPICE" in printed and "n/a" in printed
  with open(out) as f:
    result = json.load(f)
  m = result["metrics"]
  for k in ("BLEU-1", "BLEU-2", "BLEU-3", "BLEU-4", "METEOR", "ROUGE-L", "CIDEr-D", "CLIP-S"):
    assert isinstance(m[k], float) and np.isfinite(m[k]), k
  assert m["SPICE"] is None and "CoreNLP" in result["SPICE_reason"]
  assert 0.0 <= m["CLIP-S"] <= 2.5 and result["images"] == 8 and len(result["captions"]) == 8
  direct = result
  part_path = str(tmp_path / "eval-val-beam2-nococo.json")
  with monkeypatch.context() as m:  # no Java on PATH: --no-coco must not need it
    m.setenv("PATH", str(tmp_path / "no-java"))
    rc = cli.main(["evaluate", "captioner", "--checkpoint", workdir, "--split", "val",
                   "--data", views["val"], "--beam", "2", "--max-images", "8", "--no-coco",
                   "--out", part_path])
  assert rc == 0 and "--rescore" in capsys.readouterr().out
  with open(part_path) as f:
    part = json.load(f)
  assert part["coco"]["computed"] is False and part_path in part["coco"]["how"]
  assert all(part["metrics"][k] is None for k in ev.COCO_METRICS)
  assert part["metrics"]["CLIP-S"] == direct["metrics"]["CLIP-S"]
  assert len(part["captions"]) == 8 and all(r["CIDEr-D"] is None for r in part["captions"])
  # The rescore needs neither the model nor JAX: run it in a fresh interpreter and check.
  code = ("import sys; from jaxplore import cli; rc = cli.main(sys.argv[1:]); "
          "assert 'jax' not in sys.modules, 'rescore imported jax'; sys.exit(rc)")
  done = subprocess.run([sys.executable, "-c", code, "evaluate", "captioner", "--rescore",
                         part_path], capture_output=True, text=True)
  assert done.returncode == 0, done.stderr
  with open(tmp_path / "eval-val-beam2.json") as f:  # next to it, without "-nococo"
    rescored = json.load(f)
  with open(tmp_path / "direct.json") as f:
    full = json.load(f)
  assert rescored["metrics"] == full["metrics"]
  for k in ev.COCO_METRICS:
    assert isinstance(rescored["metrics"][k], float), k
  assert rescored["captions"] == full["captions"]
  assert rescored["coco"] == {"computed": True, "rescored_from": part_path}
  for k in ("step", "split", "beam", "images", "data", "SPICE_reason"):
    assert rescored[k] == full[k], k


def test_rescore_refuses_files_that_are_not_an_evaluation(tmp_path, capsys):
  from jaxplore import cli
  row = {"image_id": 1, "caption": "a sofa", "references": ["a red sofa"], "CLIP-S": 1.0}
  cases = {
      "missing.json": None,
      "text.json": "not json {",
      "list.json": [row],
      "norows.json": {"metrics": {"CLIP-S": 1.0}},
      "noclip.json": {"metrics": {}, "captions": [row]},
      "badrow.json": {"metrics": {"CLIP-S": 1.0}, "captions": [dict(row, references=[])]},
      "twice.json": {"metrics": {"CLIP-S": 1.0}, "captions": [row, row]},
  }
  expect = {"missing.json": "no such file", "text.json": "not JSON",
            "list.json": "top level is a list", "norows.json": "no 'captions'",
            "noclip.json": "CLIP-S", "badrow.json": "references",
            "twice.json": "appears twice"}
  for name, content in cases.items():
    path = tmp_path / name
    if content is not None:
      path.write_text(content if isinstance(content, str) else json.dumps(content))
    rc = cli.main(["evaluate", "captioner", "--rescore", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and expect[name] in err, (name, err)
  rc = cli.main(["evaluate", "captioner", "--split", "val"])
  assert rc == 2 and "--checkpoint DIR" in capsys.readouterr().err
  rc = cli.main(["evaluate", "captioner", "--rescore", "x.json", "--no-coco"])
  assert rc == 2 and "neither" in capsys.readouterr().err


def test_captioner_resume_refuses_another_model(views, clip_run, cap_run):
  with pytest.raises(ckpt_lib.CheckpointMismatchError,
                     match=r"captioner\.d_model is 32 there, 48 now.*--config\.model\.d_model=32"):
    cap_job.train(_cap_cfg(views, clip_run[0], "--config.model.d_model=48"), cap_run[0],
                  progress=False)
  # Heads change no parameter shape: only the sidecar's model config tells them apart.
  with pytest.raises(ckpt_lib.CheckpointMismatchError) as err:
    cap_job.train(_cap_cfg(views, clip_run[0], "--config.model.num_heads=2",
                           "--config.scst.steps=4"), cap_run[0], progress=False)
  msg = str(err.value)
  assert "captioner.num_heads is 4 there, 2 now" in msg and "\n" not in msg
  assert "Fix: resume with --config.model.num_heads=4 (the checkpoint's values)" in msg
  assert ckpt_lib.Checkpointer(cap_run[0]).latest_step() == 26


def test_captioner_nan_in_scst_stops_and_keeps_last_checkpoint(views, clip_run, cap_run):
  workdir, _ = cap_run
  good = ckpt_lib.Checkpointer(workdir).restore_raw(26)
  bad = _cap_cfg(views, clip_run[0], "--config.scst.steps=6", "--config.scst.lr=inf")
  with pytest.raises(FloatingPointError, match=r"(?s)at step 2[78].*NOT saved.*checkpoints/26"):
    cap_job.train(bad, workdir, progress=False)
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [12, 24, 26]
  for p, x in ck.restore_raw().items():
    np.testing.assert_array_equal(x, good[p])
  ck.close()


# -------------------------------------------------------------------------------- regions
def test_pooling_weights_by_hand():
  boxes = np.array([[[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.5, 0.5], [0.6, 0.6, 0.62, 0.62],
                     [0.0, 0.0, 1.0, 1.0]]], np.float32)
  valid = np.array([[True, True, True, False]])
  w = infer.pooling_weights(boxes, valid, 2)               # cells centred at .25, .75
  np.testing.assert_allclose(w[0, 0], [0.25] * 4)
  np.testing.assert_allclose(w[0, 1], [1, 0, 0, 0])          # top-left cell only
  np.testing.assert_allclose(w[0, 2], [0, 0, 0, 1])          # sliver: the cell under it
  np.testing.assert_allclose(w[0, 3], [0, 0, 0, 0])          # invalid slot


def test_instance_boxes_cover_the_listed_objects(views, clip_run):
  ds = data_lib.load_caption_folder(views["val"])
  boxes, valid = infer.instance_boxes(ds, max_objects=3)
  assert boxes.shape == (len(ds), 4, 4) and valid[:, 0].all()
  with open(os.path.join(views["val"], "captions.json")) as f:
    meta = json.load(f)["images"]
  n_obj = np.array([min(3, len(m["objects"])) for m in meta])
  assert (valid[:, 1:].sum(1) == n_obj).all()  # every listed instance re-found
  b = boxes[valid]
  assert (b[:, 0] < b[:, 2]).all() and (b[:, 1] < b[:, 3]).all()
  assert (b >= 0).all() and (b <= 1).all()


def test_model_config_compute_dtype():
  cfg = config_lib.load_config("configs/captioner/clip_tiny.py", [])
  assert cap_job.model_config(cfg, 100, 64).dtype == "bfloat16"    # the GPU configs
  cfg = config_lib.load_config("configs/captioner/tiny.py", [])
  assert cap_job.model_config(cfg, 100, 64).dtype == "float32"
  bad = config_lib.load_config("configs/captioner/tiny.py", ["--config.model.dtype=float16"])
  with pytest.raises(ValueError, match="model.dtype='float16'"):
    cap_job.model_config(bad, 100, 64)
