"""configs/mapper/cpu_small.py with the full 5 m local window (L = 101), for 2 CPU cores.

    jaxplore train mapper --config configs/mapper/cpu_l101.py --workdir runs/mapper-cpu-l101

Why: over 1000-step episodes an L = 61 mapper sees a 3 m window where the projection sees
5 m, and the scan matcher localises worse on 3 m maps (benchmarks/README.md,
"scripts/eval_mapper.py"). Same mapper width (0.125) and data as cpu_small, but the pose
estimator is the scan matcher at its fixed default temperature (nothing to learn: it runs
on the depth projection at deployment, `navigator_maps.NavMapConfig.pose_input`), so the
rollouts feed it the projection (prev_local) and no mapper pass is spent on l_{t-1}.
Expected time: the 1500 s wall-clock budget (max_seconds) on 2 CPU cores ends the run before
its 4000 steps. Expected result: benchmarks/README.md ("scripts/eval_mapper.py").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "cpu_small.py")
  c.total_steps = 4000
  c.max_seconds = 1500.0
  c.checkpoint_every = 200
  c.eval_every = 4000
  c.local.size = 101
  c.data.prev_local = "projection"
  c.pose.scan_match.learn_temperature = False
  return c.lock()
