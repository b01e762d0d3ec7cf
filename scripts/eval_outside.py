"""Map quality with the outside of the apartment counted: mappers, poses and map storages.

  python scripts/eval_outside.py                                   # explore's default episode
  python scripts/eval_outside.py --checkpoint none,weights/mapper --pose true,deployed
  python scripts/eval_outside.py --family large --split test --episodes 4 --steps 1000
  python scripts/eval_outside.py --checkpoint scan-match --storage uint8,obst4_expl4,obst3_expl1
  python scripts/eval_outside.py --checkpoint weights/mapper --png runs/outside.png

Episodes: the scripted explorer on apartments first..first+N-1 of (family, split), `--steps`
steps, noise on, seeded as `jaxplore explore` seeds its one episode (episode i uses seed +
i, so episode 0 of small/val with the defaults IS explore's default episode), batched with
vmap. Every pipeline sees the same trajectories (the scripted policy reads the true depth).

Pipelines: `--checkpoint` x `--pose` x `--storage`.
  checkpoint: 'none' (the geometric projection), 'scan-match' (the projection, pose from the
    scan matcher), 'auto' or a mapper checkpoint folder (`mapping.pipelines.select_mapping`);
  pose: 'true' registers at the TRUE pose (mapping quality alone), 'deployed' at the
    pipeline's own estimate (raw odometry for 'none', else its pose estimator);
  storage: the global map's `registration.GlobalMapConfig.storage` (with
    pose_input='projection' the pose estimator's map uses it too).
The global map has the family's size (`registration.global_map_config`: 961 small, 2001
large); the oracle map (true depth at the true pose, for AS) is stored 1-bit ("expl1").

Metrics at the last step (`mapping.metrics.map_quality`, `area_seen`), averaged over the
episodes: IoU and Acc (OccAnt: apartment cells only), iou_window (outside cells count as
wrong), outside_free_m2 / outside_occupied_m2 (area predicted free / occupied beyond the
footprint), outside_free_pct (share of the predicted free area), AS, final pose error (m).
Prints a table; --json writes the rows (with per-episode values), --png the final maps of
episode 0 (predicted free / occupied / unknown over the GT footprint outline), one panel a
pipeline.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore import geometry
from jaxplore.mapping import metrics, navigator_maps, pipelines, registration
from jaxplore.nav import scripted
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

KEYS = ("iou", "acc_m2", "iou_window", "outside_free_m2", "outside_occupied_m2",
        "outside_free_pct", "as_m2", "pose_final_m")


def _pipeline(choice: str, pose: str, storage: str, family: str, camera):
  """(NavMapConfig, models dict, name) of one pipeline (module docstring)."""
  gcfg = registration.global_map_config(family, storage=storage)
  p = pipelines.select_mapping(choice, camera, global_map=gcfg)
  models = dict(map_fn=p.map_fn, pose_fn=p.pose_fn, params=p.params, name=p.name)
  if pose == "true":
    # Registered at the true pose: no pose estimator (the odometry fed in is the true pose).
    models["pose_fn"] = None
  return p.cfg, models, f"{choice} / {pose} pose / {storage}"


def run_pipeline(env: LocoBotEnv, scenes, seeds: list[int], steps: int, chunk: int,
                 map_cfg: navigator_maps.NavMapConfig, models: dict, true_pose: bool) -> dict:
  """B episodes of one pipeline; returns per-episode metrics and the final maps."""
  map_fn, pose_fn, params = models["map_fn"], models["pose_fn"], models["params"]
  oracle_cfg = navigator_maps.NavMapConfig(
      camera=env.config.camera, local=map_cfg.local,
      global_=dataclasses.replace(map_cfg.global_, storage="expl1"))
  step_est = functools.partial(navigator_maps.map_step, cfg=map_cfg, map_fn=map_fn,
                               pose_fn=pose_fn)
  step_oracle = functools.partial(navigator_maps.map_step, cfg=oracle_cfg)
  camera = env.config.camera

  def reading(st):
    return st.pose if true_pose else st.odometry

  def init(key, scene):
    key, k_reset = jax.random.split(key)   # as explore.explore
    st = env.reset(k_reset, scene)
    ms = navigator_maps.init_map_state(reading(st), map_cfg)
    ms = step_est(ms, st.obs, reading(st), params)
    mo = step_oracle(navigator_maps.init_map_state(st.pose, oracle_cfg), st.obs, st.pose)
    return (st, scripted.init(), ms, mo), key, st.pose

  def run(carry, key):
    def body(c, k):
      st, ps, ms, mo = c
      k_policy, _ = jax.random.split(k)
      action, ps = scripted.act(ps, st.obs["depth"], k_policy, camera)
      st = env.step(st, action)
      ms = step_est(ms, st.obs, reading(st), params)
      mo = step_oracle(mo, st.obs, st.pose)
      return (st, ps, ms, mo), None
    key, k = jax.random.split(key)
    carry, _ = jax.lax.scan(body, carry, jax.random.split(k, chunk))
    return carry, key

  keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
  carry, keys, start = jax.jit(jax.vmap(init))(keys, scenes)
  run = jax.jit(jax.vmap(run), donate_argnums=0)
  t0 = time.time()
  for _ in range(-(-steps // chunk)):
    carry, keys = run(carry, keys)
  st, _, ms, mo = carry
  cfg = map_cfg.global_

  @jax.jit
  @jax.vmap
  def final(pred, oracle, occ, sp, pose, est):
    gt = registration.gt_occupancy_to_global(occ, sp, cfg)
    q = metrics.map_quality(pred, gt, cfg.cell_size)
    q["as_m2"] = metrics.area_seen(oracle, gt, cfg.cell_size)["as_m2"]
    true_map = geometry.world_to_map_pose(pose, sp)
    q["pose_final_m"] = jnp.linalg.norm(est[:2] - true_map[:2])
    return q, gt

  q, gt = final(ms.global_map, mo.global_map, scenes.occupancy, start, st.pose, ms.pose)
  q = {k: np.asarray(v) for k, v in jax.device_get(q).items()}
  q["wall_s"] = time.time() - t0
  q["map0"] = np.asarray(registration.decode_map(jax.tree.map(lambda x: x[0], ms.global_map)))
  q["gt0"] = np.asarray(gt[0])
  return q


def _picture(path: str, rows: list[dict], crop: int | None):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  n = len(rows)
  fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.6), squeeze=False)
  for ax, row in zip(axes[0], rows):
    m, gt = row["map0"], row["gt0"]
    known = m[..., 1] > 0.5
    occ = known & (m[..., 0] > 0.5)
    free = known & ~occ
    img = np.full(gt.shape + (3,), 0.85)                  # unknown: light grey
    img[gt != 0] = (0.97, 0.97, 0.97)                    # apartment footprint: near white
    img[free & (gt != 0)] = (0.55, 0.8, 0.55)            # free inside: green
    img[free & (gt == 0)] = (0.95, 0.2, 0.2)             # free OUTSIDE: red
    img[occ & (gt != 0)] = (0.15, 0.15, 0.35)            # occupied inside: dark blue
    img[occ & (gt == 0)] = (0.55, 0.1, 0.55)             # occupied outside: purple
    ys, xs = np.nonzero((gt != 0) | known)
    if crop is None and len(ys):
      pad = 10
      r0, r1 = max(ys.min() - pad, 0), min(ys.max() + pad, gt.shape[0])
      c0, c1 = max(xs.min() - pad, 0), min(xs.max() + pad, gt.shape[1])
    else:
      c = gt.shape[0] // 2
      r0, r1, c0, c1 = c - (crop or c), c + (crop or c), c - (crop or c), c + (crop or c)
    ax.imshow(img[r0:r1, c0:c1], origin="lower", interpolation="nearest")
    ax.contour((gt[r0:r1, c0:c1] != 0).astype(float), levels=[0.5], colors="k",
               linewidths=0.6)
    ax.set_title(f"{row['name']}\nIoU {row['iou']:.3f}  free outside "
                 f"{row['outside_free_m2']:.1f} m² ({row['outside_free_pct']:.0f} %)",
                 fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
  fig.suptitle("final global map, episode 0: green free, blue occupied inside; red free, "
               "purple occupied OUTSIDE the footprint (black line)", fontsize=8)
  fig.tight_layout(rect=(0, 0, 1, 0.95))   # room for the suptitle above the panel titles
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(argv=None) -> list[dict]:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--checkpoint", default="none,auto",
                 help="comma-separated: none, scan-match, auto (weights/mapper) or folders")
  p.add_argument("--pose", default="true,deployed", help="comma-separated: true, deployed")
  p.add_argument("--storage", default="uint8", help="comma-separated global map storages")
  p.add_argument("--family", default="small")
  p.add_argument("--split", default="val")
  p.add_argument("--first", type=int, default=0)
  p.add_argument("--episodes", type=int, default=1)
  p.add_argument("--steps", type=int, default=300)
  p.add_argument("--chunk", type=int, default=25)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--noise", type=float, default=1.0)
  p.add_argument("--json", default=None, help="write the rows here")
  p.add_argument("--png", default=None, help="picture of episode 0's final maps")
  p.add_argument("--crop", type=int, default=None,
                 help="half-size (cells) of the picture around the map centre; default: "
                      "the footprint's and the prediction's bounding box")
  a = p.parse_args(argv)
  if a.steps < 1 or a.episodes < 1 or a.chunk < 1:
    raise SystemExit("eval_outside: --steps, --episodes and --chunk must be >= 1")
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=a.noise)))
  idx = range(a.first, a.first + a.episodes)
  scenes = jax.tree.map(jnp.asarray, generate.generate_batch(a.family, a.split, idx))
  seeds = [a.seed + i for i in range(a.episodes)]
  rows = []
  for choice in a.checkpoint.split(","):
    for pose in a.pose.split(","):
      if pose not in ("true", "deployed"):
        raise SystemExit(f"eval_outside: --pose {pose!r}: choose true or deployed")
      for storage in a.storage.split(","):
        map_cfg, models, name = _pipeline(choice, pose, storage, a.family, env.config.camera)
        q = run_pipeline(env, scenes, seeds, a.steps, a.chunk, map_cfg, models, pose == "true")
        row = {"name": name, "mapper": models["name"], "checkpoint": choice, "pose": pose,
               "storage": storage, "map_size": map_cfg.global_.size,
               "map_bytes_per_env": registration.global_map_bytes(map_cfg.global_),
               "episodes": [f"{a.family}/{a.split}/{i}" for i in idx], "steps": a.steps,
               "wall_s": round(q["wall_s"], 1), "device": jax.devices()[0].device_kind,
               **{k: float(np.mean(q[k])) for k in KEYS},
               "per_episode": {k: np.round(q[k], 4).tolist() for k in KEYS},
               "map0": q["map0"], "gt0": q["gt0"]}
        rows.append(row)
        print(f"{name:48s} " + " ".join(f"{k}={row[k]:.3f}" for k in KEYS), flush=True)
  if a.png:
    _picture(a.png, rows, a.crop)
  out = [{k: v for k, v in r.items() if k not in ("map0", "gt0")} for r in rows]
  if a.json:
    with open(a.json, "w") as f:
      json.dump({"command": "python scripts/eval_outside.py " + " ".join(
          argv if argv is not None else sys.argv[1:]), "rows": out}, f, indent=1)
  return out


if __name__ == "__main__":
  main()
