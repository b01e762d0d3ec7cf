"""Tokenizer: training, save/load round trip, encode→decode, the size check."""
import numpy as np
import pytest

from jaxplore.caption import data, tokenizer as tok_lib


def test_folder_loads(caption_folder, captions):
  ds = data.load_caption_folder(caption_folder)
  assert len(ds) == 3 and ds.captions == captions
  ims = data.load_images(ds.image_paths, size=16)
  assert ims.shape == (3, 16, 16, 3) and ims.dtype == np.float32


def test_round_trip(tokenizer, tmp_path):
  tok_lib.save_tokenizer(tokenizer, str(tmp_path))
  tok = tok_lib.load_tokenizer(str(tmp_path))
  assert len(tok) == len(tokenizer)
  caps = ["A Red Sofa in a living room", "the kitchen has two chairs"]
  ids = tok_lib.encode_captions(tok, caps, max_len=16)
  assert ids.dtype == np.int32 and ids.shape == (2, 16)
  assert (ids[:, 0] == tok_lib.BOS_ID).all()
  assert tok_lib.decode_ids(tok, ids) == [c.lower() for c in caps]
  # Truncation keeps an [EOS] as the last real token.
  short = tok_lib.encode_captions(tok, caps, max_len=4)
  assert (short[:, -1] == tok_lib.EOS_ID).all()


def test_bad_folder_and_size_check(tmp_path, tokenizer):
  with pytest.raises(tok_lib.TokenizerError, match="no tokenizer.json"):
    tok_lib.load_tokenizer(str(tmp_path))
  with pytest.raises(tok_lib.TokenizerError, match="only"):
    tok_lib.check_tokenizer(tokenizer, min_size=10_000)
