#!/usr/bin/env bash
# The navigator's GPU runs (issue 18) in one device call, in stages (STAGES, default all):
#   planner  `jaxplore bench planner` at B = 1, 64, 1024 against pyastar2d (and scikit-fmm
#            where installed) on all host cores            -> $OUT/planner.csv
#   bench    `jaxplore bench navigator` (env, eval, train modes at BENCH_BATCH) with the
#            shipped mapper                                 -> $OUT/navigator.csv
#   train    the Table 1 rewards (REWARDS: configs/navigator/<name>.py names, name@seed for
#            another seed) trained one after another on the whole GPU, each
#            under a wall-clock budget of TRAIN_SECONDS (compile included; a rerun
#            resumes each from its last iteration), then their workdirs packed
#                                                           -> $OUT/navigators.tar.aa, ...
#            (cat them | tar -x: runs/nav-<reward>/). With BASE_CONFIG set (e.g.
#            configs/navigator/gpu_small.py) each reward trains on that file instead, with
#            the reward block of configs/navigator/<reward>.py (name, scale, settings), the
#            budget and no TensorBoard set, TRAIN_PARALLEL runs at a time (how Table 1's
#            H100 rows were trained: benchmarks/README.md, "Table 1 on one H100")
#   eval     Table 1: the trained navigators (runs/nav-*, or carried runs/navigators.tar.*)
#            and the baselines (AGENTS) on small/val and large/test, EVAL_EPISODES x
#            EVAL_STEPS, EVAL_PARALLEL processes at a time
#                                                           -> $OUT/table1.csv, eval.tar
#   Logs: $OUT/logs.tar. Run from the checkout's root on the device machine:
#     OUT=$OUT JAXPLORE_COMMIT=<commit> bash scripts/gpu_navigator.sh
#   A CPU smoke run (minutes):
#     OUT=/tmp/o BENCH_BATCH=4 BENCH_STEPS=50 PLANNER_BATCH=1 REWARDS=coverage \
#     TRAIN_ENVS=2 TRAIN_STEPS=50 TRAIN_SECONDS=60 GRID=16 bash scripts/gpu_navigator.sh
set -uo pipefail
command -v jaxplore > /dev/null || { jaxplore() { python3 -m jaxplore.cli "$@"; }; export -f jaxplore; }
: "${OUT:?set OUT to a results folder}"
mkdir -p "$OUT"
STAGES=${STAGES:-"planner bench train"}
EVAL_EPISODES=${EVAL_EPISODES:-8}
EVAL_STEPS=${EVAL_STEPS:-1000}
AGENTS=${AGENTS:-"frontier random scripted"}
EVAL_PARALLEL=${EVAL_PARALLEL:-4}
BENCH_BATCH=${BENCH_BATCH:-512}
BENCH_STEPS=${BENCH_STEPS:-100}
PLANNER_BATCH=${PLANNER_BATCH:-1,64,1024}
REWARDS=${REWARDS:-"coverage anticipation curiosity impact_grid impact_dme"}
TRAIN_ENVS=${TRAIN_ENVS:-128}
TRAIN_STEPS=${TRAIN_STEPS:-500}
TRAIN_SECONDS=${TRAIN_SECONDS:-300}
GRID=${GRID:-240}
BASE_CONFIG=${BASE_CONFIG:-}
TRAIN_PARALLEL=${TRAIN_PARALLEL:-1}
# With BASE_CONFIG: more `--config.KEY=VALUE` overrides for every run (word-split), and a
# tag for their workdirs (runs/nav-<RUN_TAG><reward>), so a variant does not mix with the
# runs of the plain recipe.
TRAIN_ARGS=${TRAIN_ARGS:-}
RUN_TAG=${RUN_TAG:-}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/device.txt" 2>&1 || true

