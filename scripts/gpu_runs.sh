#!/usr/bin/env bash
# The GPU runs issues 3 and 4 need, in one go on one GPU (about 9 minutes on an H100):
#   * in the background: `jaxplore train mapper --config configs/mapper/half.py` under a
#     wall-clock budget (MAPPER_SECONDS), the weights shipped with scripts/ship_mapper.py
#     (parameters only, split for transfer) and scripts/eval_mapper.py on small/val;
#   * in the foreground: scripts/table2_gpu.sh (views, CLIP, four captioners, --no-coco
#     decoding), its results packed for --rescore where Java is.
#
#   OUT=/path/to/results MAPPER_SECONDS=300 T2_SECONDS=470 bash scripts/gpu_runs.sh
#
# Results in $OUT: mapper.log, mapper_metrics.jsonl, mapper.tar.* (cat them, untar into
# weights/), mapper_eval.csv/.log, table2.log, table2.tar (untar into runs/table2-gpu, then
# `jaxplore evaluate captioner --rescore` each eval-*-nococo.json and scripts/table2.py).
# The two jobs share the GPU: the mapper gets 35 % of its memory, the rest allocate on demand.
# Carry the code as a snapshot with its commit (run from the snapshot's folder):
#   git archive HEAD jaxplore configs scripts pyproject.toml | tar -x -C .snap
#   git rev-parse --short HEAD > .snap/COMMIT
# State: ran once on an H200 (commit 1caaa4f, MAPPER_SECONDS=300 T2_SECONDS=470): the mapper
# trained and shipped (weights/mapper/), its eval here was cut by its timeout (rerun on CPU:
# benchmarks/README.md), and Table 2 stopped after the views, CLIP and Tiny's training.
set -uo pipefail
# Where the package is on PYTHONPATH only (a device machine), `jaxplore` is the module.
command -v jaxplore > /dev/null || { jaxplore() { python3 -m jaxplore.cli "$@"; }; export -f jaxplore; }
: "${OUT:?set OUT to a results folder}"
mkdir -p "$OUT"
# The commit the manifests and CSVs name: the snapshot's (COMMIT, written next to the
# `git archive` that carried the code), since a device checkout's own HEAD can be stale.
[ -f COMMIT ] && export JAXPLORE_COMMIT=${JAXPLORE_COMMIT:-$(cat COMMIT)}
export PYTHONUNBUFFERED=1 HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
MAPPER_SECONDS=${MAPPER_SECONDS:-300}; T2_SECONDS=${T2_SECONDS:-470}
EVAL_UNTIL=$(( MAPPER_SECONDS + 85 + ${EVAL_SECONDS:-180} ))
TRAIN="jaxplore train mapper --config configs/mapper/half.py --workdir /tmp/mapper-half --config.max_seconds=$MAPPER_SECONDS"
( XLA_PYTHON_CLIENT_MEM_FRACTION=0.35 $TRAIN > "$OUT/mapper.log" 2>&1
  cp /tmp/mapper-half/metrics.jsonl "$OUT/mapper_metrics.jsonl"
  python3 scripts/ship_mapper.py --workdir /tmp/mapper-half --out /tmp/ship/mapper \
      --command "$TRAIN" >> "$OUT/mapper.log" 2>&1
  tar -C /tmp/ship -cf /tmp/mapper.tar mapper && split -b 15M /tmp/mapper.tar "$OUT/mapper.tar."
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.35 timeout $(( EVAL_UNTIL - SECONDS )) python3 \
      scripts/eval_mapper.py --checkpoint /tmp/ship/mapper --family small --episodes 4 \
      --steps 1000 --no-scan-match --csv "$OUT/mapper_eval.csv" > "$OUT/mapper_eval.log" 2>&1
) &
XLA_PYTHON_CLIENT_PREALLOCATE=false ROOT=/tmp/table2-gpu DATA=/tmp/views-224 \
  MODELS=${MODELS:-"clip-tiny region-tiny clip-small clip-base"} \
  timeout "$T2_SECONDS" bash scripts/table2_gpu.sh > "$OUT/table2.log" 2>&1
echo "table2_gpu.sh exit $?"
python3 scripts/table2.py /tmp/table2-gpu --export-sidecars
(cd /tmp/table2-gpu && tar -cf "$OUT/table2.tar" */*.json */metrics.jsonl)
wait
ls -la "$OUT"
