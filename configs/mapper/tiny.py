"""Tiny mapper + pose-estimator run for CPU tests and smoke runs.

    jaxplore train mapper --config configs/mapper/tiny.py --workdir runs/mapper-tiny

Expected time: under a minute on 2 CPU cores, most of it compilation (rollout, update,
validation). Expected result: the loss goes down over the 8 steps; the metrics are not
meaningful (a 4-channel mapper, 2 apartments, 8 Adam steps). It exercises every part of the
job: env rollouts with noise, training, validation, checkpoints, resume.
"""
import dataclasses

import ml_collections

from jaxplore.mapping import pose


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.total_steps = 8
  c.max_seconds = 0.0   # > 0: also stop (validate, save) after this much training wall time
  c.batch_size = 4
  c.log_every = 2
  c.eval_every = 8
  c.checkpoint_every = 4
  c.max_to_keep = 3
  c.tensorboard = True

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.first_scene = 0
  c.data.num_envs = 2          # B train apartments, one robot each
  c.data.rollout_steps = 4     # T: samples per rollout = B * T = 8 -> 2 updates of 4
  c.data.episode_length = 50
  c.data.noise_scale = 1.0
  c.data.prev_local = "projection"

  c.val = ml_collections.ConfigDict()
  c.val.first_scene = 0
  c.val.num_envs = 1
  c.val.steps = 4
  c.val.chunk = 4              # samples per mapper call during validation

  c.local = ml_collections.ConfigDict()
  c.local.size = 41            # 2 m x 2 m window (the default 101 is 5 m)
  c.local.cell_size = 0.05

  c.mapper = ml_collections.ConfigDict()
  c.mapper.width = 0.125
  c.mapper.resnet_channels = (64, 128, 256, 512)
  c.mapper.unet_channels = (32, 64, 128)
  c.mapper.dtype = "float32"

  c.pose = ml_collections.ConfigDict()
  c.pose.width = 0.25
  c.pose.channels = (32, 64)
  c.pose.hidden = 32
  c.pose.dtype = "float32"
  c.pose.learn_residual = True   # exercise the CNN head too (see cpu_small.py)

  # Scan-matching cost volume of the pose estimator: mapping.pose.ScanMatchConfig's
  # defaults (its docstring says what each does); enabled = False is the CNN-only
  # estimator of the first checkpoints.
  c.pose.scan_match = ml_collections.ConfigDict(
      dict(enabled=True, **dataclasses.asdict(pose.ScanMatchConfig())))

  c.optim = ml_collections.ConfigDict()
  c.optim.learning_rate = 1e-3
  c.optim.pose_weight = 1.0
  c.optim.pose_grad_to_mapper = False
  c.optim.max_grad_norm = 0.0  # 0 = no clipping
  return c.lock()
