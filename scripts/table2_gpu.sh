#!/usr/bin/env bash
# The paper's Table 2 (captioner comparison) at the scale one GPU allows in minutes.
#
#   bash scripts/table2_gpu.sh            # on the GPU: data, CLIP, four captioners, decoding
#   # then, where Java is (pycocoevalcap), for each run R under $ROOT:
#   jaxplore evaluate captioner --rescore $ROOT/R/eval-test-beam3-nococo.json
#   python scripts/table2.py $ROOT --csv benchmarks/results/table2.csv --device "..." \
#       --command "bash scripts/table2_gpu.sh" --commit C
#
# Data: described 224x224 views of small apartments (N_TRAIN / N_VAL / N_TEST, sharded over
# WORKERS processes). CLIP: configs/clip/default.py (ViT-B/32 image tower, 12-layer text
# transformer) for CLIP_STEPS steps of 256 pairs. Captioners: the paper's Tiny / Small / Base
# decoders at full width on the CLIP's 7x7 grid, and Region-tiny (the CLIP tokens pooled in
# the true instance boxes), each XE_STEPS LAMB steps of BATCH under the Noam schedule (warm-up
# 20 % of XE_STEPS), then SCST_STEPS of SCST; beam-3 decoding of the test split with CLIP-S
# (--no-coco: the COCO metrics are computed where Java is, by --rescore). Every budget is an
# environment variable; the defaults are those of the committed GPU run
# (benchmarks/README.md, "Table 2 on one GPU").
set -euo pipefail
ROOT=${ROOT:-runs/table2-gpu}
DATA=${DATA:-data/views-224}
SIZE=${SIZE:-224}
N_TRAIN=${N_TRAIN:-6000}; N_VAL=${N_VAL:-500}; N_TEST=${N_TEST:-500}
WORKERS=${WORKERS:-8}
CLIP_CFG=${CLIP_CFG:-configs/clip/default.py}
CLIP_STEPS=${CLIP_STEPS:-1500}; CLIP_BATCH=${CLIP_BATCH:-256}
XE_STEPS=${XE_STEPS:-3000}; BATCH=${BATCH:-256}; SCST_STEPS=${SCST_STEPS:-0}
LOG=${LOG:-100}   # must divide XE_STEPS and SCST_STEPS
MODELS=${MODELS:-"region-tiny clip-tiny clip-small clip-base"}
for split in train val test; do
  n=N_${split^^}
  [ -f "$DATA/$split/captions.json" ] || jaxplore data views --split $split --count ${!n} \
      --size $SIZE --out "$DATA/$split" --workers $WORKERS
done
D=(--config.data.train_dir=$DATA/train --config.data.val_dir=$DATA/val
   --config.data.train_count=$N_TRAIN --config.data.val_count=$N_VAL --config.data.size=$SIZE)
[ -d $ROOT/clip/checkpoints ] || jaxplore train clip --config $CLIP_CFG --workdir $ROOT/clip \
    "${D[@]}" --config.total_steps=$CLIP_STEPS --config.batch_size=$CLIP_BATCH \
    --config.eval_every=$CLIP_STEPS --config.checkpoint_every=$CLIP_STEPS \
    --config.log_every=$(( CLIP_STEPS < 100 ? CLIP_STEPS : 100 )) --config.tensorboard=False \
    --config.optim.warmup_steps=$(( CLIP_STEPS / 10 ))
C=("${D[@]}" --config.data.test_dir=$DATA/test --config.data.test_count=$N_TEST
   --config.clip_workdir=$ROOT/clip --config.batch_size=$BATCH --config.xe.steps=$XE_STEPS
   --config.scst.steps=$SCST_STEPS --config.eval_every=$(( XE_STEPS + SCST_STEPS ))
   --config.checkpoint_every=$(( XE_STEPS + SCST_STEPS ))
   --config.log_every=$LOG --config.tensorboard=False)
for m in $MODELS; do
  case $m in
    region-tiny) cfg=configs/captioner/clip_tiny.py; extra=(--config.features=region) ;;
    clip-tiny) cfg=configs/captioner/clip_tiny.py; extra=() ;;
    clip-small) cfg=configs/captioner/clip_small.py; extra=() ;;
    clip-base) cfg=configs/captioner/clip_base.py; extra=() ;;
    *) echo "unknown model $m" >&2; exit 2 ;;
  esac
  jaxplore train captioner --config $cfg --workdir $ROOT/$m "${C[@]}" "${extra[@]}"
  jaxplore evaluate captioner --checkpoint $ROOT/$m --split test --beam 3 --no-coco
done
python scripts/table2.py $ROOT --export-sidecars