for stage in $STAGES; do
  case $stage in
    planner)
      peers=pyastar2d
      python3 -c "import skfmm" 2>/dev/null && peers=scikit-fmm,pyastar2d
      jaxplore bench planner --batch "$PLANNER_BATCH" --peers "$peers" --repeats 3 \
        --csv "$OUT/planner.csv" > "$OUT/planner.log" 2>&1 ;;
    bench)
      jaxplore bench navigator --batch "$BENCH_BATCH" --steps "$BENCH_STEPS" \
        --modes env,mapping,eval,train --calls 2 --csv "$OUT/navigator.csv" \
        > "$OUT/bench.log" 2>&1 ;;
    train)
      # The paper-config rewards one at a time on the whole GPU: five processes sharing it
      # did not get past their first iteration within a call (benchmarks/README.md, "Device
      # attempts"). Each run checkpoints, so a later call resumes it (runs/ is kept on a
      # warm machine).
      for entry in $REWARDS; do
        # An entry is a config name, or name@seed for another seed (workdir nav-name-s<seed>).
        r=${entry%@*}; seed=0; run=$RUN_TAG$r
        [ "$entry" != "$r" ] && seed=${entry#*@} && run=$RUN_TAG$r-s$seed
        if [ -n "$BASE_CONFIG" ]; then
          # BASE_CONFIG with the whole reward block (name, scale, the reward's own settings)
          # of configs/navigator/$r.py, as a config file of its own (the run records it).
          mkdir -p runs/configs
          cat > "runs/configs/$r.py" <<PY
"""$BASE_CONFIG with the reward block of configs/navigator/$r.py (scripts/gpu_navigator.sh)."""
from jaxplore.train.config import load_config_file


def get_config():
  c = load_config_file("$PWD/$BASE_CONFIG").unlock()
  c.reward = load_config_file("$PWD/configs/navigator/$r.py").reward
  return c.lock()
PY
          while [ "$(jobs -rp | wc -l)" -ge "$TRAIN_PARALLEL" ]; do wait -n; done
          XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $TRAIN_PARALLEL, 3))") \
          jaxplore train navigator --config "runs/configs/$r.py" --workdir "runs/nav-$run" \
            --config.seed="$seed" --config.max_seconds="$TRAIN_SECONDS" \
            --config.tensorboard=false $TRAIN_ARGS > "$OUT/train-$run.log" 2>&1 &
        else
          jaxplore train navigator \
            --config "configs/navigator/$r.py" --workdir "runs/nav-$run" --config.seed="$seed" \
            --config.num_envs="$TRAIN_ENVS" --config.episode_length="$TRAIN_STEPS" \
            --config.max_seconds="$TRAIN_SECONDS" --config.navigator.grid="$GRID" \
            --config.checkpoint_every=1 --config.max_to_keep=1 --config.tensorboard=false \
            > "$OUT/train-$run.log" 2>&1
        fi
      done
      wait
      # At most 8 files of <= 16 MB come back: one tar, split.
      tar -cf - runs/nav-* | split -b 15M - "$OUT/navigators.tar." ;;
    eval)
      # Table 1: every trained navigator (runs/nav-*) and the baselines, small/val and
      # large/test, EVAL_PARALLEL processes sharing the GPU, rows to $OUT/table1.csv.
      [ -f runs/navigators.tar.aa ] && cat runs/navigators.tar.* | tar -x
      agents="$(ls -d runs/nav-* 2>/dev/null) $AGENTS"
      # EVAL_PARALLEL processes at a time: sixteen at once (0.056 of the GPU's memory each)
      # ran out of memory on 2026-12-22.
      frac=$(python3 -c "print(round(0.9 / $EVAL_PARALLEL, 3))")
      for a in $agents; do
        for fs in small:val large:test; do
          name=$(basename "$a")-${fs%%:*}
          while [ "$(jobs -rp | wc -l)" -ge "$EVAL_PARALLEL" ]; do wait -n; done
          XLA_PYTHON_CLIENT_MEM_FRACTION=$frac jaxplore evaluate navigator --checkpoint "$a" \
            --family "${fs%%:*}" --split "${fs##*:}" --episodes "$EVAL_EPISODES" \
            --steps "$EVAL_STEPS" --out "runs/eval/$name" --csv "runs/eval/$name.csv" \
            > "$OUT/eval-$name.log" 2>&1 &
        done
      done
      wait
      python3 - "$OUT/table1.csv" runs/eval/*.csv <<'PY'
import csv, sys
rows = [r for path in sys.argv[2:] for r in csv.DictReader(open(path))]
if rows:
  keys = list(dict.fromkeys(k for r in rows for k in r))
  with open(sys.argv[1], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=keys); w.writeheader(); w.writerows(rows)
PY
      tar -cf "$OUT/eval.tar" runs/eval ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
# The logs as one file (the 8-file limit).
(cd "$OUT" && tar -cf logs.tar ./*.log device.txt && rm -f ./*.log device.txt)
ls -la "$OUT"
