"""`jaxplore explore`: one agent explores one apartment, maps it; writes a report folder.

    jaxplore explore [--config configs/explore/default.py] [--steps 300] [--config.key=value]

The agent (`nav.rollout`) is the scripted depth explorer mapping as it goes with the
pipeline `--mapper-checkpoint` selects (`mapping.pipelines`: the shipped neural mapper and
pose estimator by default), plus the oracle map (true depth at the TRUE pose, the paper's
reference for "area seen"). Each chunk of `chunk` steps is one compiled `lax.scan`
(compiled once, reused for every chunk); the host loop between chunks only moves outputs
to the host for the progress bar, the captions and the report.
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

from jaxplore.caption import live
from jaxplore.eval import mapper as mapper_eval
from jaxplore.mapping import pipelines, registration
from jaxplore.nav import rollout
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
  """One explore episode; `configs/explore/default.py` is built from these defaults."""
  family: str = "small"
  split: str = "val"
  index: int = 0
  steps: int = 300
  seed: int = 0
  out: str = ""            # report folder; "" = runs/explore-<time>
  noise: float = 1.0       # actuation / odometry noise multiplier (0 = noise-free)
  frame_every: int = 50    # steps between report frames
  chunk: int = 25          # steps per compiled scan
  # "auto" | "none" | "scan-match" | a `jaxplore train mapper` workdir (mapping.pipelines).
  mapper_checkpoint: str = "auto"
  # Captions of the view at the end of every chunk until the speaker policies exist:
  # "auto" uses weights/captioner/ if it holds a checkpoint, "none" none, else a workdir.
  captioner_checkpoint: str = "auto"
  # What a checkpoint's pose estimator sees (`pipelines.select_mapping`): auto | local |
  # projection.
  pose_input: str = "auto"

  def __post_init__(self):
    if self.family not in ("small", "large"):
      raise ValueError(f"--family={self.family!r}: choose small or large")
    if self.split not in ("train", "val", "test"):
      raise ValueError(f"--split={self.split!r}: choose train, val or test")
    if self.steps < 1:
      raise ValueError(f"--steps={self.steps} must be >= 1")
    if self.chunk < 1 or self.frame_every < 1:
      raise ValueError("--chunk and --frame-every must be >= 1")


def explore(cfg: ExploreConfig) -> dict:
  """Runs the episode and writes the report; returns the summary (episode.json)."""
  out = cfg.out or os.path.join("runs", "explore-" + time.strftime("%Y%m%d-%H%M%S"))
  scene = generate.generate_scene(cfg.family, cfg.split, cfg.index)
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=cfg.noise)))
  pipeline = pipelines.select_mapping(cfg.mapper_checkpoint, env.config.camera,
                                      pose_input=cfg.pose_input)
  agent = mapper_eval.explorer_agent(env, pipeline)
  params = pipeline.params
  key, k_reset = jax.random.split(jax.random.PRNGKey(cfg.seed))
  t0 = time.time()
  state = jax.jit(functools.partial(rollout.reset, agent))(
      k_reset, key, jax.tree.map(jnp.asarray, scene), params)
  start_pose = np.asarray(state.env.pose)
  run = jax.jit(functools.partial(rollout.rollout, agent, steps=cfg.chunk,
                                  record=mapper_eval.record_poses), donate_argnums=0)
  captioner_path = live.resolve(cfg.captioner_checkpoint)
  speaker = live.LiveCaptioner(captioner_path, batch=1) if captioner_path else None
  captions = []

  def observe(step, obs):
    frame = dict(step=step, **{k: np.asarray(v) for k, v in obs.items()})
    if speaker is not None:
      frame["caption"] = speaker(frame["rgb"][None])[0]
      captions.append(dict(step=step, caption=frame["caption"]))
      tqdm.write(f"step {step}: {frame['caption']}")
    return frame

  outs, frames = [], [observe(0, state.env.obs)]
  n_chunks = -(-cfg.steps // cfg.chunk)
  compile_s = None
  with tqdm(total=n_chunks * cfg.chunk, desc="exploring", unit="step") as bar:
    for i in range(n_chunks):
      state, o = run(state, params)
      o = jax.device_get(o)
      if compile_s is None:
        compile_s = time.time() - t0
      outs.append(o)
      step = (i + 1) * cfg.chunk
      if speaker is not None or step // cfg.frame_every > (step - cfg.chunk) // cfg.frame_every:
        frames.append(observe(step, state.env.obs))
      bar.update(cfg.chunk)
      bar.set_postfix(area=f"{o['area'][-1]:.1f}m²")
  wall = time.time() - t0
  o = {k: np.concatenate([x[k] for x in outs])[: cfg.steps] for k in outs[0]}
  free = float(scene.free_area)
  inside = float((np.asarray(scene.occupancy) != 0).sum() * 0.05**2)
  poses = np.concatenate([start_pose[None], o["pose"]])
  traj = mapper_eval.map_frame_trajectories(start_pose, o["pose"], o["odometry"], o["est_pose"])
  drift = np.linalg.norm(o["odometry"][-1, :2] - o["pose"][-1, :2])
  pred_map, oracle_map = state.maps.global_map, state.oracle.global_map
  gt_map, mm = mapper_eval.episode_map_metrics(pred_map, oracle_map,
                                               jnp.asarray(scene.occupancy),
                                               jnp.asarray(start_pose), pipeline.cfg.global_)
  mm = jax.tree.map(float, jax.device_get(mm))
  est_err = mapper_eval.pose_errors(traj["estimate"], traj["true"])
  odo_err = mapper_eval.pose_errors(traj["odometry"], traj["true"])
  summary = dict(
      scene=f"{cfg.family}/{cfg.split}/{cfg.index}", agent="scripted depth explorer",
      steps=int(cfg.steps), collisions=int(o["collided"].sum()),
      area_seen_m2=round(float(o["area"][-1]), 3),
      area_seen_percent=round(100.0 * float(o["area"][-1]) / inside, 2),
      apartment_area_m2=round(inside, 3), free_area_m2=round(free, 3),
      path_length_m=round(float(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).sum()), 3),
      odometry_final_error_m=round(float(drift), 4), noise_scale=cfg.noise, seed=cfg.seed,
      mapper=pipeline.name,
      map_iou=round(mm["q"]["iou"], 4), map_iou_free=round(mm["q"]["iou_free"], 4),
      map_iou_occupied=round(mm["q"]["iou_occupied"], 4),
      map_acc_m2=round(mm["q"]["acc_m2"], 3),
      map_iou_in_seen_area=round(mm["q_seen"]["iou"], 4),
      map_as_m2=round(mm["area"]["as_m2"], 3), map_as_percent=round(mm["area"]["as_pct"], 2),
      map_belief_explored_m2=round(mm["belief"]["as_m2"], 3),
      **{f"pose_{k}": v for k, v in est_err.items()},
      **{f"odometry_{k}": v for k, v in odo_err.items()},
      # The pose map (pose_input="projection") is a second global map.
      map_bytes_per_env=registration.global_map_bytes(pipeline.cfg.global_)
      * (2 if pipeline.cfg.pose_input == "projection" else 1),
      wall_seconds=round(wall, 2), compile_and_first_chunk_seconds=round(compile_s, 2),
      device=jax.devices()[0].device_kind,
      captioner=captioner_path or "none (no captioner weights)", captions=captions)
  from jaxplore.report.episode import mapping_section, write_report
  os.makedirs(out, exist_ok=True)
  section = mapping_section(out, np.asarray(registration.decode_map(pred_map)),
                            np.asarray(gt_map), traj, pipeline.cfg.global_.cell_size, summary)
  report = write_report(out, scene, summary, poses, o["area"], frames,
                        env.config.camera.max_depth, extra_sections=[section])
  summary["report"] = report
  return summary
