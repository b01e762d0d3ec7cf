"""`jaxplore evaluate episodes` end to end on a tiny episode (1 apartment, 10 steps, a 32x32
camera): the per-episode JSON, the views, the table and its CSV rows."""
import csv
import json
import math

import numpy as np
import pytest

from jaxplore import cli
from jaxplore.eval import episode as episode_lib
from jaxplore.eval import episodes as ev
from jaxplore.eval import nouns as nouns_lib

# LOOSE: the verified speaker with its grounding and CLIP-S gates opened, so that it speaks
# in a 10-step episode of 32x32 views (the presets are tuned for 128x128 ones).
LOOSE = "verified:min_clip_s=0.0,max_ungrounded=9"
SPEAKERS = ("always", "depth:1.0", "activation:paper5.0", "novelty", "depth:100", "verified",
            LOOSE)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
  out = tmp_path_factory.mktemp("episodes")
  argv = ["evaluate", "episodes", "--episodes", "1", "--steps", "10", "--chunk", "5",
          "--camera-size", "32", "--caption-batch", "8", "--out", str(out / "run"),
          "--csv", str(out / "rows.csv"), "--throughput-csv", str(out / "speed.csv")]
  for s in SPEAKERS:
    argv += ["--speaker", s]
  assert cli.main(argv) == 0
  doc = json.loads((out / "run" / "episode_000.json").read_text())
  result = json.loads((out / "run" / "result.json").read_text())
  return out, doc, result


def test_writes_every_caption_with_its_step_view_nouns_and_clip_s(run):
  out, doc, _ = run
  assert doc["scene"] == "small/val/0" and doc["steps"] == 10
  always = doc["speakers"]["always"]["captions"]
  assert [c["step"] for c in always] == list(range(1, 11))
  views = np.load(out / "run" / doc["views"])
  # the views as the shipped captioner saw them: its 128 x 128 input (the camera here is 32)
  assert views["frames"].shape == (10, 128, 128, 3) and views["frames"].dtype == np.uint8
  assert list(views["steps"]) == list(range(1, 11))
  for c in always:
    assert views["steps"][c["view"]] == c["step"]
    assert c["text"].strip()
    assert c["nouns"] == list(nouns_lib.nouns(c["text"]).landmarks)
    assert 0.0 <= c["clip_s"] <= 2.5 and len(c["pose"]) == 3
  # One caption per view: every speaker's caption at a step is Always's caption there.
  by_step = {c["step"]: c for c in always}
  for spec in SPEAKERS[1:]:
    for c in doc["speakers"][spec]["captions"]:
      assert c["text"] == by_step[c["step"]]["text"] and c["view"] == by_step[c["step"]]["view"]
  # The episode's metrics are eval.episode's of its captions.
  m = doc["speakers"]["always"]["metrics"]
  caps = [episode_lib.Caption(step=c["step"], text=c["text"], nouns=c["nouns"],
                              relevant=c["relevant"], clip_s=c["clip_s"]) for c in always]
  ref = episode_lib.episode_metrics(episode_lib.Episode(
      steps=10, captions=caps, objects=doc["objects"], rooms=doc["rooms"],
      area_seen=doc["area_seen_fraction"]))
  for k in episode_lib.METRIC_KEYS:
    assert m[k] == pytest.approx(ref[k], abs=1e-4), k     # clip_s is stored rounded
  assert m["Loq"] == 1.0
  assert doc["area_seen_fraction"] == pytest.approx(
      doc["area_seen_m2"] / doc["apartment_area_m2"], rel=1e-3)


def test_activation_is_calibrated_on_the_same_episodes(run):
  _, doc, result = run
  # A >= 5.0 is the paper's Loq 51.13 % quantile of these 10 views: 5 of them reach it.
  m = doc["speakers"]["activation:paper5.0"]["metrics"]
  assert m["Loq"] == 0.5
  cal = result["calibration"]
  assert set(cal) == {"4.5", "5.0", "5.5"} and cal["4.5"] < cal["5.0"] < cal["5.5"]
  row = next(r for r in result["rows"] if r["speaker"] == "activation:paper5.0")
  assert row["resolved"].startswith("activation:") and "calibrated" in row["calibration"]


