"""`jaxplore explore`: one agent explores one apartment, maps it; writes a report folder.

Inside the jitted rollout the agent maps as it goes (`mapping.navigator_maps.map_step`): the
trained mapper + pose estimator when weights are found (`--mapper-checkpoint`, else
`weights/mapper/` when it holds a checkpoint), otherwise the geometric projection of the depth
registered at the raw-odometry pose. A second, oracle map (true depth at the TRUE pose, the
paper's reference for "area seen") is built next to it for the AS metric.

The host loop here is not jitted on purpose: it only moves chunks of the jitted rollout to the
host for the progress bar and the report. Each chunk of `chunk` steps is one compiled
`lax.scan` (compiled once, reused for every chunk).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import time
import typing

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxplore import geometry
from jaxplore.mapping import metrics, navigator_maps, pose as pose_lib
from jaxplore.caption import live
from jaxplore.mapping import registration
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
  # "auto": weights/mapper/ if it holds a checkpoint, else the geometric mapper with the
  # scan-matching pose estimator ("scan-match"); "none": the geometric mapper with raw
  # odometry; else a training workdir (with checkpoints/).
  mapper_checkpoint: str | None = "auto"
  # Captions of the view at the end of every chunk (every `chunk` steps) until the speaker
  # policies exist: "auto" uses weights/captioner/ if it holds a checkpoint, "none" none.
  captioner_checkpoint: str | None = "auto"
  # What a checkpoint's pose estimator sees (`navigator_maps.NavMapConfig.pose_input`):
  # "local" its mapper's maps, "projection" the depth projection (the geometric choices
  # always see the projection); "auto": "projection" for a scan-matching estimator without
  # a CNN head (it needs sharp maps), else "local" (what a CNN estimator was trained on).
  pose_input: str = "auto"


DEFAULT_WEIGHTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                               "weights", "mapper")


def _has_checkpoint(workdir: str) -> bool:
  return os.path.isdir(os.path.join(workdir, "checkpoints"))


def load_mapping(choice: str | None, camera, *, pose_input: str = "auto"
                 ) -> tuple[navigator_maps.NavMapConfig, dict]:
  """Resolves --mapper-checkpoint to (pipeline config, {'params', 'map_fn', 'pose_fn', 'name'}).

  'none': params / map_fn / pose_fn are None (geometric mapper, raw odometry).
  'scan-match' (and 'auto' when weights/mapper/ holds no checkpoint): the geometric mapper
  with the parameter-free scan-matching pose estimator (`pose.scan_match_delta`, default
  `ScanMatchConfig`, against the global map; 0.29x the final position error of raw odometry
  over 1000-step episodes, benchmarks/README.md).
  pose_input ('auto' | 'local' | 'projection', `NavMapConfig.pose_input`) is used with a
  checkpoint only: the geometric choices' pose estimator sees the projection anyway, and a
  second global map of projections would duplicate their global map. 'auto' picks
  'projection' for a scan-matching estimator without a CNN head, else 'local'.
  """
  choices = ("auto",) + typing.get_args(navigator_maps.PoseInput)
  if pose_input not in choices:
    raise ValueError(f"pose_input must be one of {choices}; got {pose_input!r}")
  if choice == "scan-match":
    from jaxplore.mapping import pose as pose_lib
    cfg = navigator_maps.NavMapConfig(camera=camera, pose_reference="global")
    return cfg, dict(params={"pose": None}, map_fn=None,
                     pose_fn=pose_lib.scan_match_pose_fn(cfg.local),
                     name="geometric projection + scan matching")
  if choice in (None, "", "none"):
    path = None
  elif choice == "auto":
    if not _has_checkpoint(DEFAULT_WEIGHTS):
      return load_mapping("scan-match", camera)
    path = DEFAULT_WEIGHTS
  else:
    if not _has_checkpoint(choice):
      raise ValueError(f"--mapper-checkpoint={choice}: no checkpoints/ folder there; pass a "
                       "`jaxplore train mapper` workdir, or 'none' for the geometric mapper")
    path = choice
  if path is None:
    return (navigator_maps.NavMapConfig(camera=camera),
            dict(params=None, map_fn=None, pose_fn=None,
                 name="geometric projection + raw odometry"))
  from jaxplore.mapping.projection import LocalMapConfig
  from jaxplore.train import checkpoint
  map_fn, pose_fn, params, side = checkpoint.load_mapping_models(path)
  if pose_input == "auto":
    scan_only = (side["pose"].get("scan_match") is not None
                 and not side["pose"].get("learn_residual", True))
    pose_input = "projection" if scan_only else "local"
  local = checkpoint.config_from_json(LocalMapConfig, side["mapper"].get("local", {}))
  cam = side["mapper"].get("camera", {})
  for k in ("rows", "width", "hfov_deg", "height"):
    if k in cam and not np.isclose(float(cam[k]), float(getattr(camera, k))):
      raise ValueError(f"--mapper-checkpoint={path}: the mapper was trained for camera "
                       f"{k}={cam[k]}, the env renders {k}={getattr(camera, k)}")
  name = f"checkpoint {path}" + (", pose on the projection" if pose_input == "projection"
                                 else "")
  return (navigator_maps.NavMapConfig(camera=camera, local=local, pose_input=pose_input),
          dict(params=params, map_fn=map_fn, pose_fn=pose_fn, name=name))


def _chunk_fn(env: LocoBotEnv, chunk: int, map_cfg: navigator_maps.NavMapConfig,
              map_fn=None, pose_fn=None):
  """(carry, key, params) -> (carry, per-step outputs [chunk, ...]), jitted, carry donated.

  carry = (env state, policy state, estimated-map state, oracle-map state).
  """
  camera = env.config.camera
  step_est = functools.partial(navigator_maps.map_step, cfg=map_cfg, map_fn=map_fn,
                               pose_fn=pose_fn)
  step_oracle = functools.partial(navigator_maps.map_step, cfg=navigator_maps.NavMapConfig(
      camera=camera, local=map_cfg.local, global_=map_cfg.global_))

  def run(carry, key, params):
    def body(c, k):
      st, ps, ms, mo = c
      k_policy, _ = jax.random.split(k)
      action, ps = scripted.act(ps, st.obs["depth"], k_policy, camera)
      st = env.step(st, action)
      ms = step_est(ms, st.obs, st.odometry, params)
      mo = step_oracle(mo, st.obs, st.pose)
      out = dict(pose=st.pose, odometry=st.odometry, est_pose=ms.pose, collided=st.collided,
                 area=ground_truth.area_seen(st.explored, st.scene.occupancy))
      return (st, ps, ms, mo), out
    carry, outs = jax.lax.scan(body, carry, jax.random.split(key, chunk))
    return carry, outs

  return jax.jit(run, donate_argnums=0)


def _init_maps(env: LocoBotEnv, map_cfg: navigator_maps.NavMapConfig, map_fn=None,
               pose_fn=None):
  """(state, params) -> (estimated, oracle) MapStates with the t = 0 view registered."""
  oracle_cfg = navigator_maps.NavMapConfig(camera=env.config.camera, local=map_cfg.local,
                                           global_=map_cfg.global_)

  def init(state, params):
    ms = navigator_maps.init_map_state(state.odometry, map_cfg)
    ms = navigator_maps.map_step(ms, state.obs, state.odometry, params, cfg=map_cfg,
                                 map_fn=map_fn, pose_fn=pose_fn)
    mo = navigator_maps.init_map_state(state.pose, oracle_cfg)
    mo = navigator_maps.map_step(mo, state.obs, state.pose, cfg=oracle_cfg)
    return ms, mo

  return jax.jit(init)


@functools.partial(jax.jit, static_argnums=(4,))
def _map_metrics(pred_map, oracle_map, occupancy, start_pose, cfg):
  """Map metrics of the episode's end, in the map frame: (GT codes [M, M], metric dict)."""
  gt = registration.gt_occupancy_to_global(occupancy, start_pose, cfg)
  q = metrics.map_quality(pred_map, gt, cfg.cell_size)
  seen = registration.decode_map(oracle_map[..., 1]) > 0.5
  q_seen = metrics.map_quality(pred_map, gt, cfg.cell_size, valid=seen)
  area = metrics.area_seen(oracle_map[..., 1], gt, cfg.cell_size)
  belief = metrics.area_seen(pred_map[..., 1], gt, cfg.cell_size)
  return gt, dict(q=q, q_seen=q_seen, area=area, belief=belief)


