"""The captioner that looks (issue 19), one GPU: XE then SCST with a grounding-aware reward,
on configs/clip/look.py's CLIP grid (8x8 tokens of 128x128 views, both families).

    jaxplore train captioner --config configs/captioner/look.py \
        --workdir runs/gpu-captioner/captioner --config.clip_workdir=runs/gpu-captioner/clip
    # the whole recipe, views to shipped weights, <= 9 min on one H100:
    OUT=/tmp/out bash scripts/gpu_captioner.sh

configs/captioner/clip_tiny.py (the paper's Tiny depth: 3 decoder and 3 encoder layers) at
d 256 / 4 heads (about 5.6M parameters, 22 MB: small enough to ship and to caption on a
CPU), on the CLIP's 24,000 train / 1,024 val views (`data.family = "both"`). XE: 4,000 LAMB
steps of 256 under the Noam schedule (800 warm-up), label smoothing 0.1. SCST: 400 steps of
64 images x 5 samples, Adam 2e-5, mean-of-others baseline, reward CIDEr-D + 0.5 x recall of
the relevant objects - 0.5 per named object not in view (`caption.train.grounded_reward_fn`).
Expected time: not measured on a GPU (this session could not use one); each phase is capped by
`max_seconds` in scripts/gpu_captioner.sh. Expected result: the CPU-scale run of the recipe
(configs/captioner/look_tiny.py, benchmarks/README.md "Captions that look") is what was
measured.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "clip_tiny.py")
  c.clip_workdir = "runs/gpu-captioner/clip"
  c.max_seconds = 0.0          # wall-clock budget of the loop (0: none); the script sets it
  c.feature_chunk = 256
  c.batch_size = 256
  c.log_every = 100
  c.eval_every = 2_000
  c.checkpoint_every = 2_000

  c.data.family = "both"
  c.data.size = 128
  c.data.views_per_scene = 16
  c.data.train_dir = "data/views-look/train"
  c.data.val_dir = "data/views-look/val"
  c.data.test_dir = "data/views-look/test"
  c.data.train_count = 24_000
  c.data.val_count = 1_024
  c.data.test_count = 1_024

  c.model.d_model = 256
  c.model.num_heads = 4

  c.xe.steps = 4_000
  c.xe.label_smoothing = 0.1

  c.scst.steps = 400
  c.scst.batch_size = 64
  c.scst.lr = 2e-5
  c.scst.recall_weight = 0.5
  c.scst.hallucination_weight = 0.5
  c.scst.max_images = 4_096    # SCST's views (its CIDEr-D tables): the first 4,096

  c.val.max_images = 512
  c.val.chunk = 256
  return c.lock()
