"""Captioner Base (paper: 12 decoder layers, d 768, 12 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_base.py \
        --workdir runs/captioner-clip-base
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-base --split test --beam 3

As configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="base". Expected time: to be measured (one H100). Expected result: to be
measured — test CIDEr-D at or above the Tiny model's.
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
