"""Described views: captions true to the view's ground truth, COCO layout, determinism."""
import filecmp
import json
import os
import re

import numpy as np
import pytest

from jaxplore.caption import data, describe, tokenizer as tok_lib, views
from jaxplore.scenes import catalog, generate, types

# Tiny: 64x64 images, 3 views per apartment, 2 apartments; the renders compile once per size.
COUNT = 6
CFG = views.ViewsConfig(size=64, views_per_scene=3, candidates=3, screen_size=16)


def _make(root, seed=0, split="train"):
  return views.generate_views(split, COUNT, str(root), family="small", size=64, seed=seed,
                              config=CFG)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
  return _make(tmp_path_factory.mktemp("views"))


@pytest.fixture(scope="module")
def meta(folder):
  with open(os.path.join(folder, "captions.json")) as f:
    return json.load(f)


def test_layout_loads(folder, meta):
  ds = data.load_caption_folder(folder)
  assert len(ds) == COUNT and all(len(c) == 5 for c in ds.captions)
  ims = data.load_images(ds.image_paths, size=64, normalize=False)
  assert ims.shape == (COUNT, 64, 64, 3) and ims.std() > 0.01
  im = meta["images"][0]
  assert {"scene", "pose", "room", "objects"} <= set(im)
  assert meta["info"]["split"] == "train" and meta["info"]["config"]["size"] == 64


def test_captions_are_coco_like(folder):
  for caps in data.load_caption_folder(folder).captions:
    assert len(set(caps)) >= 3  # varied phrasings
    for c in caps:
      assert describe.MIN_WORDS <= len(c.split()) <= describe.MAX_WORDS, c
      assert c == c.lower() == c.strip() and "  " not in c


def test_captions_name_only_what_is_in_view(folder, meta):
  ds = data.load_caption_folder(folder)
  by_id = {im["id"]: im for im in meta["images"]}
  seen_any = False
  for iid, caps in zip(ds.image_ids, ds.captions):
    im = by_id[iid]
    visible = {o["category"] for o in im["objects"]}
    seen_any |= bool(visible)
    canonical = set()
    for c in caps:
      objs, rooms = describe.mentioned(c)
      assert objs <= visible, (c, visible)
      assert rooms <= ({im["room"]} if im["room"] else set()), (c, im["room"])
      canonical |= {o for o in objs
                    if re.search(rf"\b({o}|{describe.plural(o)})\b", c)}
    # Every category any caption names appears by its catalog name in the set.
    assert set().union(*(describe.mentioned(c)[0] for c in caps)) <= canonical
  assert seen_any, "no view saw an object: pose screening is broken"


def test_metadata_is_ground_truth(meta):
  from jaxplore.scenes import raster
  first = meta["images"][:CFG.views_per_scene]  # the views of the first apartment
  family, split, index = first[0]["scene"].split("/")
  scene = generate.generate_scene(family, split, int(index))
  dist = raster.clearance(np.asarray(scene.occupancy))
  for im in first:
    x, y, _ = im["pose"]
    assert views.room_at(scene, np.array(im["pose"])) == im["room"]
    # The robot's pose keeps the clearance from every obstacle cell.
    assert dist[int(y / types.CELL_SIZE), int(x / types.CELL_SIZE)] >= CFG.clearance
  for im in meta["images"]:
    fractions = [o["fraction"] for o in im["objects"]]
    assert fractions == sorted(fractions, reverse=True)
    for o in im["objects"]:
      assert o["fraction"] >= CFG.min_fraction and o["colour"] in describe.COLOURS
      assert o["size"] in (None, "small", "large")


