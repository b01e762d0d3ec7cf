"""Captioner Base (paper: 12 decoder layers, d 768, 12 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_base.py \
        --workdir runs/captioner-clip-base
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-base --split test --beam 3

As configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="base". Expected time: this budget has not run. The scaled run of
benchmarks/README.md ("Table 2 of the paper on one GPU") trained 29.1 steps/s of 256 on one
H100 (aea2234, steady rate, compile apart), 7,440 captions/s, so 30,000 XE steps of 1,080
are about 73 min; SCST's time is not measured. Expected result: not measured at this budget;
that scaled run (2,000 XE steps of 256, no SCST) reached val CIDEr-D 1.24 and test CIDEr-D
134.2, BLEU-4 58.4 (beam 3), level with Small's 139.3 / 58.3 at the same budget.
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
