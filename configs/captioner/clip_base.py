"""Captioner Base (paper: 12 decoder layers, d 768, 12 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_base.py \
        --workdir runs/captioner-clip-base
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-base --split test --beam 3

configs/captioner/clip_tiny.py (same data, features, XE and SCST budgets) with
model.size="base".
Expected time: about 73 min of XE on one H100 (29.1 steps/s of 256, 7,440 captions/s, in
the training loop); SCST's time is not measured. Expected result: not measured at this
budget; 2,000 XE steps of 256 reach val CIDEr-D 1.24 and test CIDEr-D 134.2, BLEU-4 58.4
with beam 3, level with Small (benchmarks/README.md, "Table 2 of the paper on one GPU").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "clip_tiny.py")
  c.model.size = "base"
  return c.lock()
