"""Mapper + pose estimator at the paper's size (ResNet-18 + UNet, L = 101), one GPU.

    jaxplore train mapper --config configs/mapper/default.py --workdir runs/mapper

The base of configs/mapper/: the other files load this get_config() and override it.
Data: 32 robots on 32 small train apartments, scripted explorer, LoCoBot noise; each
rollout of 16 steps gives 512 samples = 16 Adam steps of 32 (lr 1e-3, the paper's).
Expected time: a few minutes of compilation (the rollout and the update are one compiled
program each), then the steps; not measured at this width. The half-width run
(configs/mapper/half.py, a quarter of the FLOPs per sample) trains 13.4 steps/s of 64 on
one H200 (weights/mapper/MANIFEST.json).
Expected result: not measured at this budget. The half-width run reaches val/mapper_iou 0.53
against val/projection_iou 0.09 (the mapper anticipates unseen cells), and
val/pose_trans_err_cm 1.17 against val/odometry_trans_err_cm 1.26.
"""
import dataclasses

import ml_collections

from jaxplore.mapping import pose


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.total_steps = 40_000
  c.max_seconds = 0.0   # > 0: also stop (validate, save) after this much training wall time
  c.batch_size = 32
  c.log_every = 160
  c.eval_every = 2_000
  c.checkpoint_every = 2_000
  c.max_to_keep = 5
  c.tensorboard = True

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.first_scene = 0
  c.data.num_envs = 32
  c.data.rollout_steps = 16
  c.data.episode_length = 500
  c.data.noise_scale = 1.0
  c.data.prev_local = "mapper"   # l_{t-1} as the deployed agent sees it

  c.val = ml_collections.ConfigDict()
  c.val.first_scene = 0
  c.val.num_envs = 8
  c.val.steps = 100
  c.val.chunk = 64

  c.local = ml_collections.ConfigDict()
  c.local.size = 101
  c.local.cell_size = 0.05

  c.mapper = ml_collections.ConfigDict()
  c.mapper.width = 1.0
  c.mapper.resnet_channels = (64, 128, 256, 512)
  c.mapper.unet_channels = (32, 64, 128, 256, 256)
  c.mapper.dtype = "bfloat16"

  c.pose = ml_collections.ConfigDict()
  c.pose.width = 1.0
  c.pose.channels = (32, 64, 128, 128)
  c.pose.hidden = 256
  c.pose.dtype = "float32"
  # The CNN residual on top of the scan matching (mapping.pose.PoseConfig.learn_residual):
  # off, since 400 CPU steps of it made 1000-step episodes 3x worse than raw odometry (its
  # per-step biases add up); only the scan-matching temperature is learned then.
  c.pose.learn_residual = False

  # Scan-matching cost volume of the pose estimator: mapping.pose.ScanMatchConfig's
  # defaults (its docstring says what each does); enabled = False is the CNN-only
  # estimator of the first checkpoints.
  c.pose.scan_match = ml_collections.ConfigDict(
      dict(enabled=True, **dataclasses.asdict(pose.ScanMatchConfig())))

  c.optim = ml_collections.ConfigDict()
  c.optim.learning_rate = 1e-3
  c.optim.pose_weight = 1.0
  c.optim.pose_grad_to_mapper = False
  c.optim.max_grad_norm = 0.0
  # Obstacle cells count 3x in the obstacle BCE: with 1 the CPU mapper called almost
  # nothing occupied (occupied IoU 0.005, benchmarks/README.md). At the 0.5 threshold a
  # weight w marks a cell occupied once its probability of being so passes 1 / (1 + w).
  c.optim.occupied_weight = 3.0
  return c.lock()
