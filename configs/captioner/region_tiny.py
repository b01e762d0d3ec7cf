"""Tiny region-based captioner (CPU smoke run): CLIP tokens pooled in true instance boxes.

    jaxplore train captioner --config configs/captioner/region_tiny.py \
        --workdir runs/captioner-region-tiny

configs/captioner/tiny.py with features="region": each view's regions are the whole image
plus up to 4 visible instances, their boxes re-rendered from the scene and pose in
captions.json (`jaxplore.caption.infer.instance_boxes`).
Expected time: under a minute on 2 CPU cores. Expected result: the XE loss falls; metrics
are not meaningful at this size.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "tiny.py")
  c.features = "region"
  return c.lock()
