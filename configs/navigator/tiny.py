"""A navigator small enough for CPU tests: 2 envs, 50-step episodes, G = 16, 32 x 32 camera.

    jaxplore train navigator --config configs/navigator/tiny.py --workdir runs/nav-tiny

Expected time: a few minutes on 2 CPU cores, nearly all of it compiling the iteration.
Expected result: finite losses and a checkpoint; too short to learn anything.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.num_scenes = 4
  c.num_envs = 2
  c.episode_length = 50
  c.total_frames = 200
  c.camera_size = 32
  c.mapping_checkpoint = "none"
  c.checkpoint_every = 1
  c.tensorboard = False
  c.navigator.grid = 16
  c.navigator.crop = 64
  c.navigator.max_iterations = 128
  c.navigator.view_size = 36
  c.ppo_global.minibatches = 1
  c.ppo_local.minibatches = 2
  c.ppo_global.epochs = 2
  c.ppo_local.epochs = 2
  return c.lock()
