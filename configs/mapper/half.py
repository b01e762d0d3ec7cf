"""The shipped mapper (weights/mapper/): configs/mapper/default.py at half width, one H100.

    jaxplore train mapper --config configs/mapper/half.py --workdir runs/mapper-half
    python scripts/ship_mapper.py --workdir runs/mapper-half --out weights/mapper \
        --command "jaxplore train mapper --config configs/mapper/half.py ..."

Same layout as the paper-size default (ResNet-18 + UNet RGB branch, UNet depth branch,
fusion, UNet decoder, L = 101 at 5 cm) with every channel count halved: 5.6M parameters
instead of 22.6M, so the weights ship under 16 MB a file and `jaxplore explore` runs it on
CPU (about 2.5 GFLOP a frame instead of 10). 64 robots on 64 small train apartments, 16-step
rollouts = 16 Adam steps of 64 per rollout; a wall-clock budget (max_seconds) ends the run.
The pose estimator is the scan-matching cost volume at its default temperature (no CNN
residual: see configs/mapper/cpu_small.py; no learned temperature: see below).
Measured time and result: weights/mapper/MANIFEST.json and benchmarks/README.md.
"""
import os

import ml_collections

from jaxplore.train.config import load_config_file


def get_config() -> ml_collections.ConfigDict:
  here = os.path.dirname(os.path.abspath(__file__))
  c = load_config_file(os.path.join(here, "default.py")).unlock()
  c.total_steps = 200_000
  c.max_seconds = 390.0
  c.batch_size = 64
  c.log_every = 160
  c.eval_every = 4_000
  c.checkpoint_every = 4_000
  c.max_to_keep = 2
  c.data.num_envs = 64
  c.mapper.width = 0.5
  # Fixed temperature: learned here, on mapper-to-mapper local maps, it rose to 5.65 (from
  # 0.5), and with it the deployed matcher (projection against the global map) ended
  # 1000-step small episodes at 1.05 m instead of 0.44 m (benchmarks/README.md).
  c.pose.scan_match.learn_temperature = False
  return c.lock()
