"""Captioner Tiny (paper: 3 decoder layers, d 384, 6 heads) on our CLIP's 224x224 grid.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip
    jaxplore train captioner --config configs/captioner/clip_tiny.py \
        --workdir runs/captioner-clip-tiny
    jaxplore evaluate captioner --checkpoint runs/captioner-clip-tiny --split test --beam 3

The base of configs/captioner/: the other files load this get_config() and override it.
Data: the CLIP's 20,000 train / 1,000 val views (data/views-224/), 1,000 test views
generated on first evaluation. Features: the ViT-B/32 CLIP's 7x7 grid tokens (768-d),
precomputed once on device. XE: LAMB under the Noam schedule with the paper's 6,000 warm-up
iterations and batch 1,080, 30,000 steps; then SCST for 5,000 steps (Adam 5e-6, batch 80
images x 5 samples, CIDEr-D reward, mean-of-others baseline).
Expected time: about 13 min of XE on one H100 (`jaxplore bench captioner --size tiny`: 41,319
captions/s at B=1024; the training loop runs at 96-98 % of the bench's step); SCST's time is
not measured (it is bound by the host CIDEr-D reward). Expected result: not measured at this
budget; 2,000 XE steps of 256 reach test CIDEr-D 135.4 with beam 3 (benchmarks/README.md,
"Table 2 of the paper on one GPU"), and SCST is expected to raise it.
"""
import ml_collections


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.clip_workdir = "runs/clip"
  c.features = "grid"          # "grid" | "region"
  c.feature_chunk = 250
  c.batch_size = 1080
  c.log_every = 100
  c.eval_every = 2_000
  c.checkpoint_every = 2_000
  c.max_to_keep = 3
  c.tensorboard = True

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.size = 224
  c.data.seed = 0
  c.data.train_dir = "data/views-224/train"
  c.data.val_dir = "data/views-224/val"
  c.data.test_dir = "data/views-224/test"
  c.data.train_count = 20_000
  c.data.val_count = 1_000
  c.data.test_count = 1_000

  c.region = ml_collections.ConfigDict()
  c.region.max_objects = 8

  c.model = ml_collections.ConfigDict()
  c.model.size = "tiny"        # the paper's preset; the non-zero keys below override it
  c.model.d_model = 0          # 0: the preset's
  c.model.num_heads = 0
  c.model.dec_layers = 0
  c.model.enc_layers = 0
  c.model.max_len = 24
  # Compute dtype on the GPU (tensor cores); parameters, logits and softmax stay float32.
  c.model.dtype = "bfloat16"

  c.xe = ml_collections.ConfigDict()
  c.xe.steps = 30_000
  c.xe.warmup_steps = 6_000    # the paper's; capped at warmup_fraction * steps
  c.xe.warmup_fraction = 0.2
  c.xe.lr_scale = 1.0
  c.xe.weight_decay = 0.0
  c.xe.label_smoothing = 0.0
  c.xe.grad_clip = 1.0

  c.scst = ml_collections.ConfigDict()
  c.scst.steps = 5_000         # 0 skips SCST
  c.scst.batch_size = 80
  c.scst.num_samples = 5
  c.scst.baseline = "mean"     # "greedy" | "mean"
  c.scst.lr = 5e-6
  c.scst.temperature = 1.0

  c.val = ml_collections.ConfigDict()
  c.val.max_images = 0         # 0 = all val views
  c.val.chunk = 250
  return c.lock()
