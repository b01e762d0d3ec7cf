"""Mapper + pose estimator small enough for 2 CPU cores: the weights in weights/mapper-cpu-small/.

    jaxplore train mapper --config configs/mapper/cpu_small.py --workdir runs/mapper-cpu

configs/mapper/default.py scaled down: the env's 128x128 RGB-D camera; a 3 m x 3 m local map
(L = 61, 5 cm cells); mapper at width 0.125 (ResNet-18 8..64 channels, a 3-level UNet
4/8/16), 198k parameters; pose estimator at width 0.25 with 3 conv stages, 138k parameters;
4 robots on small train apartments 0..3, rollouts of 8 steps = 32 samples = 4 Adam steps of
8; l_{t-1} from the mapper itself, as deployed; gradients clipped at norm 1; the obstacle
BCE unweighted (no optim.occupied_weight: 1).
Expected time: about 17 min for the 2000 steps on 2 CPU cores (~2 steps/s, compile
included); checkpoints of 3.6 MB.
Expected result (val, 1 apartment x 20 steps, local window): mapper IoU about 0.56 against
0.12 for the projection; per-step pose error about 0.5 cm / 0.4 deg against raw odometry's
1.1 cm / 0.5 deg. Over whole 1000-step episodes the per-step gain does not carry over (the
estimator's small errors are biased and add up): weights/mapper-cpu-small/README.md.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.total_steps = 2000
  c.batch_size = 8
  c.log_every = 8
  c.checkpoint_every = 40
  c.max_to_keep = 1
  c.tensorboard = False
  c.data.num_envs = 4
  c.data.rollout_steps = 8     # 32 samples per rollout -> 4 Adam steps of 8
  c.data.episode_length = 300
  c.val.num_envs = 1
  c.val.steps = 20
  c.val.chunk = 20
  c.local.size = 61
  c.mapper.width = 0.125
  c.mapper.unet_channels = (32, 64, 128)
  c.mapper.dtype = "float32"
  c.pose.width = 0.25
  c.pose.channels = (32, 64, 128)
  c.optim.max_grad_norm = 1.0
  del c.optim["occupied_weight"]
  return c.lock()
