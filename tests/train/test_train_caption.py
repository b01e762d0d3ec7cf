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
# The captioner that looks at tiny scale: its SCST steps use the grounding reward.
CAP_TINY = "configs/captioner/look_tiny.py"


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
      f"--config.data.val_dir={views['val']}", "--config.data.family=small",
      "--config.scst.steps=2", *extra])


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
  # Validation scores grounding too (the views' ground truth).
  assert all(0.0 <= r["val/recall"] <= 1.0 and 0.0 <= r["val/chair_s"] <= 1.0
             for r in rows if "val/cider_d" in r)
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [12, 24, 26]
  assert ck.read_sidecar(24)["phase"] == "xe" and ck.read_sidecar(26)["phase"] == "scst"
  side = ck.read_sidecar(26)
  # The grounding-aware SCST reward of look_tiny.py; the CLIP named relative to this run.
  assert side["scst"]["recall_weight"] == 0.5 and side["scst"]["hallucination_weight"] == 0.5
  assert not os.path.isabs(side["clip_workdir"]) and side["clip_workdir"].startswith("..")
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
  # Grounding: the block is what eval.grounding gives on the rows' own captions and truth.
  from jaxplore.eval import grounding
  block = result["grounding"]
  assert block["computed"] and "grounding" in printed and "blind" in printed
  rows = result["captions"]
  truths = [grounding.ViewTruth(frozenset(r["visible"]), frozenset(r["relevant"]), r["room"],
                                r["scene"]) for r in rows]
  assert grounding.grounding_metrics([r["caption"] for r in rows], truths,
                                     block["matcher"]) == block["captions"]
  assert block["references"]["CHAIRs"] == 0.0
  assert block["CLIP-S margin"] == pytest.approx(block["CLIP-S"] - block["CLIP-S other view"])
  assert block["CLIP-S"] == pytest.approx(m["CLIP-S"])
  assert all(set(r["hallucinated"]) <= set(r["mentioned"]) for r in rows)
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


# ------------------------------------------------------------------ levers of the CLIP
def test_view_labels_room_pools_and_hard_negative_batches(views, clip_run):
  import jax
  ds = data_lib.load_caption_folder(views["train"])
  objects, rooms = clip_job.view_labels(ds)
  with open(os.path.join(views["train"], "captions.json")) as f:
    meta = json.load(f)["images"]
  from jaxplore.scenes import catalog
  names = [o.name for o in catalog.OBJECTS]
  for r, im in enumerate(meta):
    assert {names[k] for k in np.flatnonzero(objects[r])} == {o["category"]
                                                               for o in im["objects"]}
    assert rooms[r] == (catalog.ROOM_ID[im["room"]] if im["room"] else -1)
  pool, count = clip_job.room_pools(np.array([2, 0, 2, -1, 2, 0], np.int32))
  assert pool.shape == (len(catalog.ROOM_TYPES) + 1, 3)
  assert list(pool[2]) == [0, 2, 4] and list(pool[0][:2]) == [1, 5] and count[-1] == 1
  # A batch of 4 groups of 2: each group one room type, its views distinct.
  fake = np.repeat(np.arange(4), 5).astype(np.int32)            # 20 views, 4 room types
  pool, count = clip_job.room_pools(fake)
  draw = jax.jit(clip_job.sample_batch, static_argnums=(1, 2, 3))
  for seed in range(5):
    idx = np.asarray(draw(jax.random.key(seed), 20, 8, 2, pool, count)).reshape(4, 2)
    for g in idx:
      assert fake[g[0]] == fake[g[1]] and g[0] != g[1]
  uniform = np.asarray(clip_job.sample_batch(jax.random.key(0), 20, 8, 0))
  assert len(set(uniform.tolist())) == 8


