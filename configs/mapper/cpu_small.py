"""Mapper + pose estimator small enough to train on 2 CPU cores: the weights in weights/mapper-cpu-small/.

    jaxplore train mapper --config configs/mapper/cpu_small.py --workdir runs/mapper-cpu

Sizes: the env's 128x128 RGB-D camera; a 3 m x 3 m local map (L = 61, 5 cm cells; the
first try, L = 101 with width 0.25, 8 robots and batches of 16, ran 14 s per Adam step
against 0.5 s here); mapper at width 0.125
(ResNet-18 8..64 channels, a 3-level UNet 4/8/16), 198k parameters; pose estimator at width
0.25 with 3 conv stages, 138k parameters. Data: 4 robots on small train apartments 0..3,
rollouts of 8 steps = 32 samples = 4 Adam steps of 8; l_{t-1} from the mapper itself, as
deployed.
Measured time: 997 s (16.6 min) for 2000 steps on 2 shared CPU cores (commit 866cd87),
~2 steps/s, compile included; checkpoint 3.6 MB.
Measured result (val, 1 apartment x 20 steps, local window): mapper IoU 0.564 vs projection
0.115, Acc 8.40 vs 1.37 m2; per-step pose error 0.47 cm / 0.39 deg vs raw odometry 1.14 cm /
0.46 deg. Over whole 1000-step episodes (scripts/eval_mapper.py, benchmarks/README.md) the
per-step gain does NOT carry over: the estimator's small errors are biased, so they add up,
and the final pose error is WORSE than raw odometry; see weights/mapper-cpu-small/README.md.
"""
import dataclasses

import ml_collections

from jaxplore.mapping import pose


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.total_steps = 2000
  c.max_seconds = 0.0   # > 0: also stop (validate, save) after this much training wall time
  c.batch_size = 8
  c.log_every = 8
  c.eval_every = 2000
  c.checkpoint_every = 40
  c.max_to_keep = 1
  c.tensorboard = False

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.first_scene = 0
  c.data.num_envs = 4
  c.data.rollout_steps = 8     # 32 samples per rollout -> 4 Adam steps of 8
  c.data.episode_length = 300
  c.data.noise_scale = 1.0
  c.data.prev_local = "mapper"

  c.val = ml_collections.ConfigDict()
  c.val.first_scene = 0
  c.val.num_envs = 1
  c.val.steps = 20
  c.val.chunk = 20

  c.local = ml_collections.ConfigDict()
  c.local.size = 61
  c.local.cell_size = 0.05

  c.mapper = ml_collections.ConfigDict()
  c.mapper.width = 0.125
  c.mapper.resnet_channels = (64, 128, 256, 512)
  c.mapper.unet_channels = (32, 64, 128)
  c.mapper.dtype = "float32"

  c.pose = ml_collections.ConfigDict()
  c.pose.width = 0.25
  c.pose.channels = (32, 64, 128)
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
  c.optim.max_grad_norm = 1.0
  return c.lock()
