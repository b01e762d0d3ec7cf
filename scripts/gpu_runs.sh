#!/usr/bin/env bash
# The GPU runs issues 3 and 4 need, on one GPU, in stages (STAGES, default "bench table2"):
#   mapper  in the background: `jaxplore train mapper --config configs/mapper/half.py` under
#           a wall-clock budget (MAPPER_SECONDS), the weights shipped with
#           scripts/ship_mapper.py (parameters only, split for transfer) and
#           `jaxplore evaluate mapper` on small/val. (How weights/mapper/ was made.)
#   bench   `jaxplore bench mapper` of the shipped configuration (width 0.5, bf16: the scan
#           matcher, the neural pipeline, the train step, and the last two without the
#           scan matcher: what it costs on the GPU) and `jaxplore bench captioner` of
#           Small and Base (bf16: train, greedy, beam 3), rows to $OUT/*.csv (measured on
#           an H100, 167e93b: the mapper part about 3 min, Small 3 min; Base got the last
#           1-2 min of two calls and finished only its B=256 train step (50 s compile):
#           give it a call of its own).
#   profile `--profile` traces of the points whose bounds benchmarks/README.md only infers
#           (mapper width 0.5 bf16: neural and train at B=256; the captioner's train step
#           at B=1024, Tiny / Small / Base): the device-time breakdown of each (busy
#           fraction, matmul share, longest kernels) to $OUT/kernels.csv and profile.log,
#           the traces kept in /tmp/jaxplore-prof (emptied first, so kernels.csv holds
#           this run's rows only). Not yet run on a GPU.
#   table2  scripts/table2_gpu.sh (views, CLIP, the captioners in MODELS, --no-coco
#           decoding), its results packed for --rescore where Java is. Estimates from the
#           H200 run's rates: views + CLIP about 5 min, Small about 3, Base (not yet run)
#           about 5: split MODELS over two calls on a warm machine (ROOT and DATA are under
#           the checkout, which a warm machine keeps). The views need no GPU: made here on
#           the CPU (`jaxplore data views ... --size 224 --workers 2` for each split, about
#           9 min on 2 cores; the same folders whatever the worker count), the 5,000 PNGs
#           are 22 MB, small enough to carry as data/views-224 next to the wheels (with
#           weights/, 35 MB, moved out of the tree for the call: it is not needed).
#
#   OUT=/path/to/results STAGES="bench" bash scripts/gpu_runs.sh
#   (a short device budget: BENCH_BATCH=256,1024 BENCH_CAPTIONER_SIZES="" for the mapper only)
#   OUT=... STAGES="table2" MODELS="clip-small" T2_SECONDS=540 bash scripts/gpu_runs.sh
#
# Results in $OUT: mapper.log, mapper_metrics.jsonl, mapper.tar.* (cat them, untar into
# weights/), mapper_eval.csv/.log; bench_mapper.csv, bench_captioner.csv, bench.log (append
# the rows to benchmarks/results/); table2.log, table2.tar (untar into runs/table2-gpu, then
# `jaxplore evaluate captioner --rescore` each eval-*-nococo.json and scripts/table2.py).
# With "mapper" and another stage the jobs share the GPU: the mapper gets 35 % of its memory.
# Run it from the checkout's root with JAXPLORE_COMMIT=<the commit here> (a device copy's
# git HEAD can be stale; a COMMIT file in the folder it runs from is read if present).
# On a device machine, carry MuJoCo as wheels (../shared/device/README.md); to stay under
# the 64 MiB a call carries, leave out mujoco_studio*, pyopengl and glfw (`import mujoco`
# loads its renderer in try blocks). A CPU smoke run of every stage, in minutes:
#   OUT=/tmp/o BENCH_BATCH=1 BENCH_CAPTIONS=2 BENCH_TRAIN_BATCH=1 BENCH_BEAM_BATCH=2 \
#   N_TRAIN=8 N_VAL=4 N_TEST=4 SIZE=64 WORKERS=1 CLIP_CFG=configs/clip/tiny.py CLIP_STEPS=2 \
#   CLIP_BATCH=4 XE_STEPS=2 BATCH=4 LOG=1 MODELS=clip-small T2_ROOT=/tmp/t2 T2_DATA=/tmp/v \
#   bash scripts/gpu_runs.sh
#   OUT=/tmp/o STAGES=profile PROFILE_MAPPER_BATCH=1 PROFILE_CAPTIONER_SIZES=tiny \
#   PROFILE_CAPTIONER_BATCH=2 bash scripts/gpu_runs.sh
# State: "mapper" + "table2" ran once on an H200 (commit 1caaa4f, MAPPER_SECONDS=300
# T2_SECONDS=470): the mapper trained and shipped (weights/mapper/), and Table 2 stopped
# after the views, CLIP, Tiny and Region-tiny. "bench" ran on an H100 at c510311 and 167e93b
# (the mapper, Small; Base's training step at B=256 only): benchmarks/results/. At aea2234
# on an H100: "table2" with MODELS=clip-small, then clip-base (views carried), and Base's
# decoding rows. Not yet run on a GPU: "profile".
set -uo pipefail
# Where the package is on PYTHONPATH only (a device machine), `jaxplore` is the module.
command -v jaxplore > /dev/null || { jaxplore() { python3 -m jaxplore.cli "$@"; }; export -f jaxplore; }
: "${OUT:?set OUT to a results folder}"
mkdir -p "$OUT"
# The commit the manifests and CSVs name: the snapshot's (COMMIT, written next to the
# `git archive` that carried the code), since a device checkout's own HEAD can be stale.
[ -f COMMIT ] && export JAXPLORE_COMMIT=${JAXPLORE_COMMIT:-$(cat COMMIT)}
export PYTHONUNBUFFERED=1 HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
STAGES=${STAGES:-"bench table2"}   # and "mapper", "profile"
has() { [[ " $STAGES " == *" $1 "* ]]; }
for s in $STAGES; do
  case $s in mapper|bench|profile|table2) ;;
    *) echo "unknown stage $s (mapper, bench, profile, table2)" >&2; exit 2 ;; esac
