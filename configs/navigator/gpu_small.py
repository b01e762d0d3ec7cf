"""configs/navigator/cpu.py's navigator, trained on one GPU at a GPU's batch: the Table 1 runs
of 2026-12-22 (benchmarks/README.md, "Table 1 on one H100").

    jaxplore train navigator --config configs/navigator/gpu_small.py --workdir runs/nav-gpu-<reward> \
        --config.reward.name=<reward> --config.reward.scale=<configs/navigator/<reward>.py's> \
        --config.max_seconds=160

The same networks, camera (36 x 36), map (G = 16, the depth projection, raw odometry) and PPO
settings as cpu.py, so the CPU-trained rows and these differ in budget only (and in envs,
apartments and the rolled PPO loops): 128 envs x 100-step episodes (12,800 frames a PPO
iteration) on 256 train apartments, PPO's epochs as `lax.scan` loops (the unrolled loops
are a CPU-backend workaround). What the paper's navigator (default.py: G = 240, 128 x 128
camera, the neural mapper) costs is `jaxplore bench navigator`'s train row.
Expected time: on one H100 ~80 s to the first iteration (compile), then ~1.2 iterations/s
(~15,000 frames/s) for one process alone on the GPU. Expected result: the local reward
reaches ~0.075 a step in ~30 iterations; benchmarks/results/table1.csv's gpu rows.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "cpu.py")
  c.num_envs = 128
  c.num_scenes = 256
  c.total_frames = 5_000_000
  c.checkpoint_every = 5
  c.max_to_keep = 1
  c.ppo_local.unroll = False
  c.ppo_global.unroll = False
  return c.lock()
