"""Tiny captioner run for CPU tests and smoke runs (64x64 views, a 32-wide captioner).

    jaxplore train clip --config configs/clip/tiny.py --workdir runs/clip-tiny
    jaxplore train captioner --config configs/captioner/tiny.py --workdir runs/captioner-tiny
    jaxplore evaluate captioner --checkpoint runs/captioner-tiny --split test

Needs the tiny CLIP (`clip_workdir`); reuses its 64x64 views (data/views-tiny/). Expected
time: under a minute on 2 CPU cores, most of it compilation (XE scan, greedy decode, the
SCST sampler and update). Expected result: the XE loss falls from ~log(vocab) over the 24
XE steps; SCST is off (scst.steps=0; the tests run 2 steps of it, e.g.
--config.scst.steps=2); val CIDEr-D is small — the run exercises the job, not the model.
"""
import ml_collections


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.clip_workdir = "runs/clip-tiny"
  c.features = "grid"          # "grid" | "region"
  c.feature_chunk = 16         # images per CLIP call when precomputing features
  c.batch_size = 32            # XE (image, reference) pairs per step
  c.log_every = 4              # XE steps per jitted call; SCST steps per log row
  c.eval_every = 12
  c.checkpoint_every = 12
  c.max_to_keep = 3
  c.tensorboard = True

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.size = 64
  c.data.seed = 0
  c.data.train_dir = "data/views-tiny/train"
  c.data.val_dir = "data/views-tiny/val"
  c.data.test_dir = "data/views-tiny/test"
  c.data.train_count = 32
  c.data.val_count = 16
  c.data.test_count = 16

  c.region = ml_collections.ConfigDict()
  c.region.max_objects = 4     # regions = whole image + up to 4 visible instances

  c.model = ml_collections.ConfigDict()
  c.model.size = "tiny"        # paper preset (dec layers, d, heads); non-zero keys override
  c.model.d_model = 32
  c.model.num_heads = 4
  c.model.dec_layers = 2
  c.model.enc_layers = 1
  c.model.max_len = 20         # decoder positions = most generated tokens ([EOS] included)
  c.model.dtype = "float32"   # compute dtype; parameters stay float32

  c.xe = ml_collections.ConfigDict()
  c.xe.steps = 24
  c.xe.warmup_steps = 6000     # the paper's; scaled down by warmup_fraction for short runs
  c.xe.warmup_fraction = 0.1
  c.xe.lr_scale = 1.0
  c.xe.weight_decay = 0.0
  c.xe.label_smoothing = 0.0
  c.xe.grad_clip = 1.0

  c.scst = ml_collections.ConfigDict()
  c.scst.steps = 0             # 0 skips SCST
  c.scst.batch_size = 8        # images per SCST step
  c.scst.num_samples = 3
  c.scst.baseline = "mean"     # "greedy" | "mean"
  c.scst.lr = 5e-6
  c.scst.temperature = 1.0

  c.val = ml_collections.ConfigDict()
  c.val.max_images = 0         # 0 = all val views
  c.val.chunk = 16             # images per decode call
  return c.lock()
