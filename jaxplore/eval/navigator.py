"""`jaxplore evaluate navigator`: Table 1 (IoU, Acc m², AS m², %AS) of a navigator or a baseline.

    jaxplore evaluate navigator --checkpoint runs/nav-impact_grid --family small --split val \
        --episodes 16 --steps 1000 --csv benchmarks/results/table1.csv

Agents (`--checkpoint`):
  DIR        a `jaxplore train navigator` workdir or shipped folder: its global and local
             policies (sampling, as trained; --deterministic takes the argmax);
  frontier   goal = the nearest frontier cell by geodesic distance, retargeted on arrival,
             when blocked, after 2 failed plans or 200 steps; greedy path following;
  random     goal = a uniformly random known cell every 25 steps; greedy path following;
  scripted   the scripted depth explorer (`nav.scripted`, no planner).
Every agent maps with the same pipeline (`--mapper-checkpoint`, default weights/mapper) and
plans with the same planner; the baselines share the learned navigator's rollout
(`nav.rollout`, `nav.navigator`) and differ only in where goals come from and who drives.

Episodes: apartments 0..N-1 of the split, one robot each, start pose and noise from
`--seed`, `--steps` steps (1000, the paper's evaluation episodes), batched. Metrics at the
episode's end, in its map frame (`eval.mapper.episode_map_metrics`; OccAnt's definitions):
IoU (mean of free and occupied IoU), Acc (m² mapped correctly), AS (m² the oracle map saw:
true depth at the true pose), %AS of the apartment; and the areas predicted outside the
apartment (m²) and the whole-window IoU that counts them as wrong. Per-episode JSON and a
CSV row (device, commit, command).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxplore.eval import mapper as mapper_eval
from jaxplore.mapping import pipelines, registration
from jaxplore.nav import navigator as nav_lib
from jaxplore.nav import rollout, scripted
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

BASELINES = ("frontier", "random", "scripted")
# --agent auto: the shipped navigator (issue 18) when this folder holds a checkpoint.
NAVIGATOR_WEIGHTS = os.path.join(os.path.dirname(pipelines.DEFAULT_WEIGHTS), "navigator")


def agent_choice(agent: str) -> str:
  """An `--agent` choice resolved for `resolve_agent`: "auto" is the folder
  NAVIGATOR_WEIGHTS when it holds a checkpoint, else "scripted"; a baseline name or a folder
  with checkpoints/ is itself.

  Raises:
    ValueError: neither a choice nor a folder with checkpoints/ (names the choices).
  """
  if agent == "auto":
    return NAVIGATOR_WEIGHTS if pipelines.has_checkpoint(NAVIGATOR_WEIGHTS) else "scripted"
  if agent in BASELINES or pipelines.has_checkpoint(agent):
    return agent
  raise ValueError(f"--agent={agent!r}: choose auto, {', '.join(BASELINES)} "
                   "or a navigator folder (a `jaxplore train navigator` workdir, with "
                   "checkpoints/)")


@dataclasses.dataclass(frozen=True)
class NavigatorEvalConfig:
  """What `jaxplore evaluate navigator` runs (module docstring)."""
  checkpoint: str = "frontier"        # a navigator folder, or frontier | random | scripted
  family: Literal["small", "large"] = "small"
  split: Literal["train", "val", "test"] = "val"
  episodes: int = 4
  steps: int = 1000
  seed: int = 0
  noise: float = 1.0
  mapper_checkpoint: str = "auto"
  deterministic: bool = False
  first_scene: int = 0

  def __post_init__(self):
    if self.episodes < 1 or self.steps < 1:
      raise ValueError(f"episodes={self.episodes} and steps={self.steps} must be >= 1")
    n = generate.num_scenes(self.family, self.split)
    if self.first_scene < 0 or self.first_scene + self.episodes > n:
      raise ValueError(f"episodes {self.first_scene}..{self.first_scene + self.episodes - 1}:"
                       f" {self.family}/{self.split} has {n} apartments")
    if self.checkpoint not in BASELINES and not pipelines.has_checkpoint(self.checkpoint):
      raise ValueError(f"--checkpoint={self.checkpoint!r}: neither one of {BASELINES} nor a "
                       "folder with checkpoints/ (a `jaxplore train navigator` workdir)")


def baseline_navigator(name: str, map_size: int) -> nav_lib.Navigator:
  """The frontier / random-goals baseline: its goal source, greedy path following."""
  cfg = nav_lib.NavigatorConfig(goal_source=name, local_control="greedy")
  return nav_lib.Navigator(cfg, map_size)


def resolve_agent(choice: str, env, pipeline: pipelines.Pipeline, family: str,
                  deterministic: bool = False):
  """(navigator or None for scripted, its params, a display name) of an agent choice."""
  m = pipeline.cfg.global_.size
  if choice == "scripted":
    return None, {}, "scripted depth explorer"
  if choice in ("frontier", "random"):
    return baseline_navigator(choice, m), {}, f"{choice} goals + planner"
  nav, params, side = nav_lib.load_navigator(choice)
  # The policies see G x G inputs pooled from any map size, so a navigator trained on one
  # family's maps runs on another's (the paper: trained on Gibson, evaluated on MP3D).
  nav = dataclasses.replace(nav, map_size=m)
  return nav, params, f"navigator {choice} ({side.get('reward', '?')})"


def navigator_agent(env, pipeline, nav, params, deterministic: bool = False,
                    oracle: bool = True) -> rollout.Agent:
  """The agent of a navigator (or the scripted explorer when nav is None), with the oracle
  map for the area seen."""
  mapping = rollout.Mapping(pipeline.cfg, pipeline.map_fn, pipeline.pose_fn)
  if nav is None:
    return rollout.Agent(env=env, policy=scripted.make_policy(env.config.camera),
                         policy_init=scripted.init, mapping=mapping, oracle=oracle)
  cam = env.config.camera
  sensors = {"rgb": jax.ShapeDtypeStruct((cam.rows, cam.width, 3), jnp.uint8),
             "depth": jax.ShapeDtypeStruct((cam.rows, cam.width), jnp.float32)}
  return rollout.Agent(env=env, policy=nav_lib.make_policy(nav, params, deterministic),
                       policy_init=lambda: nav_lib.init_state(nav, sensors), mapping=mapping,
                       oracle=oracle)


def record_step(prev: rollout.AgentState, new: rollout.AgentState) -> dict:
  """Per-step outputs: the trajectory, the area seen, collisions, the goals (for pictures)."""
  out = mapper_eval.record_poses(prev, new)
  if isinstance(new.policy, nav_lib.NavigatorState):
    out.update(goal=new.policy.goal, local_goal=new.policy.plan.local_goal_cell)
  return out


def window_fn(agent, nav, params, window: int):
  """(state [B], map params) -> (state, outputs [B, window, ...]) of `record_step`: one
  navigator window (decide, then goal_every steps; `window` is ignored) or `window`
  scripted steps (nav None): `chunk_fn` of one window. Not jitted."""
  return chunk_fn(agent, nav, params, window if nav is None else nav.cfg.goal_every,
                  record_step)


def chunk_fn(agent: rollout.Agent, nav, nav_params: dict, chunk: int, record):
  """(state [B], map params) -> (state, outputs [B, chunk, ...]): `chunk` rollout steps in
  one scan (the scripted explorer, nav None) or chunk / goal_every navigator windows in one
  scan (`nav.navigator.run_window`). Not jitted.

  Raises:
    ValueError: chunk is not a multiple of the navigator's goal_every.
  """
  if nav is None:
    return rollout.batched(functools.partial(rollout.rollout, agent, steps=chunk,
                                             record=record), shared=(1,))
  if chunk % nav.cfg.goal_every:
    raise ValueError(f"chunk={chunk} must be a multiple of the navigator's goal_every="
                     f"{nav.cfg.goal_every} (a compiled chunk runs whole windows)")
  windows = chunk // nav.cfg.goal_every

  def run(state, map_params):
    def window(s, _):
      s, _, outs = nav_lib.run_window(agent, nav, nav_params, s, map_params, record)
      return s, outs
    state, outs = jax.lax.scan(window, state, None, length=windows)
    # [windows, B, goal_every, ...] -> [B, chunk, ...]
    return state, jax.tree.map(
        lambda x: jnp.moveaxis(x, 0, 1).reshape((x.shape[1], chunk) + x.shape[3:]), outs)
  return run


def make_chunk(agent, nav, params, window: int):
  """`window_fn`, jitted with the state donated."""
  return jax.jit(window_fn(agent, nav, params, window), donate_argnums=0)


def run_episodes(cfg: NavigatorEvalConfig, progress: bool = True) -> dict:
  """Rolls out the episodes; returns per-episode metrics and the trajectories."""
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=cfg.noise)))
  gm = registration.global_map_config(cfg.family, storage="uint8")
  pipeline = pipelines.select_mapping(cfg.mapper_checkpoint, env.config.camera, global_map=gm)
  nav, params, name = resolve_agent(cfg.checkpoint, env, pipeline, cfg.family,
                                    cfg.deterministic)
  agent = navigator_agent(env, pipeline, nav, params, cfg.deterministic)
  indices = range(cfg.first_scene, cfg.first_scene + cfg.episodes)
  scenes = jax.tree.map(jnp.asarray, generate.generate_batch(cfg.family, cfg.split, indices))
  keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.episodes)
  k_env, k_agent = jax.vmap(jax.random.split, out_axes=1)(keys)
  t0 = time.time()
  state = jax.jit(rollout.batched(functools.partial(rollout.reset, agent), shared=(3,)))(
      k_env, k_agent, scenes, pipeline.params)
  start_pose = np.asarray(state.env.pose)
  window = nav.cfg.goal_every if nav is not None else 25
  chunk = make_chunk(agent, nav, params, window)
  outs, compile_s = [], None
  for _ in tqdm(range(-(-cfg.steps // window)), desc=f"evaluate {cfg.checkpoint[-24:]}",
                unit="window", disable=not progress):
    state, o = chunk(state, pipeline.params)
    outs.append(jax.device_get(o))
    if compile_s is None:
      compile_s = time.time() - t0
  o = {k: np.concatenate([x[k] for x in outs], axis=1)[:, :cfg.steps] for k in outs[0]}
  c = gm
  gt, mm = jax.vmap(lambda p, q, occ, sp: mapper_eval.episode_map_metrics(p, q, occ, sp, c))(
      state.maps.global_map, state.oracle.global_map, scenes.occupancy, jnp.asarray(start_pose))
  mm = jax.device_get(mm)
  inside = np.asarray((scenes.occupancy != 0).sum(axis=(1, 2)) * 0.05 ** 2, np.float64)
  return dict(name=name, outputs=o, metrics=mm, start_pose=start_pose, inside_m2=inside,
              wall_s=time.time() - t0, compile_s=compile_s, pipeline=pipeline.name,
              pred_map=np.asarray(registration.decode_map(state.maps.global_map)),
              gt_map=np.asarray(gt), device=jax.devices()[0])


def evaluate_navigator(cfg: NavigatorEvalConfig, out: str | None = None,
                       progress: bool = True) -> tuple[dict, list[dict]]:
  """(table row averaged over episodes, per-episode rows); per-episode JSON to `out`."""
  r = run_episodes(cfg, progress)
  mm = r["metrics"]
  per = []
  for i in range(cfg.episodes):
    q = {k: float(v[i]) for k, v in mm["q"].items()}
    per.append(dict(
        scene=f"{cfg.family}/{cfg.split}/{cfg.first_scene + i}",
        iou=round(q["iou"], 4), acc_m2=round(q["acc_m2"], 3),
        as_m2=round(float(mm["area"]["as_m2"][i]), 3),
        as_pct=round(float(mm["area"]["as_pct"][i]), 2),
        outside_free_m2=round(q["outside_free_m2"], 3),
        outside_occupied_m2=round(q["outside_occupied_m2"], 3),
        iou_window=round(q["iou_window"], 4),
        collisions=int(r["outputs"]["collided"][i].sum()),
        gt_area_seen_m2=round(float(r["outputs"]["area"][i, -1]), 3),
        path_length_m=round(float(np.linalg.norm(np.diff(np.concatenate(
            [r["start_pose"][i][None, :2], r["outputs"]["pose"][i][:, :2]]), axis=0),
            axis=1).sum()), 3)))
  keys = ("iou", "acc_m2", "as_m2", "as_pct", "outside_free_m2", "outside_occupied_m2",
          "iou_window", "collisions", "path_length_m")
  device = r["device"]
  row = dict(agent=cfg.checkpoint, name=r["name"], family=cfg.family, split=cfg.split,
             episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed, noise=cfg.noise,
             mapper=r["pipeline"],
             **{k: round(float(np.mean([p[k] for p in per])), 4) for k in keys},
             wall_s=round(r["wall_s"], 1), compile_s=round(r["compile_s"], 1),
             device=f"{device.platform}:{device.device_kind}")
  if out:
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "episodes.json"), "w") as f:
      json.dump(dict(summary=row, episodes=per), f, indent=1)
  return row, per


TABLE_COLUMNS = ("agent", "iou", "acc_m2", "as_m2", "as_pct", "outside_free_m2", "collisions",
                 "wall_s")


def format_table(rows: list[dict]) -> str:
  lines = [" | ".join(TABLE_COLUMNS)]
  lines += [" | ".join(str(r[c]) for c in TABLE_COLUMNS) for r in rows]
  return "\n".join(lines)
