"""Tiny captioner run for CPU tests and smoke runs (64x64 views, a 32-wide captioner).

    jaxplore train clip --config configs/clip/tiny.py --workdir runs/clip-tiny
    jaxplore train captioner --config configs/captioner/tiny.py --workdir runs/captioner-tiny
    jaxplore evaluate captioner --checkpoint runs/captioner-tiny --split test

configs/captioner/clip_tiny.py scaled down: the tiny CLIP (`clip_workdir`) and its 64x64
views (data/views-tiny/), a 2-layer 32-wide captioner, 24 XE steps of 32 pairs, SCST off
(scst.steps = 0; the tests run 2 steps of it with --config.scst.steps=2).
Expected time: under a minute on 2 CPU cores, most of it compilation (XE scan, greedy
decode, the SCST sampler and update). Expected result: the XE loss falls from ~log(vocab)
over the 24 steps; val CIDEr-D is small: the run exercises the job, not the model.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "clip_tiny.py")
  c.clip_workdir = "runs/clip-tiny"
  c.feature_chunk = 16         # images per CLIP call when precomputing features
  c.batch_size = 32            # XE (image, reference) pairs per step
  c.log_every = 4              # XE steps per jitted call; SCST steps per log row
  c.eval_every = 12
  c.checkpoint_every = 12

  c.data.size = 64
  c.data.train_dir = "data/views-tiny/train"
  c.data.val_dir = "data/views-tiny/val"
  c.data.test_dir = "data/views-tiny/test"
  c.data.train_count = 32
  c.data.val_count = 16
  c.data.test_count = 16

  c.region.max_objects = 4     # regions = whole image + up to 4 visible instances

  c.model.d_model = 32         # non-zero: overrides the preset of model.size
  c.model.num_heads = 4
  c.model.dec_layers = 2
  c.model.enc_layers = 1
  c.model.max_len = 20         # decoder positions = most generated tokens ([EOS] included)
  c.model.dtype = "float32"

  c.xe.steps = 24
  c.xe.warmup_fraction = 0.1   # warm-up min(6000, 0.1 x 24) = 2 steps

  c.scst.steps = 0             # 0 skips SCST
  c.scst.batch_size = 8        # images per SCST step
  c.scst.num_samples = 3

  c.val.chunk = 16             # images per decode call
  return c.lock()