done
MAPPER_SECONDS=${MAPPER_SECONDS:-300}; T2_SECONDS=${T2_SECONDS:-470}
EVAL_UNTIL=$(( MAPPER_SECONDS + 85 + ${EVAL_SECONDS:-180} ))
if has mapper; then
  TRAIN="jaxplore train mapper --config configs/mapper/half.py --workdir /tmp/mapper-half --config.max_seconds=$MAPPER_SECONDS"
  ( XLA_PYTHON_CLIENT_MEM_FRACTION=0.35 $TRAIN > "$OUT/mapper.log" 2>&1
    cp /tmp/mapper-half/metrics.jsonl "$OUT/mapper_metrics.jsonl"
    python3 scripts/ship_mapper.py --workdir /tmp/mapper-half --out /tmp/ship/mapper \
        --command "$TRAIN" >> "$OUT/mapper.log" 2>&1
    tar -C /tmp/ship -cf /tmp/mapper.tar mapper && split -b 15M /tmp/mapper.tar "$OUT/mapper.tar."
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.35 timeout $(( EVAL_UNTIL - SECONDS )) python3 \
        -m jaxplore.cli evaluate mapper --checkpoint /tmp/ship/mapper --family small --episodes 4 \
        --steps 1000 --pose-estimator scan-match --csv "$OUT/mapper_eval.csv" \
        > "$OUT/mapper_eval.log" 2>&1
  ) &
fi
if has bench; then
  BM=${BENCH_BATCH:-256,1024,4096}; BC=${BENCH_CAPTIONS:-256,1024}
  {
    nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || true
    jaxplore bench mapper --batch "$BM" --steps 10 --dtype bfloat16 --width 0.5 \
        --modes scan-match,neural,neural-cnn --csv "$OUT/bench_mapper.csv"
    jaxplore bench mapper --batch "${BENCH_TRAIN_BATCH:-256}" --steps 5 --dtype bfloat16 \
        --width 0.5 --modes train,train-cnn --csv "$OUT/bench_mapper.csv"
    for size in ${BENCH_CAPTIONER_SIZES-small base}; do
      jaxplore bench captioner --size $size --dtype bfloat16 --batch "$BC" \
          --modes train,greedy --steps 5 --csv "$OUT/bench_captioner.csv"
      jaxplore bench captioner --size $size --dtype bfloat16 --modes beam --steps 3 \
          --batch "${BENCH_BEAM_BATCH:-1024}" --csv "$OUT/bench_captioner.csv"
    done
  } > "$OUT/bench.log" 2>&1
  echo "bench exit $?"
fi
if has profile; then
  P=/tmp/jaxplore-prof
  rm -rf "$P"
  {
    jaxplore bench mapper --batch "${PROFILE_MAPPER_BATCH:-256}" --steps 3 --dtype bfloat16 \
        --width 0.5 --modes neural,train --profile $P
    for size in ${PROFILE_CAPTIONER_SIZES-tiny small base}; do
      jaxplore bench captioner --size $size --dtype bfloat16 \
          --batch "${PROFILE_CAPTIONER_BATCH:-1024}" --modes train --steps 3 --profile $P
    done
  } > "$OUT/profile.log" 2>&1
  echo "profile exit $?"
  cp $P/kernels.csv "$OUT/kernels.csv"
fi
if has table2; then
  T2_ROOT=${T2_ROOT:-runs/table2-gpu}
  XLA_PYTHON_CLIENT_PREALLOCATE=false ROOT=$T2_ROOT DATA=${T2_DATA:-data/views-224} \
    MODELS=${MODELS:-"clip-small clip-base"} N_TRAIN=${N_TRAIN:-4000} \
    CLIP_STEPS=${CLIP_STEPS:-800} XE_STEPS=${XE_STEPS:-2000} WORKERS=${WORKERS:-16} \
    timeout "$T2_SECONDS" bash scripts/table2_gpu.sh >> "$OUT/table2.log" 2>&1
  echo "table2_gpu.sh exit $?"
  python3 scripts/table2.py "$T2_ROOT" --export-sidecars
  (cd "$T2_ROOT" && tar -cf "$OUT/table2.tar" $(ls -d */*.json */metrics.jsonl 2>/dev/null))
fi
wait
ls -la "$OUT"