def test_deterministic_and_seeded(folder, tmp_path):
  again = _make(tmp_path / "again")
  with open(os.path.join(folder, "captions.json")) as f, \
       open(os.path.join(again, "captions.json")) as g:
    assert f.read() == g.read()
  names = sorted(os.listdir(os.path.join(folder, "images")))
  match, mismatch, errors = filecmp.cmpfiles(os.path.join(folder, "images"),
                                             os.path.join(again, "images"), names,
                                             shallow=False)
  assert len(match) == COUNT and not mismatch and not errors
  other = _make(tmp_path / "other", seed=1)
  a, b = data.load_caption_folder(folder), data.load_caption_folder(other)
  assert a.captions != b.captions
  # View k depends on (split, seed, k) only: a shorter run is a prefix.
  short = views.generate_views("train", 4, str(tmp_path / "short"), size=64, config=CFG)
  assert data.load_caption_folder(short).captions == a.captions[:4]


def test_shards_merge_to_the_one_process_folder(folder, tmp_path):
  # What `--workers N` runs: each shard writes its chunks, merge_shards joins them.
  out = str(tmp_path / "sharded")
  for i in range(2):
    views.generate_views("train", COUNT, out, family="small", size=64, config=CFG,
                         shard=(i, 2))
  views.merge_shards(out, 2)
  with open(os.path.join(folder, "captions.json")) as f, \
       open(os.path.join(out, "captions.json")) as g:
    assert json.load(f) == json.load(g)
  assert sorted(os.listdir(out)) == ["captions.json", "images"]
  with pytest.raises(ValueError, match="workers"):
    views.generate_views("train", 1, out, workers=0)


def test_workers_write_the_one_process_folder(folder, tmp_path):
  # workers > 1: spawned processes, one shard each (no `python -m jaxplore.cli`), merged.
  out = views.generate_views("train", COUNT, str(tmp_path / "workers"), family="small",
                             size=64, config=CFG, workers=2)
  with open(os.path.join(folder, "captions.json")) as f, \
       open(os.path.join(out, "captions.json")) as g:
    assert f.read() == g.read()
  names = sorted(os.listdir(os.path.join(folder, "images")))
  match, mismatch, errors = filecmp.cmpfiles(os.path.join(folder, "images"),
                                             os.path.join(out, "images"), names, shallow=False)
  assert len(match) == COUNT and not mismatch and not errors


def test_tokenizer_round_trips(folder):
  caps = [c for cs in data.load_caption_folder(folder).captions for c in cs]
  tok = tok_lib.train_tokenizer(caps, vocab_size=500)
  ids = tok_lib.encode_captions(tok, caps, max_len=40)
  assert tok_lib.decode_ids(tok, ids) == caps


def test_describe_grammar():
  facts = describe.ViewFacts("bedroom", (
      describe.ObjectFact("bed", 1, "white", "large", 0.3),
      describe.ObjectFact("nightstand", 2, "brown", None, 0.05)), {(1, 0): "next to"})
  caps = describe.describe(facts, np.random.default_rng(0))
  assert caps[0] == "a view of a bedroom with a large white bed and two brown nightstands"
  assert caps == describe.describe(facts, np.random.default_rng(0))
  empty = describe.describe(describe.ViewFacts(None), np.random.default_rng(0))
  assert all(describe.mentioned(c) == (set(), set()) for c in empty)
  assert describe.colour_names(np.array([[0.95, 0.95, 0.95], [0.05, 0.05, 0.05],
                                         [0.55, 0.38, 0.24], [0.25, 0.5, 0.2]])) == [
      "white", "black", "brown", "green"]
  assert describe.mentioned("a bedside table next to a sofa in the hallway") == (
      {"nightstand", "couch"}, {"corridor"})
  assert describe.plural("bookshelf") == "bookshelves" and describe.plural("couch") == "couches"
  # Every synonym resolves to its own category only.
  for name, syns in describe.SYNONYMS.items():
    for s in syns:
      assert describe.mentioned(f"a {s}")[0] == {name}, s
  assert set(describe.OBJECT_NAMES) == set(catalog.CATEGORY_NAMES[types.FIRST_OBJECT_CATEGORY:])


