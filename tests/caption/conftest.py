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
