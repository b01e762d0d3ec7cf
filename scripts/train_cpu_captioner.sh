#!/usr/bin/env bash
# The CPU-trained CLIP + captioner shipped in weights/captioner/ (so `jaxplore explore` captions
# on a laptop). Small on purpose: 2048 described 64x64 views, a 2-layer ViT CLIP, a d=128
# captioner. About 10 minutes on 2 cores. GPU-scale configs: configs/clip/default.py,
# configs/captioner/clip_*.py.
set -euo pipefail
D=data/views-cpu
V=(--config.data.train_dir=$D/train --config.data.val_dir=$D/val --config.data.train_count=2048
   --config.data.val_count=128)
jaxplore train clip --config configs/clip/tiny.py --workdir runs/clip-cpu "${V[@]}" \
  --config.total_steps=3000 --config.batch_size=32 --config.eval_every=1000 \
  --config.checkpoint_every=1000 --config.log_every=50
jaxplore train captioner --config configs/captioner/tiny.py --workdir runs/captioner-cpu \
  --config.clip_workdir=runs/clip-cpu "${V[@]}" --config.data.test_dir=$D/test \
  --config.data.test_count=128 --config.xe.steps=3000 --config.eval_every=1000 \
  --config.checkpoint_every=1000 --config.log_every=50 --config.model.d_model=128 \
  --config.model.num_heads=4
jaxplore evaluate captioner --checkpoint runs/captioner-cpu --split test --beam 3
