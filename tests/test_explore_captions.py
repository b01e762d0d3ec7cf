"""`jaxplore explore` captions its view with a trained captioner and shows it in the report."""
import json

import pytest

from jaxplore import cli
from jaxplore.train import captioner as captioner_job
from jaxplore.train import clip as clip_job
from jaxplore.train import config as config_lib


@pytest.fixture(scope="module")
def tiny_captioner(tmp_path_factory):
  root = tmp_path_factory.mktemp("cap")
  clip_dir, cap_dir = str(root / "clip"), str(root / "captioner")
  data = [f"--config.data.train_dir={root}/train", f"--config.data.val_dir={root}/val"]
  clip_cfg = config_lib.load_config("configs/clip/tiny.py", data + ["--config.total_steps=4"])
  clip_job.train(clip_cfg, clip_dir, progress=False)
  cap_cfg = config_lib.load_config("configs/captioner/tiny.py", data + [
      f"--config.clip_workdir={clip_dir}", "--config.scst.steps=0"])
  captioner_job.train(cap_cfg, cap_dir, progress=False)
  return cap_dir


def test_explore_prints_and_reports_captions(tiny_captioner, tmp_path, capsys):
  out = tmp_path / "run"
  assert cli.main(["explore", "--steps", "50", "--mapper-checkpoint", "none",
                   "--captioner-checkpoint", tiny_captioner, "--out", str(out)]) == 0
  printed = capsys.readouterr()
  summary = json.loads((out / "episode.json").read_text())
  steps = [c["step"] for c in summary["captions"]]
  assert steps == [0, 25, 50]
  for c in summary["captions"]:
    assert c["caption"].strip()
    assert f"step {c['step']}: {c['caption']}" in printed.out + printed.err
  html = (out / "report.html").read_text()
  assert summary["captions"][-1]["caption"] in html


def test_missing_captioner_is_a_clear_error(tmp_path, capsys):
  assert cli.main(["explore", "--steps", "5", "--captioner-checkpoint", str(tmp_path / "nope"),
                   "--out", str(tmp_path / "x")]) == 2
  assert "no checkpoints/ folder" in capsys.readouterr().err
