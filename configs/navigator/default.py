"""The navigator of the paper on one GPU: PPO for both policies, 5M frames (the paper's budget).

    jaxplore train navigator --config configs/navigator/<reward>.py --workdir runs/nav-<reward>

This file is the base the per-reward configs (coverage.py, anticipation.py, curiosity.py,
impact_grid.py, impact_dme.py, novelty.py) derive from; alone it trains with the coverage
reward. 256 envs on the small train apartments, 500-step episodes (one PPO iteration per
episode: 128,000 frames), the shipped frozen mapper + pose estimator (weights/mapper),
G = 240, a goal every 25 steps, local goal 1.25 m, lr 2.5e-4 for both policies.
Expected time: 5M frames at the measured end-to-end rate (benchmarks/README.md, "navigator")
plus a few minutes of compilation. Expected result: benchmarks/results/table1.csv.
"""
import ml_collections


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.family = "small"
  c.num_scenes = 1000          # train apartments cycled through (step * B + i) mod N
  c.num_envs = 256             # B
  c.episode_length = 500       # T: training episodes (the paper), one PPO iteration each
  c.total_frames = 5_000_000
  c.noise_scale = 1.0
  c.camera_size = 0            # 0: the env's 128 x 128 camera (the paper); else a square side
  # The frozen mapping pipeline (`mapping.pipelines`): auto = weights/mapper.
  c.mapping_checkpoint = "auto"
  # The global map's storage while training (`registration.GlobalMapConfig.storage`):
  # 4-bit obstacle + 4-bit explored levels in one byte a cell, 0.92 MB an env at M = 961
  # instead of uint8's 1.85 MB (jaxplore issue 16: <= 2 MB of maps an env). The policies
  # read it through `registration.decode_map`; evaluation keeps its own storage.
  c.map_storage = "obst4_expl4"
  c.max_seconds = 0.0
  c.log_every = 1
  c.eval_every = 1_000_000     # validation is `jaxplore evaluate navigator`
  c.checkpoint_every = 5
  c.max_to_keep = 3
  c.tensorboard = True

  c.reward = ml_collections.ConfigDict()
  c.reward.name = "coverage"
  c.reward.scale = 0.1         # global reward = scale x sum of the window's rewards
  c.reward.config = ml_collections.ConfigDict()   # the reward's own settings (rewards/)

  c.navigator = ml_collections.ConfigDict()
  c.navigator.grid = 240
  c.navigator.goal_every = 25
  c.navigator.local_goal_distance = 1.25
  c.navigator.crop = 256
  c.navigator.max_iterations = 1024
  c.navigator.view_size = 64
  c.navigator.reach_distance = 0.25
  c.navigator.reach_bonus = 0.5
  c.navigator.collision_penalty = 0.0
  c.navigator.dtype = "float32"

  c.ppo_global = ml_collections.ConfigDict(dict(
      learning_rate=2.5e-4, epochs=4, minibatches=4, entropy_coef=1e-3, clip_eps=0.2,
      gamma=0.99, gae_lambda=0.95, value_coef=0.5, max_grad_norm=0.5))
  c.ppo_local = ml_collections.ConfigDict(dict(
      learning_rate=2.5e-4, epochs=4, minibatches=4, entropy_coef=1e-2, clip_eps=0.2,
      gamma=0.99, gae_lambda=0.95, value_coef=0.5, max_grad_norm=0.5))
  return c.lock()
