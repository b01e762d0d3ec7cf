"""configs/navigator/gpu_small.py at 32 envs: four times the PPO updates a frame.

    jaxplore train navigator --config configs/navigator/gpu_small_b32.py \
        --workdir runs/nav-b32-<reward> --config.reward.name=<reward> \
        --config.reward.scale=<configs/navigator/<reward>.py's> --config.max_seconds=450
    # = BASE_CONFIG=configs/navigator/gpu_small_b32.py STAGES=train bash scripts/gpu_navigator.sh

Why: at 128 envs (12,800 frames a PPO iteration) the H100 runs of gpu_small.py made fewer
gradient steps in 1.18M frames than the shipped CPU navigator (8 envs) made in 102k, and the
coverage run fell below random goals on small/val (benchmarks/README.md, "Table 1 on one
H100"). 32 envs x 100 steps = 3,200 frames an iteration with the same 4 x 4 (local) and
4 x 2 (global) minibatch epochs; everything else is gpu_small.py's.
Expected time: on one H100 shared by three such runs, ~110 s to the first iteration, then
~0.37 iterations/s each (~1,200 frames/s: an iteration costs about what one of 128 envs
does); ~125 iterations (400k frames) in 450 s. Expected result: the b32 rows of
benchmarks/results/table1.csv (benchmarks/README.md, "Table 1 on one H100").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "gpu_small.py")
  c.num_envs = 32
  c.checkpoint_every = 10
  return c.lock()
