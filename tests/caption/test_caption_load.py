"""Reading caption weights and data: never creates folders; every expected failure is one
line (a ValueError) naming the path and the fix. (Trained checkpoints: tests/train/
test_train_caption.py.)"""
import json
import os

import pytest

from jaxplore.caption import data as data_lib
from jaxplore.caption import load
from jaxplore.caption import tokenizer as tok_lib


def _one_line(err) -> str:
  msg = str(err)
  assert "\n" not in msg, msg
  return msg


@pytest.mark.parametrize("loader", [load.load_captioner, load.load_clip])
def test_reading_a_missing_or_empty_folder_creates_nothing(tmp_path, loader):
  missing = tmp_path / "no" / "such" / "run"
  with pytest.raises(load.WeightsError) as err:
    loader(str(missing))
  assert str(missing) in _one_line(err.value) and "Fix:" in str(err.value)
  assert not (tmp_path / "no").exists()
  empty = tmp_path / "empty"
  empty.mkdir()
  with pytest.raises(load.WeightsError, match="no checkpoint in .*Fix:"):
    loader(str(empty))
  assert os.listdir(empty) == []          # no checkpoints/ made in it
  assert isinstance(load.WeightsError("x"), ValueError)   # the CLI prints it as one line


def test_clip_workdir_of_resolves_relative_paths_and_names_the_fix(tmp_path):
  (tmp_path / "clip-run" / "checkpoints").mkdir(parents=True)
  cap = tmp_path / "cap-run"
  cap.mkdir()
  assert load.clip_workdir_of(str(cap), {"clip_workdir": "../clip-run"}) == str(
      tmp_path / "clip-run")
  # Absolute (sidecars of older runs) still works.
  assert load.clip_workdir_of(str(cap), {"clip_workdir": str(tmp_path / "clip-run")}) == str(
      tmp_path / "clip-run")
  # Shipped weights: their own clip/ wins over whatever the sidecar says.
  (cap / "clip" / "checkpoints").mkdir(parents=True)
  assert load.clip_workdir_of(str(cap), {"clip_workdir": "/gone"}) == str(cap / "clip")
  with pytest.raises(load.WeightsError, match=r"/gone.*does not exist.*Fix: move"):
    load.clip_workdir_of(str(tmp_path / "clip-run"), {"clip_workdir": "/gone"})


def test_tokenizer_errors_name_the_folder(tmp_path, tokenizer):
  with pytest.raises(tok_lib.TokenizerError, match=r"no tokenizer.json in .*Fix:"):
    tok_lib.load_tokenizer(str(tmp_path))
  tok_lib.save_tokenizer(tokenizer, str(tmp_path / "tok"))
  (tmp_path / "tok" / "tokenizer.json").write_text("{not json")
  with pytest.raises(tok_lib.TokenizerError) as err:
    tok_lib.load_tokenizer(str(tmp_path / "tok"))
  assert "damaged" in _one_line(err.value) and str(tmp_path / "tok") in str(err.value)
  assert isinstance(err.value, ValueError)


def test_caption_folder_errors(tmp_path, caption_folder):
  with pytest.raises(data_lib.CaptionFolderError) as err:
    data_lib.load_caption_folder(str(tmp_path))
  assert "no captions.json" in _one_line(err.value) and "jaxplore data views" in str(err.value)
  assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, ValueError)
  with pytest.raises(data_lib.CaptionFolderError, match="no such folder"):
    data_lib.load_caption_folder(str(tmp_path / "nope"))
  (tmp_path / "captions.json").write_text("[1, 2")
  with pytest.raises(data_lib.CaptionFolderError, match="is not JSON"):
    data_lib.load_caption_folder(str(tmp_path))
  (tmp_path / "captions.json").write_text(json.dumps({"images": []}))
  with pytest.raises(data_lib.CaptionFolderError, match="no 'images' and 'annotations'"):
    data_lib.load_caption_folder(str(tmp_path))
  with open(os.path.join(caption_folder, "captions.json")) as f:
    meta = json.load(f)
  broken = tmp_path / "broken"
  (broken / "images").mkdir(parents=True)
  (broken / "captions.json").write_text(json.dumps(meta))   # images not copied
  with pytest.raises(data_lib.CaptionFolderError, match=r"listed in .* but missing"):
    data_lib.load_caption_folder(str(broken))
