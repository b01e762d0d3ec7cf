"""Shared fixtures for the caption tests: a tiny synthetic COCO-format folder."""
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

CAPTIONS = [
    ["a red sofa in a living room", "a living room with a red sofa",
     "the red sofa is next to a lamp", "a sofa and a lamp", "a small living room"],
    ["a kitchen with a white table", "a white table in the kitchen",
     "the kitchen has two chairs", "a table and chairs", "a bright kitchen"],
    ["a bed in a bedroom", "a bedroom with a large bed", "the bed is near a window",
     "a bedroom and a window", "a bed with white sheets"],
]


@pytest.fixture(scope="session")
def captions():
  return CAPTIONS


@pytest.fixture(scope="session")
def caption_folder(tmp_path_factory):
  from jaxplore.caption import data

  root = str(tmp_path_factory.mktemp("coco"))
  rng = np.random.default_rng(0)
  images = rng.integers(0, 256, size=(len(CAPTIONS), 32, 32, 3), dtype=np.uint8)
  data.write_caption_folder(root, images, CAPTIONS)
  return root


@pytest.fixture(scope="session")
def tokenizer(caption_folder):
  from jaxplore.caption import data, tokenizer as tok_lib

  ds = data.load_caption_folder(caption_folder)
  return tok_lib.train_tokenizer([c for caps in ds.captions for c in caps], vocab_size=300)


@pytest.fixture(scope="session")
def views_folder(tmp_path_factory):
  """A tiny described-views folder (6 views of 2 small train apartments, 64x64; the
  settings of test_views.py, so the renders compile once per session)."""
  from jaxplore.caption import views

  cfg = views.ViewsConfig(size=64, views_per_scene=3, candidates=3, screen_size=16)
  return views.generate_views("train", 6, str(tmp_path_factory.mktemp("views")),
                              family="small", size=64, seed=0, config=cfg)