def test_clip_with_supervision_and_hard_negatives_trains(views, tmp_path):
  # configs/clip/look_tiny.py at the fixture's data and tiny widths: the head is trained and
  # validated, and its sizes are in the sidecar (so load_clip rebuilds it).
  cfg = config_lib.load_config("configs/clip/look_tiny.py", [
      f"--config.data.train_dir={views['train']}", f"--config.data.val_dir={views['val']}",
      "--config.data.family=small", "--config.total_steps=4", "--config.log_every=4",
      "--config.eval_every=4", "--config.checkpoint_every=4", "--config.tensorboard=False",
      "--config.hard_negatives=2", "--config.model.vision.hidden_size=32",
      "--config.model.vision.intermediate_size=64", "--config.model.vision.num_layers=1",
      "--config.model.text.hidden_size=32", "--config.model.text.intermediate_size=64",
      "--config.model.text.num_layers=1", "--config.model.projection_dim=16"])
  summary = clip_job.train(cfg, str(tmp_path / "clip"), progress=False)
  for k in ("train/contrastive", "train/objects", "train/rooms"):
    assert np.isfinite(summary[k]) and summary[k] > 0, k
  for k in ("val/object_precision", "val/object_recall", "val/room_accuracy"):
    assert 0.0 <= summary[k] <= 1.0, k
  loaded = load_clip(str(tmp_path / "clip"))
  assert loaded.config.object_classes == 30 and loaded.config.room_classes == 7
  with pytest.raises(ValueError, match="hard_negatives=3 must be 0"):
    clip_job.train(config_lib.load_config("configs/clip/look_tiny.py", [
        "--config.hard_negatives=3"]), str(tmp_path / "bad"), progress=False)


