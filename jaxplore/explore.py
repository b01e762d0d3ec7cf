"""`jaxplore explore`: one agent explores one apartment; writes a report folder.

The host loop here is not jitted on purpose: it only moves chunks of the jitted rollout to the
host for the progress bar and the report. Each chunk of `chunk` steps is one compiled
`lax.scan` (compiled once, reused for every chunk).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxplore.nav import scripted
from jaxplore.scenes import generate
from jaxplore.sim import ground_truth
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig


@dataclasses.dataclass
class ExploreArgs:
  family: str = "small"
  split: str = "val"
  index: int = 0
  steps: int = 300
  seed: int = 0
  out: str | None = None
  noise: float = 1.0
  frame_every: int = 50
  chunk: int = 25


def _chunk_fn(env: LocoBotEnv, chunk: int):
  camera = env.config.camera

  def run(carry, key):
    def body(c, k):
      st, ps = c
      k_policy, _ = jax.random.split(k)
      action, ps = scripted.act(ps, st.obs["depth"], k_policy, camera)
      st = env.step(st, action)
      out = dict(pose=st.pose, odometry=st.odometry, collided=st.collided,
                 area=ground_truth.area_seen(st.explored, st.scene.occupancy))
      return (st, ps), out
    carry, outs = jax.lax.scan(body, carry, jax.random.split(key, chunk))
    return carry, outs

  return jax.jit(run, donate_argnums=0)


def explore(args: ExploreArgs) -> dict:
  if args.steps < 1:
    raise ValueError(f"--steps={args.steps} must be >= 1")
  if args.chunk < 1 or args.frame_every < 1:
    raise ValueError("--chunk and --frame-every must be >= 1")
  out = args.out or os.path.join("runs", "explore-" + time.strftime("%Y%m%d-%H%M%S"))
  scene = generate.generate_scene(args.family, args.split, args.index)
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=args.noise)))
  key = jax.random.PRNGKey(args.seed)
  key, k_reset = jax.random.split(key)
  t0 = time.time()
  state = jax.jit(env.reset)(k_reset, jax.tree.map(jnp.asarray, scene))
  start_pose = np.asarray(state.pose)
  carry = (state, scripted.init())
  run = _chunk_fn(env, args.chunk)
  outs, frames = [], [dict(step=0, **{k: np.asarray(v) for k, v in state.obs.items()})]
  n_chunks = -(-args.steps // args.chunk)
  compile_s = None
  with tqdm(total=n_chunks * args.chunk, desc="exploring", unit="step") as bar:
    for i in range(n_chunks):
      key, k = jax.random.split(key)
      carry, o = run(carry, k)
      o = jax.device_get(o)
      if compile_s is None:
        compile_s = time.time() - t0
      outs.append(o)
      step = (i + 1) * args.chunk
      if step // args.frame_every > (step - args.chunk) // args.frame_every:
        frames.append(dict(step=step, **{k: np.asarray(v) for k, v in carry[0].obs.items()}))
      bar.update(args.chunk)
      bar.set_postfix(area=f"{o['area'][-1]:.1f}m²")
  wall = time.time() - t0
  o = {k: np.concatenate([x[k] for x in outs])[: args.steps] for k in outs[0]}
  free = float(scene.free_area)
  inside = float((np.asarray(scene.occupancy) != 0).sum() * 0.05**2)
  poses = np.concatenate([start_pose[None], o["pose"]])
  odo = np.concatenate([start_pose[None], o["odometry"]])
  drift = np.linalg.norm(odo[-1, :2] - poses[-1, :2])
  summary = dict(
      scene=f"{args.family}/{args.split}/{args.index}", agent="scripted depth explorer",
      steps=int(args.steps), collisions=int(o["collided"].sum()),
      area_seen_m2=round(float(o["area"][-1]), 3),
      area_seen_percent=round(100.0 * float(o["area"][-1]) / inside, 2),
      apartment_area_m2=round(inside, 3), free_area_m2=round(free, 3),
      path_length_m=round(float(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).sum()), 3),
      odometry_final_error_m=round(float(drift), 4), noise_scale=args.noise, seed=args.seed,
      wall_seconds=round(wall, 2), compile_and_first_chunk_seconds=round(compile_s, 2),
      device=jax.devices()[0].device_kind)
  from jaxplore.report.episode import write_report
  report = write_report(out, scene, summary, poses, o["area"], frames,
                        env.config.camera.max_depth)
  summary["report"] = report
  return summary
