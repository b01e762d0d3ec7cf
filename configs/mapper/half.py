"""The half-width mapper: configs/mapper/default.py at half width, one GPU.

    jaxplore train mapper --config configs/mapper/half.py --workdir runs/mapper-half
    python scripts/ship_mapper.py --workdir runs/mapper-half --out weights/mapper \
        --command "jaxplore train mapper --config configs/mapper/half.py ..."

Same layout as the paper-size default (ResNet-18 + UNet RGB branch, UNet depth branch,
fusion, UNet decoder, L = 101 at 5 cm) with every channel count halved: 5.6M parameters
instead of 22.6M, so the weights ship under 16 MB a file and `jaxplore explore` runs it on
CPU (about 2.5 GFLOP a frame instead of 10). 64 robots on 64 small train apartments, 16-step
rollouts = 16 Adam steps of 64 per rollout. The pose estimator is the scan-matching cost
volume at its fixed default temperature: learned on mapper-to-mapper local maps, the
temperature rises and the deployed matcher (projection against the global map) drifts
further (benchmarks/README.md).
Expected time: the 390 s wall-clock budget (max_seconds) ends the run, compile included.
Expected result: the shipped weights/mapper/ come from configs/mapper/anticipation.py, which
is this config run on the Occupancy-Anticipation target (since issue 16 the target is the
code's, so this config trains on it too); its MANIFEST.json holds that run's metrics.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.total_steps = 200_000
  c.max_seconds = 390.0
  c.batch_size = 64
  c.eval_every = 4_000
  c.checkpoint_every = 4_000
  c.max_to_keep = 2
  c.data.num_envs = 64
  c.mapper.width = 0.5
  c.pose.scan_match.learn_temperature = False
  return c.lock()
