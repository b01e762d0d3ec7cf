"""Tiny region-based captioner (CPU smoke run): CLIP tokens pooled in true instance boxes.

    jaxplore train captioner --config configs/captioner/region_tiny.py \
        --workdir runs/captioner-region-tiny

As configs/captioner/tiny.py with features="region": each view's regions are the whole
image plus up to 4 visible instances, their boxes re-rendered from the scene and pose in
captions.json (`jaxplore.train.captioner.instance_boxes`). Expected time: under a minute on
2 CPU cores. Expected result: the XE loss falls; metrics are not meaningful at this size.
"""
import os

from jaxplore.train.config import load_config_file


def _sibling(name):
  # Config files are loaded by path (not as a package), so load the sibling by path too.
  return load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), name))


def get_config():
  c = _sibling("tiny.py")
  with c.unlocked():
    c.features = "region"
  return c.lock()