# ------------------------------------------------ moved runs and shipped weights (issue 19)
def _ship_module():
  import importlib.util
  path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(
      __file__)))), "scripts", "ship_captioner.py")   # the repo's, from any cwd
  spec = importlib.util.spec_from_file_location("ship_captioner", path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod


def test_moved_runs_and_shipped_weights_work_from_anywhere(views, clip_run, cap_run, tmp_path,
                                                          monkeypatch, capsys):
  import shutil
  from jaxplore import cli
  from jaxplore.caption import live
  from jaxplore.caption.load import clip_workdir_of, load_captioner
  repo = os.getcwd()
  # A training pair moved together (the sidecar names its CLIP relative to itself).
  moved = tmp_path / "moved"
  for src in (clip_run[0], cap_run[0]):
    shutil.copytree(src, moved / os.path.basename(src))
  cap_dir = str(moved / os.path.basename(cap_run[0]))
  elsewhere = tmp_path / "elsewhere"
  elsewhere.mkdir()
  monkeypatch.chdir(elsewhere)
  assert clip_workdir_of(cap_dir, load_captioner(cap_dir).sidecar) == str(
      moved / os.path.basename(clip_run[0]))
  # Shipped: parameters only, its CLIP inside, loads from another folder and cwd.
  ship = _ship_module()
  manifest = ship.ship(cap_dir, clip_workdir_of(cap_dir, load_captioner(cap_dir).sidecar),
                       str(tmp_path / "ship" / "captioner"), "test", "cpu")
  assert manifest["captioner_step"] == 26 and manifest["phase"] == "scst"
  raw = ckpt_lib.Checkpointer(str(tmp_path / "ship" / "captioner"), create=False).restore_raw()
  assert raw and all(p.startswith("params/") for p in raw)      # no optimiser state
  parts = ship.pack(str(tmp_path / "ship" / "captioner"), str(tmp_path / "out" / "c.tar"))
  assert all(os.path.getsize(p) <= ship.PART_BYTES for p in parts)
  installed = ship.unpack(str(tmp_path / "out"), str(tmp_path / "clone" / "weights" / "cap"))
  shutil.rmtree(tmp_path / "ship")
  shutil.rmtree(moved)                                 # nothing outside the folder is needed
  monkeypatch.chdir(tmp_path)
  cap = live.LiveCaptioner(os.path.relpath(installed), batch=2)
  assert cap.trained_size == cap.image_size == 64
  assert cap.resolution_note(64) is None and "resized to 64x64" in cap.resolution_note(128)
  assert len(cap(np.zeros((3, 128, 128, 3), np.uint8))) == 3
  assert ckpt_lib.files_over_limit(installed) == []
  rc = cli.main(["evaluate", "captioner", "--checkpoint", os.path.relpath(installed),
                 "--no-coco", "--split", "val", "--data", views["val"], "--max-images", "4",
                 "--beam", "1"])
  assert rc == 0 and "grounding" in capsys.readouterr().out
  refreshed = ship.refresh(installed, installed)            # the eval just written there
  assert any(k.startswith("eval-val") for k in refreshed["captioner_eval"])
  with open(os.path.join(installed, "README.md")) as f:
    assert "eval-val-beam1-nococo" in f.read()
  monkeypatch.chdir(repo)


def test_cli_reports_every_broken_weight_or_data_in_one_line(views, cap_run, tmp_path, capsys):
  import shutil
  from jaxplore import cli
  from jaxplore.caption import tokenizer as tok_lib
  src = cap_run[0]

  def copy(name):
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst

  step_dir = lambda d: d / "checkpoints" / "26"                       # noqa: E731
  cases = {}
  cases["missing"] = tmp_path / "no-such-run"
  (tmp_path / "empty").mkdir()
  cases["empty"] = tmp_path / "empty"
  d = copy("sidecar")
  meta = step_dir(d) / "sidecar" / "metadata"
  side = json.loads(meta.read_text())
  del side["tokenizer"]
  meta.write_text(json.dumps(side))
  cases["sidecar"] = d
  d = copy("notok")
  shutil.rmtree(d / "tokenizer")
  cases["notok"] = d
  d = copy("badtok")
  (d / "tokenizer" / "tokenizer.json").write_text("{")
  cases["badtok"] = d
  d = copy("sizetok")
  shutil.rmtree(d / "tokenizer")
  caps = [c for cs in data_lib.load_caption_folder(views["val"]).captions[:2] for c in cs]
  tok_lib.save_tokenizer(tok_lib.train_tokenizer(caps, 60), str(d / "tokenizer"))
  cases["sizetok"] = d
  d = copy("damaged")
  for root, _, files in os.walk(step_dir(d) / "state"):
    for f in files:
      if f != "commit_success.txt":
        with open(os.path.join(root, f), "r+b") as fh:
          fh.truncate(7)
  cases["damaged"] = d
  d = copy("noclip")
  side = json.loads((step_dir(d) / "sidecar" / "metadata").read_text())
  (step_dir(d) / "sidecar" / "metadata").write_text(json.dumps(dict(side, clip_workdir="../x")))
  cases["noclip"] = d
  expect = {"missing": "no such folder", "empty": "no checkpoint", "sidecar": "lacks 'tokenizer'",
            "notok": "no tokenizer.json", "badtok": "damaged", "sizetok": "vocabulary",
            "damaged": "damaged", "noclip": "does not exist"}
  for name, path in cases.items():
    rc = cli.main(["evaluate", "captioner", "--checkpoint", str(path), "--no-coco",
                   "--data", views["val"], "--max-images", "2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2, (name, err)
    assert len(err.splitlines()) == 1 and expect[name] in err and "Fix" in err, (name, err)
    assert str(tmp_path) in err, (name, err)
  assert not (tmp_path / "no-such-run").exists() and os.listdir(tmp_path / "empty") == []
  # A data folder without captions.json.
  (tmp_path / "nodata").mkdir()
  rc = cli.main(["evaluate", "captioner", "--checkpoint", src, "--no-coco",
                 "--data", str(tmp_path / "nodata")])
  err = capsys.readouterr().err.strip()
  assert rc == 2 and len(err.splitlines()) == 1 and "no captions.json" in err, err
  assert "jaxplore data views" in err