def test_an_episode_with_no_caption_gives_the_documented_values(run):
  _, doc, _ = run
  silent = doc["speakers"]["depth:100"]                 # no view is 100 m deep
  assert silent["captions"] == []
  m = silent["metrics"]
  assert {k: m[k] for k in ("Loq", "Cov", "Div", "CLIP-S", "IoU", "ED-S", "captions")} == {
      "Loq": 0.0, "Cov": 0.0, "Div": 0.0, "CLIP-S": 0.0, "IoU": 0.0, "ED-S": 0.0,
      "captions": 0}
  assert m["%AS"] == doc["area_seen_fraction"] > 0      # the area seen is still the episode's


def test_the_table_and_its_csv_rows(run, capsys):
  out, _, result = run
  table = (out / "run" / "table.txt").read_text()
  for label in ("always", "D >= 1.0", "A >= 5.0", "novelty", "D >= 100"):
    assert label in table
  assert "calibrated on these episodes' activations" in table
  assert "goal check: verified" in table
  assert f"{LOOSE}: 10.0 views proposed and drafted per episode" in table
  rows = list(csv.DictReader(open(out / "rows.csv")))
  assert [r["speaker"] for r in rows] == list(SPEAKERS)
  for r in rows:
    assert r["commit"] and r["command"].startswith("jaxplore evaluate episodes ")
    assert "--speaker=always" in r["command"] and r["device"].startswith("cpu")
    for k in ("Loq", "Cov", "Div", "CLIP-S", "ED-S"):
      assert math.isfinite(float(r[k]))
  speed = list(csv.DictReader(open(out / "speed.csv")))
  assert len(speed) == 1
  s = speed[0]
  assert float(s["episodes_per_s"]) > 0 and float(s["captions_per_s"]) > 0
  assert int(float(s["captions_decoded"])) == 10          # the union of the views, once
  assert int(float(s["captions_spoken"])) == sum(
      r["captions_per_episode"] for r in result["rows"])


def test_bad_input_is_a_clear_error(capsys):
  assert cli.main(["evaluate", "episodes", "--speaker", "depth:deep", "--steps", "5"]) == 2
  assert "expected a number" in capsys.readouterr().err
  assert cli.main(["evaluate", "episodes", "--episodes", "100000"]) == 2
  assert "apartments" in capsys.readouterr().err
  with pytest.raises(ValueError, match="--agent"):
    ev.make_agent("teleporter", None)


def test_live_captioner_activation_is_the_speakers_and_batches_are_padded():
  import jax
  import jax.numpy as jnp

  from jaxplore import speaker
  from jaxplore.caption import live
  cap = live.LiveCaptioner(live.resolve("auto"), batch=4)
  rng = np.random.default_rng(0)
  big = rng.integers(0, 256, (5, 96, 96, 3), dtype=np.uint8)
  frames = np.asarray(live.resize_frames(jnp.asarray(big), cap.image_size))
  assert frames.shape == (5, cap.image_size, cap.image_size, 3) and frames.dtype == np.uint8
  assert np.array_equal(np.asarray(live.resize_frames(jnp.asarray(frames), cap.image_size)),
                        frames)                                   # already at size: as is
  act = cap.activation(frames)                                    # batches of 4: 4 + 1 padded
  ref = jax.vmap(lambda f: speaker.activation_value(cap.clip.graphdef, cap.clip.state, f))(
      jnp.asarray(frames))
  np.testing.assert_allclose(act, np.asarray(ref), rtol=1e-5, atol=1e-6)
  one = np.concatenate([cap.encode(frames[i:i + 1]).embedding for i in range(5)])
  np.testing.assert_allclose(cap.encode(frames).embedding, one, rtol=1e-5, atol=1e-6)
  texts = cap.captions(cap.encode(frames).grid)
  assert len(texts) == 5 and texts == [cap.captions(cap.encode(frames[i:i + 1]).grid)[0]
                                       for i in range(5)]
  assert cap.captions(cap.encode(frames[:0]).grid) == [] and len(cap.clip_s(
      np.zeros((0, 32), np.float32), [])) == 0


