"""A navigator that learns on ONE CPU core in <= 40 minutes (the learning check of issue 18).

    taskset -c 1 jaxplore train navigator --config configs/navigator/cpu.py \
        --workdir runs/nav-cpu --config.max_seconds=2400

Coverage reward, the geometric projection mapper (mapping_checkpoint "none", raw odometry),
a 36 x 36 camera (the local view at its own size: no resampling), 8 envs, 100-step episodes
(4 global windows), G = 16, a 128-cell planning crop (goals up to ~4.3 m away). The local
policy's goal encoding is coarse (9 angle bins of 40 degrees, centred on straight ahead;
8 distance buckets; 2 time bins): with the default 72 angle bins every 5-degree bin's
embedding is learned from its own few samples and a short run learns nothing. Learning
rates 1e-3 (local) and 5e-4 (global); the local critic's targets are not clipped (with
the 0.2 value clip its value could move 0.2 a PPO update towards returns of several
metres) and its discount is 0.95 (its goal moves every step: a short horizon).
PPO runs unrolled (`PPOConfig.unroll`: XLA's CPU backend runs a conv gradient inside a
while loop ~27x slower). Expected time: ~4.5 s an iteration of 800 frames on one core
(first call ~100 s), ~500 iterations in 40 min. Expected result: the local policy learns
in ~30 iterations (reward/local ~0.075 a step, a greedy controller's 0.081) and the
navigator beats random goals on AS; the measured curve and Table 1 rows are in
benchmarks/README.md ("Table 1 of the paper at CPU scale").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.num_scenes = 16
  c.num_envs = 8
  c.episode_length = 100
  c.total_frames = 800 * 600
  c.camera_size = 36
  c.mapping_checkpoint = "none"
  c.map_storage = "uint8"      # what the shipped weights/navigator trained with
  c.checkpoint_every = 10
  c.tensorboard = False
  c.navigator.grid = 16
  c.navigator.crop = 128
  c.navigator.max_iterations = 256
  c.navigator.view_size = 36
  c.navigator.angle_bins = 9
  c.navigator.distance_bins = 8
  c.navigator.time_bins = 2
  c.navigator.embed_dim = 16
  c.navigator.hidden = 128
  c.ppo_local.learning_rate = 1e-3
  c.ppo_local.minibatches = 4
  c.ppo_local.gamma = 0.95
  c.ppo_local.clip_value_loss = False
  c.ppo_local.unroll = True
  c.ppo_global.unroll = True
  c.ppo_global.learning_rate = 5e-4
  c.ppo_global.minibatches = 2
  return c.lock()
