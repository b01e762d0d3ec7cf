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
while loop ~27x slower): 4.5 s an iteration (0.225 it/s steady, first call 100 s, measured
resuming runs/nav-cpu), 3.9x the 17.4 s of the rolled loops, ~500 iterations in 40 min.

Measured (runs/nav-cpu, one contended core of the 2-core dev machine, before `unroll`:
15-19 s an iteration of 800 frames, first call 96 s, 128 iterations = 102,400 frames in
2,300 s), means over blocks of iterations:
    iterations   1-10   11-20  21-30  41-50  81-90  121-128
    reward/local -0.001 0.040  0.063  0.074  0.075  0.078    (greedy controller: 0.081)
    AS m2 (100)  9.3    12.8   13.7   13.1   13.4   14.4     (iteration 1: 2.7)
  the local policy learns in ~30 iterations and then plateaus (entropy 1.10 -> 0.25,
  collisions 11 -> 25 an episode: blocked steps cost nothing); the global policy barely
  moves in this budget (entropy 5.545 = ln 256 -> 5.18).
  (AS m2 (100): the area seen by the end of the 100-step training episodes.)
  `jaxplore evaluate navigator --family small --split val --episodes 4 --steps 300
  --mapper-checkpoint none` (the evaluation's 128 x 128 camera, resampled to the 36 x 36
  view; the baselines with their default planner): AS 51.5 m2 (random goals 33.8,
  frontier 47.4), IoU 0.381 (0.236, 0.373); with --episodes 8: AS 46.4 (random 31.6,
  frontier 46.5), IoU 0.325 (0.237, 0.340): it beats random goals and ties frontier.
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
