"""Tiny region-based captioner (CPU smoke run): CLIP tokens pooled in true instance boxes.

    jaxplore train captioner --config configs/captioner/region_tiny.py \
        --workdir runs/captioner-region-tiny

As configs/captioner/tiny.py with features="region": each view's regions are the whole
image plus up to 4 visible instances, their boxes re-rendered from the scene and pose in
captions.json (`jaxplore.train.captioner.instance_boxes`). Expected time: under a minute on
2 CPU cores. Expected result: the XE loss falls; metrics are not meaningful at this size.
"""
import importlib.util
import os


def _sibling(name):
  # Config files are loaded by path (not as a package), so import the sibling by path too.
  spec = importlib.util.spec_from_file_location(
      f"_captioner_{name}", os.path.join(os.path.dirname(os.path.abspath(__file__)), name))
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod


def get_config():
  c = _sibling("tiny.py").get_config()
  with c.unlocked():
    c.features = "region"
  return c.lock()
