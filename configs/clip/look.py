"""The CLIP that looks (issue 19), one GPU: 128x128 views of both families, a ground-truth
head on the grid tokens and room-type hard negatives.

    jaxplore train clip --config configs/clip/look.py --workdir runs/gpu-captioner/clip
    # the whole recipe, views to shipped weights, <= 9 min on one H100:
    OUT=/tmp/out bash scripts/gpu_captioner.sh

configs/clip/default.py at the agent's resolution: 24,000 described 128x128 train views (12,000
per apartment family, 16 per apartment, `data.family = "both"`), 1,024 val views; a 6-layer
256-wide ViT with 16-pixel patches (an 8x8 grid of tokens for the captioner) and a 3-layer
256-wide text transformer, 256-d embeddings, about 7.3M parameters (29 MB, so the shipped
folder stays small and `jaxplore explore` captions on a CPU). Levers (train/clip.py):
`supervision` 1 (the head predicts the visible categories and the room from the grid
tokens) and `hard_negatives` 8 (a batch of 256 is 32 groups of 8 views of one room type).
AdamW lr 1e-3, wd 0.1, 300 warm-up steps, cosine decay over 3,000 steps of 256.
Expected time: not measured on a GPU (this session could not use one); about 1 minute of steps
on one H100 is the estimate (the ViT-B/32 config runs 15.1 steps/s; this one has about 7 % of
its FLOPs), capped by `max_seconds` in scripts/gpu_captioner.sh.
Expected result: the CPU-scale run of the same recipe (configs/clip/look_tiny.py,
benchmarks/README.md "Captions that look") is what was measured.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.supervision = 1.0          # weight of the ground-truth head (visible objects, room)
  c.hard_negatives = 8         # views per room-type group in a batch (0: uniform batches)
  c.max_seconds = 0.0          # wall-clock budget of the loop (0: none); the script sets it
  c.total_steps = 3_000
  c.batch_size = 256
  c.log_every = 100
  c.eval_every = 3_000
  c.checkpoint_every = 1_000
  c.vocab_size = 1_000
  c.text_len = 32
  c.val_chunk = 256

  c.data.family = "both"
  c.data.size = 128
  c.data.views_per_scene = 16
  c.data.train_dir = "data/views-look/train"
  c.data.val_dir = "data/views-look/val"
  c.data.train_count = 24_000
  c.data.val_count = 1_024

  c.model.projection_dim = 256
  c.model.vision.update(dict(hidden_size=256, intermediate_size=1024, num_layers=6,
                             num_heads=4, patch_size=16))
  c.model.text.update(dict(hidden_size=256, intermediate_size=1024, num_layers=3, num_heads=4))

  c.optim.learning_rate = 1e-3
  c.optim.weight_decay = 0.1
  c.optim.warmup_steps = 300
  return c.lock()
