"""`jaxplore evaluate mapper`: whole-episode map and pose quality of the mapping pipelines.

    jaxplore evaluate mapper --checkpoint weights/mapper --family small --episodes 16 \
        --steps 1000 --csv benchmarks/results/mapper_eval.csv

Episodes: the scripted explorer on validation apartments 0..N-1 of the family, `steps`
steps each, noise on (`EnvConfig` defaults, `noise` scales it), one robot per apartment, the
N episodes batched through the agent rollout (`nav.rollout`, the code `jaxplore explore`
runs). Pipelines (`mapping.pipelines.select_mapping`):
  * "projection": the geometric projection of the depth registered at the raw-odometry
    pose (its pose errors ARE the raw odometry's);
  * "scan-match" (unless scan_match=False): the same projection with the parameter-free
    scan-matching pose estimator;
  * "neural" (when a checkpoint is given): its mapper + pose estimator; its pose estimator
    sees `pose_input` (the depth projection against a second global map of projections —
    the default, the scan matcher needs sharp maps — or the mapper's own local maps).
The pose estimators match their input against `pose_reference` (`navigator_maps`): the
global map seen from omega_{t-1} (default) or the previous map of the same kind. All
pipelines see the same episodes (same keys; the scripted policy reads only the true depth, so
the trajectories are identical).

Metrics at the end of each episode, in the global-map frame, averaged over episodes
(`mapping.metrics`, OccAnt definitions): IoU (mean of free/occupied IoU), Acc (m², correctly
mapped cells), AS (m², area seen by the oracle map: true depth at the TRUE pose, built with
the pipeline's local-map window). Pose: final and mean over the episode of the position (m)
and heading (deg) error of the pipeline's estimate vs the true pose; the raw-odometry errors
of the same episodes are on every row as the reference.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxplore import geometry
from jaxplore.mapping import metrics, pipelines, registration
from jaxplore.mapping import pose as pose_lib
from jaxplore.nav import rollout, scripted
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

POSE_KEYS = ("final_m", "final_deg", "mean_m", "mean_deg")


@functools.partial(jax.jit, static_argnums=(4,))
def episode_map_metrics(pred_map, oracle_map, occupancy, start_pose, cfg):
  """Map metrics of an episode's end, in its map frame: (GT codes [M, M], metric dict).

  Args:
    pred_map, oracle_map: [M, M, 2] stored maps (the agent's, and the true-depth one).
    occupancy: [G, G] uint8 scene grid; start_pose: [3] true start pose (world).
    cfg: the `GlobalMapConfig` of both maps (static).

  Returns:
    gt [M, M] uint8 codes; {'q': map_quality over the apartment, 'q_seen': the same over
    the cells the oracle saw, 'area': AS of the oracle map, 'belief': AS of the agent's
    own explored channel}.
  """
  gt = registration.gt_occupancy_to_global(occupancy, start_pose, cfg)
  q = metrics.map_quality(pred_map, gt, cfg.cell_size)
  seen = registration.decode_map(oracle_map[..., 1]) > 0.5
  q_seen = metrics.map_quality(pred_map, gt, cfg.cell_size, valid=seen)
  area = metrics.area_seen(oracle_map[..., 1], gt, cfg.cell_size)
  belief = metrics.area_seen(pred_map[..., 1], gt, cfg.cell_size)
  return gt, dict(q=q, q_seen=q_seen, area=area, belief=belief)


def pose_errors(pred: np.ndarray, true: np.ndarray) -> dict:
  """Final and mean position (m) and heading (deg) errors of [T, 3] map-frame poses."""
  t = np.asarray(pose_lib.translation_error(pred, true))
  r = np.asarray(pose_lib.rotation_error(pred, true))
  return dict(final_m=round(float(t[-1]), 4), mean_m=round(float(t.mean()), 4),
              final_deg=round(float(r[-1]), 3), mean_deg=round(float(r.mean()), 3))


def map_frame_trajectories(start_pose: np.ndarray, poses: np.ndarray, odometry: np.ndarray,
                           est_pose: np.ndarray) -> dict[str, np.ndarray]:
  """[T+1, 3] trajectories t = 0..T in the map frame (omega_0 = start = map centre).

  Args:
    start_pose: [3] true start pose (world); poses, odometry: [T, 3] true pose and reading
      after each step (world / sensor frame); est_pose: [T, 3] estimate (map frame).
  """
  poses = np.concatenate([start_pose[None], poses])
  odo = np.concatenate([start_pose[None], odometry])
  return dict(
      true=np.asarray(geometry.world_to_map_pose(jnp.asarray(poses), jnp.asarray(start_pose))),
      estimate=np.concatenate([np.zeros((1, 3), np.float32), est_pose]),
      odometry=np.asarray(geometry.world_to_map_pose(jnp.asarray(odo), jnp.asarray(odo[0]))))


def explorer_agent(env, pipeline: pipelines.Pipeline) -> rollout.Agent:
  """The scripted explorer mapping with `pipeline`, plus the oracle map (explore, eval)."""
  return rollout.Agent(env=env, policy=scripted.make_policy(env.config.camera),
                       policy_init=scripted.init,
                       mapping=rollout.Mapping(pipeline.cfg, pipeline.map_fn,
                                               pipeline.pose_fn),
                       oracle=True)


def record_poses(prev: rollout.AgentState, new: rollout.AgentState) -> dict:
  """Per-step outputs of explore and the mapper eval."""
  e = new.env
  return dict(pose=e.pose, odometry=e.odometry, est_pose=new.maps.pose, collided=e.collided,
              area=e.metrics["area_seen_m2"])


def run_pipeline(env: LocoBotEnv, scenes, keys: jax.Array, pipeline: pipelines.Pipeline,
                 steps: int, chunk: int, progress: bool = True, label: str = "") -> dict:
  """Rolls out B episodes with one mapping pipeline; returns per-episode metrics.

  Args:
    env: the (unbatched) env.
    scenes: a batch of scenes [B, ...] (jnp arrays).
    keys: [B] PRNG keys, one per episode: split(key) gives (env reset key, agent stream).
    pipeline: the mapping pipeline (`pipelines.select_mapping`).
    steps, chunk: episode length and the steps per compiled scan.
    progress: a tqdm bar over the compiled chunks (stderr).

  Returns:
    {'name', 'iou' [B], 'acc_m2' [B], 'as_m2' [B], 'pose_<k>' [B], 'odometry_<k>' [B]
     (k in POSE_KEYS), 'wall_s', 'compile_s'}.
  """
  agent = explorer_agent(env, pipeline)
  t0 = time.time()
  k_reset, k_run = jax.vmap(jax.random.split, out_axes=1)(keys)
  state = jax.jit(rollout.batched(functools.partial(rollout.reset, agent), shared=(3,)))(
      k_reset, k_run, scenes, pipeline.params)
  start_pose = np.asarray(state.env.pose)
  run = jax.jit(rollout.batched(functools.partial(rollout.rollout, agent, steps=chunk,
                                                  record=record_poses), shared=(1,)),
                donate_argnums=0)
  outs, compile_s = [], None
  for _ in tqdm(range(-(-steps // chunk)), desc=label or pipeline.name[:24], unit="chunk",
                leave=False, disable=not progress):
    state, o = run(state, pipeline.params)
    o = jax.device_get({n: o[n] for n in ("pose", "odometry", "est_pose")})
    if compile_s is None:
      compile_s = time.time() - t0
    outs.append(o)
  o = {n: np.concatenate([x[n] for x in outs], axis=1)[:, :steps] for n in outs[0]}
  cfg = pipeline.cfg.global_
  _, mm = jax.vmap(lambda p, q, occ, sp: episode_map_metrics(p, q, occ, sp, cfg))(
      state.maps.global_map, state.oracle.global_map, scenes.occupancy,
      jnp.asarray(start_pose))
  mm = jax.device_get(mm)
  res = dict(name=pipeline.name, iou=mm["q"]["iou"], acc_m2=mm["q"]["acc_m2"],
             as_m2=mm["area"]["as_m2"], wall_s=time.time() - t0, compile_s=compile_s)
  per = {f"{p}_{k}": [] for p in ("pose", "odometry") for k in POSE_KEYS}
  for i in range(keys.shape[0]):
    traj = map_frame_trajectories(start_pose[i], o["pose"][i], o["odometry"][i],
                                  o["est_pose"][i])
    for prefix, name in (("pose", "estimate"), ("odometry", "odometry")):
      for k, v in pose_errors(traj[name], traj["true"]).items():
        per[f"{prefix}_{k}"].append(v)
  res.update({k: np.asarray(v) for k, v in per.items()})
  return res


@dataclasses.dataclass(frozen=True)
class MapperEvalConfig:
  """What `jaxplore evaluate mapper` runs (module docstring)."""
  checkpoint: str = "weights/mapper"   # a mapper workdir, or "none" (geometric rows only)
  family: Literal["small", "large"] = "small"
  episodes: int = 4                    # val apartments 0..N-1
  steps: int = 1000
  seed: int = 0
  noise: float = 1.0
  chunk: int = 50                      # steps per compiled scan
  scan_match: bool = True              # also run the parameter-free scan matcher
  pose_reference: Literal["global", "previous"] = "global"
  pose_input: Literal["local", "projection"] = "projection"
  # The neural pipeline's pose estimator: its own, or the scan matcher (mappers compared
  # at equal pose).
  pose_estimator: Literal["checkpoint", "scan-match"] = "checkpoint"

  def __post_init__(self):
    if self.episodes < 1 or self.steps < 1 or self.chunk < 1:
      raise ValueError(f"episodes={self.episodes}, steps={self.steps} and chunk="
                       f"{self.chunk} must be >= 1")
    n = generate.num_scenes(self.family, "val")
    if self.episodes > n:
      raise ValueError(f"episodes={self.episodes}: {self.family}/val has {n} apartments")


def evaluate_mapper(cfg: MapperEvalConfig, progress: bool = True) -> list[dict]:
  """One row per pipeline (module docstring), averaged over the episodes."""
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=cfg.noise)))
  scenes = jax.tree.map(jnp.asarray,
                        generate.generate_batch(cfg.family, "val", range(cfg.episodes)))
  keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.episodes)
  choices = [("projection", "none")]
  if cfg.scan_match:
    choices.append(("scan-match", "scan-match"))
  if cfg.checkpoint not in ("none", ""):
    choices.append(("neural", cfg.checkpoint))
  device = jax.devices()[0]
  rows = []
  for label, choice in choices:
    pipeline = pipelines.select_mapping(
        choice, env.config.camera, pose_input=cfg.pose_input if label == "neural" else "local")
    pipeline = pipeline._replace(cfg=dataclasses.replace(pipeline.cfg,
                                                         pose_reference=cfg.pose_reference))
    if cfg.pose_estimator == "scan-match" and pipeline.map_fn is not None:
      pipeline = pipeline._replace(pose_fn=pose_lib.scan_match_pose_fn(pipeline.cfg.local),
                                   params={"mapper": pipeline.params["mapper"], "pose": None},
                                   name=pipeline.name + ", scan-match pose")
    r = run_pipeline(env, scenes, keys, pipeline, cfg.steps, cfg.chunk, progress,
                     label=choice if len(choice) < 24 else "..." + choice[-21:])
    if label == "neural":
      label = f"neural/{cfg.pose_reference}/{cfg.pose_input}"
      if cfg.pose_estimator != "checkpoint":
        label += f"/{cfg.pose_estimator}"
    elif label != "projection":
      label = f"{label}/{cfg.pose_reference}"
    rows.append(dict(
        device=f"{device.platform}:{device.device_kind}", family=cfg.family, split="val",
        episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed, noise=cfg.noise,
        pipeline=label, mapper=r["name"], iou=round(float(r["iou"].mean()), 4),
        acc_m2=round(float(r["acc_m2"].mean()), 3), as_m2=round(float(r["as_m2"].mean()), 3),
        **{f"pose_{k}": round(float(r[f"pose_{k}"].mean()), 4) for k in POSE_KEYS},
        **{f"odometry_{k}": round(float(r[f"odometry_{k}"].mean()), 4) for k in POSE_KEYS},
        wall_s=round(r["wall_s"], 1), compile_s=round(r["compile_s"], 1)))
  return rows


TABLE_COLUMNS = ("pipeline", "iou", "acc_m2", "as_m2", "pose_final_m", "pose_mean_m",
                 "pose_final_deg", "pose_mean_deg", "odometry_final_m", "odometry_mean_m",
                 "odometry_final_deg", "odometry_mean_deg", "wall_s")


def format_table(rows: list[dict], cfg: MapperEvalConfig) -> str:
  head = (f"{cfg.family}/val, {cfg.episodes} episodes x {cfg.steps} steps, noise "
          f"{cfg.noise}, {rows[0]['device']}")
  lines = [head, " | ".join(TABLE_COLUMNS)]
  lines += [" | ".join(str(r[h]) for h in TABLE_COLUMNS) for r in rows]
  return "\n".join(lines)
