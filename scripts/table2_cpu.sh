#!/usr/bin/env bash
# The paper's Table 2 (captioner comparison), at CPU scale, on our test split.
#
# Same data and CLIP as the shipped captioner (scripts/train_cpu_captioner.sh: 2,048 described
# 64x64 train views, 128 val, 128 test; the 2-layer ViT CLIP in runs/clip-cpu). Each row keeps
# the paper's depth (decoder layers 3 / 6 / 12, a 3-layer encoder) at a third of its width
# (d 128 / 176 / 256; paper 384 / 512 / 768), XE only: 1,500 LAMB steps of 32 pairs under the
# Noam schedule (warm-up 10 % of the paper's 6,000 iterations), no SCST. Region-tiny pools the
# CLIP tokens inside the true instance boxes (whole image + up to 4 objects).
# About 40 minutes on 2 cores. Scores: beam 3, pycocoevalcap (Java) + CLIP-S.
set -euo pipefail
C=$(git rev-parse --short HEAD)
D=data/views-cpu
V=(--config.data.train_dir=$D/train --config.data.val_dir=$D/val --config.data.test_dir=$D/test
   --config.data.train_count=2048 --config.data.val_count=128 --config.data.test_count=128
   --config.clip_workdir=runs/clip-cpu --config.xe.steps=1500 --config.eval_every=1500
   --config.checkpoint_every=500 --config.log_every=50 --config.model.enc_layers=3
   --config.tensorboard=False)
[ -d runs/clip-cpu/checkpoints ] || jaxplore train clip --config configs/clip/tiny.py \
  --workdir runs/clip-cpu --config.data.train_dir=$D/train --config.data.val_dir=$D/val \
  --config.data.train_count=2048 --config.data.val_count=128 --config.total_steps=3000 \
  --config.batch_size=32 --config.eval_every=1000 --config.checkpoint_every=1000 \
  --config.log_every=50
run() {  # name config d heads layers
  jaxplore train captioner --config "$2" --workdir "runs/table2/$1" "${V[@]}" \
    --config.model.d_model="$3" --config.model.num_heads="$4" --config.model.dec_layers="$5"
  jaxplore evaluate captioner --checkpoint "runs/table2/$1" --split test --beam 3
}
run region-tiny configs/captioner/region_tiny.py 128 4 3
run clip-tiny configs/captioner/tiny.py 128 4 3
run clip-small configs/captioner/tiny.py 176 8 6
run clip-base configs/captioner/tiny.py 256 8 12
python scripts/table2.py runs/table2 --csv benchmarks/results/table2.csv \
  --command "bash scripts/table2_cpu.sh" --commit "$C"
