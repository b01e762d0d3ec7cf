"""Captioner Small (paper: 6 decoder layers, d 512, 8 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_small.py \
        --workdir runs/captioner-clip-small
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-small --split test --beam 3

configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="small".
Expected time: about 32 min of XE on one H100 (65.9 steps/s of 256, 16,870 captions/s, in
the training loop); SCST's time is not measured. Expected result: not measured at this
budget; 2,000 XE steps of 256 reach val CIDEr-D 1.31 and test CIDEr-D 139.3, BLEU-4 58.3
with beam 3 (benchmarks/README.md, "Table 2 of the paper on one GPU").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "clip_tiny.py")
  c.model.size = "small"
  return c.lock()
