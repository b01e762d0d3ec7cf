"""Evaluates a trained mapper + pose estimator against the geometric projection + raw odometry.

  python scripts/eval_mapper.py --checkpoint weights/mapper-cpu-small --family small --episodes 4 \
      --steps 1000 --csv benchmarks/results/mapper_eval.csv
  python scripts/eval_mapper.py --checkpoint none --family large --episodes 2
  python scripts/eval_mapper.py --checkpoint none --pose-reference previous
  python scripts/eval_mapper.py --checkpoint weights/mapper-cpu-small --pose-input local

Episodes: the scripted explorer on validation apartments 0..N-1 of the family, `--steps`
steps each, noise on (`EnvConfig` defaults, `--noise` scales it), one robot per apartment,
the N episodes batched with `jax.vmap` through exactly the code `jaxplore explore` runs
(`explore.load_mapping`, `_init_maps`, `_chunk_fn`, `_map_metrics`, `_pose_errors`; only the
vmap and the host loop are new here). Pipelines:
  * "projection": `--mapper-checkpoint none`, the geometric projection of the depth
    registered at the raw-odometry pose (its pose errors ARE the raw odometry's);
  * "scan-match" (unless --no-scan-match): `--mapper-checkpoint scan-match`, the same
    projection with the parameter-free scan-matching pose estimator (`pose.scan_match`);
  * "neural" (when --checkpoint is given): the checkpoint's mapper + pose estimator; its
    pose estimator sees `--pose-input` (`navigator_maps.NavMapConfig.pose_input`): the depth
    projection, against a second global map of projections (default: the scan matcher
    needs sharp maps), or the mapper's own local maps.
The pose estimators match their input against `--pose-reference` (`navigator_maps`): the
global map seen from omega_{t-1} (default) or the previous map of the same kind; the CSV's
pipeline column reads e.g. "scan-match/global", "neural/global/projection".
All pipelines see the same episodes (same keys; the scripted policy reads only the true
depth, so the trajectories are identical).

Metrics at the end of each episode, in the global-map frame, averaged over episodes
(`mapping.metrics`, OccAnt definitions): IoU (mean of free/occupied IoU), Acc (m², correctly
mapped cells), AS (m², area seen by the oracle map: true depth at the TRUE pose, built with
the pipeline's local-map window). Pose: final and mean over the episode of the position (m)
and heading (deg) error of the pipeline's pose estimate vs. the true pose; the raw-odometry
errors of the same episodes are reported on every row as the reference.

Prints a table and appends one CSV row per pipeline (device, commit, command).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxplore import explore
from jaxplore.bench import common
from jaxplore import geometry
from jaxplore.mapping import navigator_maps
from jaxplore.mapping import pose as pose_lib
from jaxplore.nav import scripted
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

POSE_KEYS = ("final_m", "final_deg", "mean_m", "mean_deg")


def run_pipeline(env: LocoBotEnv, scenes, keys: jax.Array, choice: str, steps: int,
                 chunk: int, pose_reference: str = "global", pose_input: str = "local",
                 pose_estimator: str = "checkpoint", progress: bool = True) -> dict:
  """Rolls out B episodes with one mapping pipeline; returns per-episode metrics.

  Args:
    env: the (unbatched) env.
    scenes: a batch of scenes [B, ...] (jnp arrays).
    keys: [B] PRNG keys, one per episode (same role as explore's --seed key).
    choice: 'none' (geometric + odometry) or a checkpoint folder (explore's
      --mapper-checkpoint).
    steps, chunk: episode length and the steps per compiled scan.
    pose_reference: the pose estimator's reference map ('global' or 'previous').
    pose_input: what a checkpoint's pose estimator sees ('local' or 'projection'; ignored
      by the geometric choices, `explore.load_mapping`).
    pose_estimator: 'checkpoint' (its own) or 'scan-match' (the parameter-free scan matcher
      with the default `ScanMatchConfig` in its place, to compare mappers at equal pose).
    progress: a tqdm bar over the compiled chunks (stderr).

  Returns:
    {'name', 'iou' [B], 'acc_m2' [B], 'as_m2' [B], 'pose_<k>' [B], 'odometry_<k>' [B]
     (k in POSE_KEYS), 'wall_s', 'compile_s'}.
  """
  map_cfg, models = explore.load_mapping(choice, env.config.camera, pose_input=pose_input)
  map_cfg = dataclasses.replace(map_cfg, pose_reference=pose_reference)
  params = models["params"]
  if pose_estimator == "scan-match" and models["map_fn"] is not None:
    models = dict(models, pose_fn=pose_lib.scan_match_pose_fn(map_cfg.local),
                  name=models["name"] + ", scan-match pose")
    params = {"mapper": params["mapper"], "pose": None}
  b = keys.shape[0]
  t0 = time.time()
  k_reset, k_run = jax.vmap(jax.random.split, out_axes=1)(keys)
  state = jax.jit(jax.vmap(env.reset))(k_reset, scenes)
  start_pose = np.asarray(state.pose)
  init = explore._init_maps(env, map_cfg, models["map_fn"], models["pose_fn"])
  ms, mo = jax.jit(jax.vmap(init, in_axes=(0, None)))(state, params)
  policy = jax.vmap(lambda _: scripted.init())(jnp.arange(b))
  carry = (state, policy, ms, mo)
  run = explore._chunk_fn(env, chunk, map_cfg, models["map_fn"], models["pose_fn"])
  run = jax.jit(jax.vmap(run, in_axes=(0, 0, None)), donate_argnums=0)
  outs, compile_s = [], None
  n_chunks = -(-steps // chunk)
  for _ in tqdm(range(n_chunks), desc=f"{choice if len(choice) < 24 else '...' + choice[-21:]}",
                unit="chunk", leave=False, disable=not progress):
    k_run, k = jax.vmap(jax.random.split, out_axes=1)(k_run)
    carry, o = run(carry, k, params)
    o = jax.device_get({n: o[n] for n in ("pose", "odometry", "est_pose")})
    if compile_s is None:
      compile_s = time.time() - t0
    outs.append(o)
  o = {n: np.concatenate([x[n] for x in outs], axis=1)[:, :steps] for n in outs[0]}
  cfg = map_cfg.global_
  _, mm = jax.vmap(lambda p, q, occ, sp: explore._map_metrics(p, q, occ, sp, cfg))(
      carry[2].global_map, carry[3].global_map, scenes.occupancy, jnp.asarray(start_pose))
  mm = jax.device_get(mm)
  wall = time.time() - t0
  res = dict(name=models["name"], iou=mm["q"]["iou"], acc_m2=mm["q"]["acc_m2"],
             as_m2=mm["area"]["as_m2"], wall_s=wall, compile_s=compile_s)
  per = {f"{p}_{k}": [] for p in ("pose", "odometry") for k in POSE_KEYS}
  for i in range(b):
    # As explore: trajectories t = 0..T in the map frame (omega_0 = start = map centre).
    poses = np.concatenate([start_pose[i][None], o["pose"][i]])
    odo = np.concatenate([start_pose[i][None], o["odometry"][i]])
    true_map = np.asarray(geometry.world_to_map_pose(jnp.asarray(poses),
                                                     jnp.asarray(start_pose[i])))
    odo_map = np.asarray(geometry.world_to_map_pose(jnp.asarray(odo), jnp.asarray(odo[0])))
    est_map = np.concatenate([np.zeros((1, 3), np.float32), o["est_pose"][i]])
    for prefix, traj in (("pose", est_map), ("odometry", odo_map)):
      for k, v in explore._pose_errors(traj, true_map).items():
        per[f"{prefix}_{k}"].append(v)
  res.update({k: np.asarray(v) for k, v in per.items()})
  return res


def main(argv=None) -> list[dict]:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--checkpoint", default="weights/mapper-cpu-small",
                  help="a `jaxplore train mapper` workdir (or weights/mapper-cpu-small), or 'none'")
  ap.add_argument("--family", choices=("small", "large"), default="small")
  ap.add_argument("--episodes", type=int, default=4, help="val apartments 0..N-1")
  ap.add_argument("--steps", type=int, default=1000)
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--noise", type=float, default=1.0)
  ap.add_argument("--chunk", type=int, default=50, help="steps per compiled scan")
  ap.add_argument("--scan-match", action=argparse.BooleanOptionalAction, default=True,
                  help="also run the parameter-free scan-matching pose estimator")
  ap.add_argument("--pose-reference", choices=("global", "previous"), default="global",
                  help="what the pose estimators match l_t against (navigator_maps)")
  ap.add_argument("--pose-input", choices=("local", "projection"), default="projection",
                  help="what the neural pipeline's pose estimator sees: the depth projection "
                       "(default) or the mapper's local maps (navigator_maps)")
  ap.add_argument("--pose-estimator", choices=("checkpoint", "scan-match"),
                  default="checkpoint",
                  help="the neural pipeline's pose estimator: the checkpoint's, or the "
                       "parameter-free scan matcher (compares mappers at equal pose)")
  ap.add_argument("--csv", default=None, help="append one row per pipeline to this CSV")
  args = ap.parse_args(argv)
  if args.episodes < 1 or args.steps < 1 or args.chunk < 1:
    raise SystemExit("--episodes, --steps and --chunk must be >= 1")
  n = generate.num_scenes(args.family, "val")
  if args.episodes > n:
    raise SystemExit(f"--episodes={args.episodes}: {args.family}/val has {n} apartments")

  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=args.noise)))
  scenes = jax.tree.map(jnp.asarray,
                        generate.generate_batch(args.family, "val", range(args.episodes)))
  keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
  pipelines = [("projection", "none")]
  if args.scan_match:
    pipelines.append(("scan-match", "scan-match"))
  if args.checkpoint not in ("none", ""):
    pipelines.append(("neural", args.checkpoint))

  rows = []
  for label, choice in pipelines:
    pose_input = args.pose_input if label == "neural" else "local"
    r = run_pipeline(env, scenes, keys, choice, args.steps, args.chunk, args.pose_reference,
                     pose_input, args.pose_estimator)
    if label == "neural":
      label = f"neural/{args.pose_reference}/{args.pose_input}"
      if args.pose_estimator != "checkpoint":
        label += f"/{args.pose_estimator}"
    elif label != "projection":
      label = f"{label}/{args.pose_reference}"
    rows.append(dict(
        device=f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        family=args.family, split="val", episodes=args.episodes, steps=args.steps,
        seed=args.seed, noise=args.noise, pipeline=label, mapper=r["name"],
        iou=round(float(r["iou"].mean()), 4), acc_m2=round(float(r["acc_m2"].mean()), 3),
        as_m2=round(float(r["as_m2"].mean()), 3),
        **{f"pose_{k}": round(float(r[f"pose_{k}"].mean()), 4) for k in POSE_KEYS},
        **{f"odometry_{k}": round(float(r[f"odometry_{k}"].mean()), 4) for k in POSE_KEYS},
        wall_s=round(r["wall_s"], 1), compile_s=round(r["compile_s"], 1)))

  head = ("pipeline", "iou", "acc_m2", "as_m2", "pose_final_m", "pose_mean_m",
          "pose_final_deg", "pose_mean_deg", "odometry_final_m", "odometry_mean_m",
          "odometry_final_deg", "odometry_mean_deg", "wall_s")
  print(f"\n{args.family}/val, {args.episodes} episodes x {args.steps} steps, noise "
        f"{args.noise}, {rows[0]['device']}")
  print(" | ".join(head))
  for r in rows:
    print(" | ".join(str(r[h]) for h in head))
  command = "python scripts/eval_mapper.py " + " ".join(sys.argv[1:] if argv is None else argv)
  return common.finish(rows, command, args.csv, print_json=False)


if __name__ == "__main__":
  main()