def test_bad_input():
  with pytest.raises(ValueError, match="count"):
    views.generate_views("train", 0, "/nonexistent")
  with pytest.raises(ValueError, match="split"):
    views.generate_views("dev", 1, "/nonexistent")
  with pytest.raises(ValueError, match="size"):
    views.ViewsConfig(size=4)


def test_seeds_start_at_spread_apartments():
  # The golden-ratio offsets: seed 0 keeps apartment 0; seeds 1 and 2 of a 100-apartment
  # split start at 61 and 23 (a stride of 101 wrapped to 1: 15 of 16 apartments shared).
  assert [views.scene_offset(s, 100) for s in range(4)] == [0, 61, 23, 85]
  for n in (100, 1000, 37):
    starts = [views.scene_offset(s, n) for s in range(6)]
    for s in range(6):
      for t in range(s + 1, min(s + 4, 6)):
        gap = abs(starts[s] - starts[t])
        assert min(gap, n - gap) >= int(0.14 * n), (n, s, t, starts)


def test_different_seeds_show_different_apartments(tmp_path):
  cfg = views.ViewsConfig(size=64, views_per_scene=1, candidates=1, screen_size=16)
  seen = []
  for seed in (0, 1, 2):
    out = views.generate_views("val", 3, str(tmp_path / f"s{seed}"), size=64, seed=seed,
                               config=cfg)
    with open(os.path.join(out, "captions.json")) as f:
      seen.append({im["scene"] for im in json.load(f)["images"]})
  assert seen[0] == {"small/val/0", "small/val/1", "small/val/2"}
  assert not (seen[0] & seen[1] or seen[0] & seen[2] or seen[1] & seen[2]), seen


def test_generate_many_combine_and_both_families(folder, tmp_path):
  # One pool for several folders writes each as generate_views does; a deadline keeps the
  # shards done of optional folders; the union of both families interleaves them.
  specs = [views.FolderSpec("train", COUNT, str(tmp_path / "a"), "small", 64, 0, CFG),
           views.FolderSpec("train", COUNT, str(tmp_path / "b"), "small", 64, 0, CFG,
                            shards=2, required=False)]
  import time
  a, b = views.generate_many(specs, workers=2, deadline=time.monotonic() + 1e6)
  for out in (a, b):
    with open(os.path.join(folder, "captions.json")) as f, \
         open(os.path.join(out, "captions.json")) as g:
      assert json.load(f)["images"] == json.load(g)["images"]
  late = views.generate_many([views.FolderSpec(
      "train", COUNT, str(tmp_path / "c"), "small", 64, 0, CFG, shards=2, required=False)],
      workers=2, deadline=time.monotonic() - 1.0)[0]
  # Past the deadline no optional shard starts except those already running: fewer views,
  # each one the same view the full run has under its id.
  with open(os.path.join(late, "captions.json")) as f:
    cut = json.load(f)
  with open(os.path.join(folder, "captions.json")) as f:
    full = {im["id"]: im for im in json.load(f)["images"]}
  assert len(cut["images"]) <= COUNT and all(full[im["id"]] == im for im in cut["images"])
  with pytest.raises(ValueError, match="no captions.shard"):
    views.merge_shards(str(tmp_path / "empty"), 2, missing_ok=True)
  both = views.ensure_views(str(tmp_path / "both"), "val", 4, "both", 64, 0, 2)
  assert len(both) == 4
  with open(os.path.join(tmp_path / "both", "captions.json")) as f:
    meta = json.load(f)
  assert [im["scene"].split("/")[0] for im in meta["images"]] == ["small", "large"] * 2
  assert [im["id"] for im in meta["images"]] == [0, 1, 2, 3]
  assert sorted({a["image_id"] for a in meta["annotations"]}) == [0, 1, 2, 3]
  small = data.load_caption_folder(str(tmp_path / "both" / "parts" / "small"))
  assert both.captions[0] == small.captions[0] and both.captions[2] == small.captions[1]
  with pytest.raises(ValueError, match="data.family='tiny'"):
    views.ensure_views(str(tmp_path / "x"), "val", 4, "tiny", 64, 0)
