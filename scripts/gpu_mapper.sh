#!/usr/bin/env bash
# The mapper's GPU run (issue 16) in one device call: train configs/mapper/anticipation.py
# under its wall-clock budget (MAPPER_SECONDS overrides it), ship the parameters
# (scripts/ship_mapper.py) and, with the time left (until EVAL_UNTIL seconds into the call),
# measure the outside-footprint area on explore's default episode (scripts/eval_outside.py).
#   OUT=$OUT JAXPLORE_COMMIT=<commit> bash scripts/gpu_mapper.sh
# TensorBoard events are off: the device machine has no tensorboardX (2026-12-22).
# Results in $OUT: mapper.tar.aa, ... (cat | tar -x -C weights/: the shipped folder 'mapper'),
# metrics.jsonl, outside.json, logs.tar.
# CPU smoke run: OUT=/tmp/om MAPPER_SECONDS=30 EXTRA="--config.data.num_envs=2
#   --config.data.rollout_steps=4 --config.batch_size=4 --config.mapper.width=0.125
#   --config.pose.width=0.125 --config.val.num_envs=1 --config.val.steps=4
#   --config.val.chunk=4" EVAL_UNTIL=600 bash scripts/gpu_mapper.sh
set -uo pipefail
command -v jaxplore > /dev/null || { jaxplore() { python3 -m jaxplore.cli "$@"; }; export -f jaxplore; }
: "${OUT:?set OUT to a results folder}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
MAPPER_SECONDS=${MAPPER_SECONDS:-390}
EVAL_UNTIL=${EVAL_UNTIL:-560}
EXTRA=${EXTRA:-}
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/device.txt" 2>&1 || true
W=/tmp/mapper-antic
TRAIN="jaxplore train mapper --config configs/mapper/anticipation.py --workdir $W --config.max_seconds=$MAPPER_SECONDS --config.tensorboard=False $EXTRA"
$TRAIN > "$OUT/train.log" 2>&1
echo "train exit $?" >> "$OUT/train.log"
cp "$W/metrics.jsonl" "$OUT/metrics.jsonl"
python3 scripts/ship_mapper.py --workdir "$W" --out /tmp/ship/mapper --command "$TRAIN" \
  > "$OUT/ship.log" 2>&1
tar -C /tmp/ship -cf - mapper | split -b 15M - "$OUT/mapper.tar."
left=$(( EVAL_UNTIL - SECONDS ))
if [ "$left" -gt 30 ]; then
  timeout "$left" python3 scripts/eval_outside.py --checkpoint none,/tmp/ship/mapper \
    --pose true,deployed --json "$OUT/outside.json" > "$OUT/outside.log" 2>&1
  echo "eval exit $?" >> "$OUT/outside.log"
fi
(cd "$OUT" && tar -cf logs.tar ./*.log device.txt && rm -f ./*.log device.txt)
ls -la "$OUT"