def _pose_errors(pred: np.ndarray, true: np.ndarray) -> dict:
  """Final and mean position (m) and heading (deg) errors of [T, 3] map-frame poses."""
  t = np.asarray(pose_lib.translation_error(pred, true))
  r = np.asarray(pose_lib.rotation_error(pred, true))
  return dict(final_m=round(float(t[-1]), 4), mean_m=round(float(t.mean()), 4),
              final_deg=round(float(r[-1]), 3), mean_deg=round(float(r.mean()), 3))


def explore(args: ExploreArgs) -> dict:
  if args.steps < 1:
    raise ValueError(f"--steps={args.steps} must be >= 1")
  if args.chunk < 1 or args.frame_every < 1:
    raise ValueError("--chunk and --frame-every must be >= 1")
  out = args.out or os.path.join("runs", "explore-" + time.strftime("%Y%m%d-%H%M%S"))
  scene = generate.generate_scene(args.family, args.split, args.index)
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=args.noise)))
  map_cfg, models = load_mapping(args.mapper_checkpoint, env.config.camera,
                                 pose_input=args.pose_input)
  params = models["params"]
  key = jax.random.PRNGKey(args.seed)
  key, k_reset = jax.random.split(key)
  t0 = time.time()
  state = jax.jit(env.reset)(k_reset, jax.tree.map(jnp.asarray, scene))
  start_pose = np.asarray(state.pose)
  ms, mo = _init_maps(env, map_cfg, models["map_fn"], models["pose_fn"])(state, params)
  carry = (state, scripted.init(), ms, mo)
  run = _chunk_fn(env, args.chunk, map_cfg, models["map_fn"], models["pose_fn"])
  captioner_path = live.resolve(args.captioner_checkpoint)
  speaker = live.LiveCaptioner(captioner_path, batch=1) if captioner_path else None
  captions = []

  def observe(step, obs):
    frame = dict(step=step, **{k: np.asarray(v) for k, v in obs.items()})
    if speaker is not None:
      frame["caption"] = speaker(frame["rgb"][None])[0]
      captions.append(dict(step=step, caption=frame["caption"]))
      tqdm.write(f"step {step}: {frame['caption']}")
    return frame

  outs, frames = [], [observe(0, state.obs)]
  n_chunks = -(-args.steps // args.chunk)
  compile_s = None
  with tqdm(total=n_chunks * args.chunk, desc="exploring", unit="step") as bar:
    for i in range(n_chunks):
      key, k = jax.random.split(key)
      carry, o = run(carry, k, params)
      o = jax.device_get(o)
      if compile_s is None:
        compile_s = time.time() - t0
      outs.append(o)
      step = (i + 1) * args.chunk
      if speaker is not None or step // args.frame_every > (step - args.chunk) // args.frame_every:
        frames.append(observe(step, carry[0].obs))
      bar.update(args.chunk)
      bar.set_postfix(area=f"{o['area'][-1]:.1f}m²")
  wall = time.time() - t0
  o = {k: np.concatenate([x[k] for x in outs])[: args.steps] for k in outs[0]}
  free = float(scene.free_area)
  inside = float((np.asarray(scene.occupancy) != 0).sum() * 0.05**2)
  poses = np.concatenate([start_pose[None], o["pose"]])
  odo = np.concatenate([start_pose[None], o["odometry"]])
  drift = np.linalg.norm(odo[-1, :2] - poses[-1, :2])
  # Trajectories in the global-map frame (omega_0 = start = map centre), t = 0..T.
  true_map = np.asarray(geometry.world_to_map_pose(jnp.asarray(poses), jnp.asarray(start_pose)))
  odo_map = np.asarray(geometry.world_to_map_pose(jnp.asarray(odo), jnp.asarray(odo[0])))
  est_map = np.concatenate([np.zeros((1, 3), np.float32), o["est_pose"]])
  pred_map, oracle_map = carry[2].global_map, carry[3].global_map
  gt_map, mm = _map_metrics(pred_map, oracle_map, jnp.asarray(scene.occupancy),
                            jnp.asarray(start_pose), map_cfg.global_)
  mm = jax.tree.map(float, jax.device_get(mm))
  est_err, odo_err = _pose_errors(est_map, true_map), _pose_errors(odo_map, true_map)
  summary = dict(
      scene=f"{args.family}/{args.split}/{args.index}", agent="scripted depth explorer",
      steps=int(args.steps), collisions=int(o["collided"].sum()),
      area_seen_m2=round(float(o["area"][-1]), 3),
      area_seen_percent=round(100.0 * float(o["area"][-1]) / inside, 2),
      apartment_area_m2=round(inside, 3), free_area_m2=round(free, 3),
      path_length_m=round(float(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).sum()), 3),
      odometry_final_error_m=round(float(drift), 4), noise_scale=args.noise, seed=args.seed,
      mapper=models["name"],
      map_iou=round(mm["q"]["iou"], 4), map_iou_free=round(mm["q"]["iou_free"], 4),
      map_iou_occupied=round(mm["q"]["iou_occupied"], 4),
      map_acc_m2=round(mm["q"]["acc_m2"], 3),
      map_iou_in_seen_area=round(mm["q_seen"]["iou"], 4),
      map_as_m2=round(mm["area"]["as_m2"], 3), map_as_percent=round(mm["area"]["as_pct"], 2),
      map_belief_explored_m2=round(mm["belief"]["as_m2"], 3),
      **{f"pose_{k}": v for k, v in est_err.items()},
      **{f"odometry_{k}": v for k, v in odo_err.items()},
      # The pose map (pose_input="projection") is a second global map.
      map_bytes_per_env=registration.global_map_bytes(map_cfg.global_)
      * (2 if map_cfg.pose_input == "projection" else 1),
      wall_seconds=round(wall, 2), compile_and_first_chunk_seconds=round(compile_s, 2),
      device=jax.devices()[0].device_kind,
      captioner=captioner_path or "none (no captioner weights)", captions=captions)
  from jaxplore.report.episode import mapping_section, write_report
  os.makedirs(out, exist_ok=True)
  section = mapping_section(out, np.asarray(registration.decode_map(pred_map)),
                            np.asarray(gt_map), dict(true=true_map, estimate=est_map,
                                                     odometry=odo_map),
                            map_cfg.global_.cell_size, summary)
  report = write_report(out, scene, summary, poses, o["area"], frames,
                        env.config.camera.max_depth, extra_sections=[section])
  summary["report"] = report
  return summary
