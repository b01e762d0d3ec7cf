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
