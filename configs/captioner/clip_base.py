"""Captioner Base (paper: 12 decoder layers, d 768, 12 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_base.py \
        --workdir runs/captioner-clip-base
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-base --split test --beam 3

As configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="base". Expected time: not measured; a rough estimate is 3 h of XE on one
GPU. That is Small's full-run rate (clip_small.py) times the ratio of the two models' bench
training steps at B=256 on one H100 (7,611 / 17,569 captions/s, benchmarks/README.md).
SCST's time is not measured. Expected result: not measured (Base has not trained on the
224x224 views); at CPU scale (scripts/table2_cpu.sh, a third of the width) Base scored test
CIDEr-D 124.3 against Tiny's 136.7, which a larger budget may change.
"""
import os

from jaxplore.train.config import load_config_file


def _sibling(name):
  # Config files are loaded by path (not as a package), so load the sibling by path too.
  return load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), name))


def get_config():
  c = _sibling("clip_tiny.py")
  with c.unlocked():
    c.model.size = "base"
  return c.lock()
