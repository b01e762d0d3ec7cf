"""Captioner Small (paper: 6 decoder layers, d 512, 8 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_small.py \
        --workdir runs/captioner-clip-small
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-small --split test --beam 3

As configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="small". Expected time: this budget has not run. The scaled run of
benchmarks/README.md ("Table 2 of the paper on one GPU") trained 65.9 steps/s of 256 on one
H100 (aea2234, steady rate, compile apart), 16,870 captions/s, so 30,000 XE steps of 1,080
are about 32 min; SCST's time is not measured. Expected result: not measured at this budget;
the H100 scaled run (2,000 XE steps of 256, no SCST) reached val CIDEr-D 1.31 and test
CIDEr-D 139.3, BLEU-4 58.3 (beam 3).
"""
import os

from jaxplore.train.config import load_config_file


def _sibling(name):
  # Config files are loaded by path (not as a package), so load the sibling by path too.
  return load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), name))


def get_config():
  c = _sibling("clip_tiny.py")
  with c.unlocked():
    c.model.size = "small"
  return c.lock()
