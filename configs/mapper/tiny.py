"""Tiny mapper + pose-estimator run for CPU tests and smoke runs.

    jaxplore train mapper --config configs/mapper/tiny.py --workdir runs/mapper-tiny

configs/mapper/default.py at its smallest: 2 robots, rollouts of 4 steps (8 samples = 2 Adam
steps of 4), a 2 m local window (L = 41), a mapper at width 0.125 with a 3-level UNet, the
pose estimator's CNN head on (to exercise it), the projection as l_{t-1}, no clipping, the
obstacle BCE unweighted (no optim.occupied_weight: 1).
Expected time: under a minute on 2 CPU cores, most of it compilation (rollout, update,
validation). Expected result: the loss goes down over the 8 steps; the metrics are not
meaningful at this size. It exercises every part of the job: env rollouts with noise,
training, validation, checkpoints, resume.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.total_steps = 8
  c.batch_size = 4
  c.log_every = 2
  c.eval_every = 8
  c.checkpoint_every = 4
  c.max_to_keep = 3
  c.data.num_envs = 2          # B train apartments, one robot each
  c.data.rollout_steps = 4     # T: samples per rollout = B * T = 8 -> 2 updates of 4
  c.data.episode_length = 50
  c.data.prev_local = "projection"
  c.val.num_envs = 1
  c.val.steps = 4
  c.val.chunk = 4              # samples per mapper call during validation
  c.local.size = 41            # 2 m x 2 m window (the default 101 is 5 m)
  c.mapper.width = 0.125
  c.mapper.unet_channels = (32, 64, 128)
  c.mapper.dtype = "float32"
  c.pose.width = 0.25
  c.pose.channels = (32, 64)
  c.pose.hidden = 32
  c.pose.learn_residual = True   # exercise the CNN head too
  del c.optim["occupied_weight"]
  return c.lock()