def test_the_verified_speaker_speaks_checked_drafts_and_rescore_agrees(run):
  out, doc, result = run
  always = {c["step"]: c for c in doc["speakers"]["always"]["captions"]}
  loose = doc["speakers"][LOOSE]
  assert loose["metrics"]["drafts"] == 10            # every view proposed (gates off)
  said: set[str] = set()
  for c in loose["captions"]:                        # spoken = drafts naming something new
    assert c["text"] == always[c["step"]]["text"]
    assert set(c["nouns"]) - said
    said |= set(c["nouns"])
  # Every draft that named something new was spoken (CLIP-S and grounding gates are open).
  said, want = set(), []
  for step in sorted(always):
    if set(always[step]["nouns"]) - said:
      want.append(step)
      said |= set(always[step]["nouns"])
  assert [c["step"] for c in loose["captions"]] == want
  # rescore on the run folder reproduces the job's rows (same code path, no rollout), and
  # sweep_verified's grid point equals rescore's speaker.
  rows = {r["speaker"]: r for r in result["rows"]}
  again = {r["speaker"]: r for r in ev.rescore(str(out / "run"), list(SPEAKERS))}
  for spec in SPEAKERS:
    for k in episode_lib.METRIC_KEYS:
      assert again[spec][k] == pytest.approx(rows[spec][k], abs=1e-4), (spec, k)
  assert again[LOOSE]["drafts_per_episode"] == 10.0
  grid = ev.sweep_verified(str(out / "run"), {"min_clip_s": [0.0, 2.4], "max_ungrounded": [9]})
  assert sorted(g["min_clip_s"] for g in grid) == [0.0, 2.4]
  assert grid[0]["ED-S"] >= grid[1]["ED-S"]                  # best first
  point = next(g for g in grid if g["min_clip_s"] == 0.0)
  assert point["ED-S"] == pytest.approx(rows[LOOSE]["ED-S"], abs=1e-4)
  assert point["spec"] == rows[LOOSE]["resolved"]


def test_a_proposal_without_a_draft_is_refused():
  with pytest.raises(ValueError, match="proposed but not captioned"):
    ev.draft_inputs(np.array([[True, True]]), np.array([[0, -1]]), [["bed"]], np.array([1.0]))


def test_live_captioner_decodes_grounded_at_the_shipped_threshold():
  # The shipped weights name their grounded-decoding threshold (MANIFEST.json "grounded");
  # the live captioner (explore, evaluate episodes) decodes with it, so a caption names only
  # categories its CLIP's object head gives p >= threshold.
  import jax
  import jax.numpy as jnp

  from jaxplore.caption import describe, grounded, live
  from jaxplore.scenes import generate
  from jaxplore.sim.camera import CameraConfig
  from jaxplore.sim.render import render
  path = live.resolve("auto")
  t = live.manifest_grounded(path)
  assert 0 < t < 1
  cap = live.LiveCaptioner(path, batch=4)
  plain = live.LiveCaptioner(path, batch=4, grounded=0.0)
  assert cap.grounded == t and plain.grounded == 0.0
  scene = generate.generate_scene("small", "val", 0)
  cam = CameraConfig(width=cap.image_size, rows=cap.image_size)
  fn = jax.jit(render, static_argnums=2)
  starts = np.asarray(scene.start_pose)
  frames = np.stack([np.asarray(fn(scene, starts[k % len(starts)], cam)["rgb"])
                     for k in range(4)])
  grid = cap.encode(frames).grid
  probs = np.asarray(jax.jit(grounded.make_object_probabilities(cap.clip.graphdef))(
      (cap.clip.state,), jnp.asarray(grid)))
  ok = grounded.supported_sets(probs, t)
  texts = cap.captions(grid)
  assert len(texts) == 4
  for text, allowed in zip(texts, ok):
    assert describe.mentioned(text)[0] <= allowed, (text, allowed)
  with pytest.raises(ValueError, match="threshold in"):
    live.LiveCaptioner(path, batch=4, grounded=1.5)
