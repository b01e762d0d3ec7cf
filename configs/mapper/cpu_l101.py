"""configs/mapper/cpu_small.py with the full 5 m local window (L = 101), for 2 CPU cores.

    jaxplore train mapper --config configs/mapper/cpu_l101.py --workdir runs/mapper-cpu-l101

Why: over 1000-step episodes the L = 61 CPU mapper sees a 3 m window where the projection
sees 5 m (AS 73.1 vs 76.4 m2), and the scan matcher localises worse on 3 m maps (final
1.15 m vs 0.44 m at L = 101). Same mapper width (0.125) and data as cpu_small, but the pose
estimator is the scan matcher with its fixed default temperature (nothing to learn: it runs
on the depth projection at deployment, `navigator_maps.NavMapConfig.pose_input`), so the
rollouts feed it the projection (prev_local) and no mapper pass is spent on l_{t-1}.
A wall-clock budget (max_seconds) ends the run. Measured time and result:
benchmarks/README.md ("scripts/eval_mapper.py").
"""
import os

import ml_collections

from jaxplore.train.config import load_config_file


def get_config() -> ml_collections.ConfigDict:
  here = os.path.dirname(os.path.abspath(__file__))
  c = load_config_file(os.path.join(here, "cpu_small.py")).unlock()
  c.total_steps = 4000
  c.max_seconds = 1500.0
  c.checkpoint_every = 200
  c.eval_every = 4000
  c.local.size = 101
  c.data.prev_local = "projection"
  c.pose.scan_match.learn_temperature = False
  return c.lock()
