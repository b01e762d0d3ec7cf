"""`jaxplore explore`: one agent explores one apartment, maps it, describes it; writes a report.

    jaxplore explore [--config configs/explore/default.py] [--steps 300] [--config.key=value]
    jaxplore explore --speaker depth:2.0          # another speaker policy
    jaxplore explore --agent frontier             # another agent

The agent (`--agent`, the agents Table 1 evaluates: `eval.navigator.resolve_agent`) maps as
it goes with the pipeline `--mapper-checkpoint` selects (`mapping.pipelines`: the shipped
neural mapper and pose estimator by default), plus the oracle map (true depth at the TRUE
pose, the paper's reference for "area seen"):
  auto       (default) the navigator in weights/navigator/ if it holds a checkpoint, else
             scripted;
  DIR        a `jaxplore train navigator` workdir: its global and local policies;
  frontier   nearest-frontier goals + the planner, greedy path following;
  random     random known-cell goals + the planner, greedy path following;
  scripted   the scripted depth explorer (`nav.scripted`, no planner).
Each chunk of `chunk` steps is one compiled call (compiled once, reused for every chunk): the
scripted explorer's `lax.scan`, or chunk / goal_every navigator windows (`nav.navigator.
run_window`: decide the global goal, then goal_every steps); the host loop between chunks
only moves outputs to the host for the progress bar, the captions and the report (for a
planner agent, the global goals, local goals and path on the predicted map).

Speaking: after each chunk the speaker policy (`--speaker`, `speaker.parse_speaker`) runs on
device over the chunk's recorded speaker inputs (`speaker.speak_over`, its state carried
from chunk to chunk, so the decisions are those of one per-step pass); the views it chose go
through CLIP + the captioner in fixed-size batches (`caption.live.LiveCaptioner`) and each
caption is printed as it is spoken. The verified speaker (the default, `speaker.verified`)
drafts first: the views it proposes in the chunk are captioned in one batched call, their
nouns and CLIP-S computed, and its check (`speaker.verify_over`, on device, the caption
memory carried from chunk to chunk) speaks the drafts that are grounded in their view, name a
landmark not yet said and reach its CLIP-S; only those are printed and reported. At the end
the episode's Cov / Div / Loq / CLIP-S / ED-S (`eval.episode`) enter episode.json and the
report, with the map of where each caption was said and the episode's MP4.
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

from jaxplore import speaker as speaker_lib
from jaxplore.caption import live
from jaxplore.eval import episode as episode_lib
from jaxplore.eval import episodes as episodes_eval
from jaxplore.eval import mapper as mapper_eval
from jaxplore.eval import navigator as navigator_eval
from jaxplore.mapping import pipelines, registration
from jaxplore.nav import navigator as nav_lib
from jaxplore.nav import rollout
from jaxplore.scenes import generate
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig


# --speaker auto: the best speaker by ED-S per family in benchmarks/results/table34.csv
# (scripted explorer, 8 episodes x 500 steps, the shipped CPU captioner): the verified
# speaker with its family preset (speaker.verified.PRESETS) on both families; the table's
# rows say by how much it beats the threshold policies. Its CLIP-S threshold belongs to
# weights/captioner's CLIP: with another captioner, choose --speaker explicitly.
DEFAULT_SPEAKERS = {"small": "verified", "large": "verified"}
# auto without a captioner: no drafts to check, no CLIP; the best threshold policy on small
# apartments that reads no CLIP (table34.csv: D >= 1.0 m).
FALLBACK_SPEAKER = "depth:1.0"
# --agent auto: the shipped navigator (issue 18) when weights/navigator holds a checkpoint.
NAVIGATOR_WEIGHTS = navigator_eval.NAVIGATOR_WEIGHTS
agent_choice = navigator_eval.agent_choice


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
  """One explore episode; `configs/explore/default.py` is built from these defaults."""
  family: str = "small"
  split: str = "val"
  index: int = 0
  steps: int = 300
  # "auto" | "frontier" | "random" | "scripted" | a navigator folder (module docstring).
  agent: str = "auto"
  seed: int = 0
  out: str = ""            # report folder; "" = runs/explore-<time>
  noise: float = 1.0       # actuation / odometry noise multiplier (0 = noise-free)
  frame_every: int = 50    # steps between report frames
  chunk: int = 25          # steps per compiled scan
  # "auto" | "none" | "scan-match" | a `jaxplore train mapper` workdir (mapping.pipelines).
  mapper_checkpoint: str = "auto"
  # "auto" uses weights/captioner/ if it holds a checkpoint, "none" none, else a workdir.
  captioner_checkpoint: str = "auto"
  # The speaker policy: a `speaker.parse_speaker` spec, or "auto" (DEFAULT_SPEAKERS).
  speaker: str = "auto"
  # Views per CLIP / decoder call (one compiled shape): a chunk's views in one call.
  caption_batch: int = 25
  # Grounded decoding's object-head threshold (`caption.grounded`): < 0 = the captioner's
  # MANIFEST.json "grounded" (0.85 for the shipped one), 0 = plain decoding.
  caption_grounded: float = -1.0
  video: bool = True       # write episode.mp4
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
    if self.caption_batch < 1:
      raise ValueError(f"--config.caption_batch={self.caption_batch} must be >= 1")
    if self.caption_grounded >= 1:
      raise ValueError(f"--config.caption_grounded={self.caption_grounded}: a threshold "
                       "below 1 (< 0: the captioner's manifest value, 0: plain decoding)")
    if self.speaker != "auto":
      make_speaker(self.speaker, self.family)
    agent_choice(self.agent)


def make_speaker(spec: str, family: str) -> speaker_lib.Speaker:
  """The `--speaker` policy. The activation speaker takes a raw threshold on our encoder's
  scale here: its relative forms (qP, paperA) are quantiles of an episode set's activations,
  which one live episode does not have before it speaks."""
  name, _, arg = "".join(str(spec).split()).partition(":")
  if name.lower() == "activation" and (arg.startswith("q") or arg.startswith("paper")):
    raise ValueError(
        f"--speaker={spec}: explore speaks as it goes, so the activation speaker needs a raw "
        "threshold on our encoder's scale, e.g. activation:-0.06 (benchmarks/results/"
        "table34.csv's activation rows give the calibrated value of each paper A per family)")
  try:
    return speaker_lib.parse_speaker(spec, family)
  except ValueError as err:
    raise ValueError(f"--speaker: {err}") from None


def _speaker_record(image_size: int):
  """Per-step outputs of the speaker and the report, besides `eval.navigator.record_step`
  (the poses, area, collisions and, for a navigator, its global and local goal cells): the
  eval job's (`eval.episodes.record_views`: view at the CLIP's size, mean depth, visible
  fractions, room, pose, area) and the full-size RGB view for the video."""
  views = episodes_eval.record_views(image_size)

  def record(prev, new):
    out = {**navigator_eval.record_step(prev, new), **views(prev, new),
           "rgb": new.env.obs["rgb"]}
    if isinstance(new.policy, nav_lib.NavigatorState):   # the planned path, for the report
      out["plan_path"] = new.policy.plan.path
    return out
  return record


def _chunk_fn(agent: rollout.Agent, nav, nav_params: dict, chunk: int, record):
  """(state, map params) -> (state, outputs [chunk, ...]) of ONE agent (no batch axis):
  `chunk` rollout steps in one scan (the scripted explorer, nav None), or
  `eval.navigator.chunk_fn`'s navigator windows on a batch of one. Not jitted."""
  if nav is None:
    return functools.partial(rollout.rollout, agent, steps=chunk, record=record)
  run = navigator_eval.chunk_fn(agent, nav, nav_params, chunk, record)

  def one(state, map_params):
    s, outs = run(jax.tree.map(lambda x: x[None], state), map_params)
    return jax.tree.map(lambda x: x[0], s), jax.tree.map(lambda x: x[0], outs)
  return one


def explore(cfg: ExploreConfig) -> dict:
  """Runs the episode and writes the report; returns the summary (episode.json)."""
  out = cfg.out or os.path.join("runs", "explore-" + time.strftime("%Y%m%d-%H%M%S"))
  scene = generate.generate_scene(cfg.family, cfg.split, cfg.index)
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=cfg.noise)))
  pipeline = pipelines.select_mapping(cfg.mapper_checkpoint, env.config.camera,
                                      pose_input=cfg.pose_input)
  nav, nav_params, agent_name = navigator_eval.resolve_agent(
      agent_choice(cfg.agent), env, pipeline, cfg.family)
  if nav is not None and cfg.chunk % nav.cfg.goal_every:
    raise ValueError(f"--config.chunk={cfg.chunk} must be a multiple of the navigator's "
                     f"goal_every={nav.cfg.goal_every} (a compiled chunk runs whole windows)")
  agent = navigator_eval.navigator_agent(env, pipeline, nav, nav_params)
  params = pipeline.params
  key, k_reset = jax.random.split(jax.random.PRNGKey(cfg.seed))
  t0 = time.time()
  state = jax.jit(functools.partial(rollout.reset, agent))(
      k_reset, key, jax.tree.map(jnp.asarray, scene), params)
  start_pose = np.asarray(state.env.pose)
  captioner_path = live.resolve(cfg.captioner_checkpoint)
  captioner = (live.LiveCaptioner(captioner_path, batch=cfg.caption_batch,
                                   grounded=(None if cfg.caption_grounded < 0
                                             else cfg.caption_grounded))
               if captioner_path else None)
  spec = DEFAULT_SPEAKERS[cfg.family] if cfg.speaker == "auto" else cfg.speaker
  if cfg.speaker == "auto" and captioner is None:
    spec = FALLBACK_SPEAKER
  speaker = make_speaker(spec, cfg.family)
  if speaker.needs_activation and captioner is None:
    raise ValueError(f"--speaker={cfg.speaker} reads our CLIP's activation: it needs the "
                     "captioner's CLIP (--captioner-checkpoint auto or a workdir)")
  drafting = getattr(speaker, "needs_draft", False)
  if drafting and captioner is None:
    raise ValueError(f"--speaker={cfg.speaker} checks drafted captions before it speaks: it "
                     "needs the captioner (--captioner-checkpoint auto or a workdir)")
  image_size = captioner.image_size if captioner is not None else 64
  run = jax.jit(_chunk_fn(agent, nav, nav_params, cfg.chunk, _speaker_record(image_size)),
                donate_argnums=0)
  speak = jax.jit(lambda st, x, k: speaker_lib.speak_over(speaker, x, k, st))
  verify = (jax.jit(lambda st, x, d: speaker_lib.verify_over(speaker, x, d, st))
            if drafting else None)
  sp_state, sp_key = speaker.init(), jax.random.fold_in(key, 7)
  inst_cat = np.asarray(scene.instance_category)
  captions, embeddings = [], []
  drafted = [0]

  def check(inputs, o: dict, idx: np.ndarray) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The verified speaker's drafts of the proposed chunk steps `idx`, checked in step order
    (the memory in sp_state): (spoken step indices, their captions, their embeddings)."""
    nonlocal sp_state
    from jaxplore.eval import nouns as nouns_lib
    landmarks: list = [None] * cfg.chunk
    clip_s = np.zeros(cfg.chunk, np.float32)
    texts, emb = [""] * cfg.chunk, None
    if len(idx):
      feats = captioner.encode(o["frame"][idx])
      emb = np.zeros((cfg.chunk,) + feats.embedding.shape[1:], np.float32)
      emb[idx] = feats.embedding
      drafts = captioner.captions(feats.grid)
      scores = captioner.clip_s(feats.embedding, drafts)
      distinct = sorted(set(drafts))
      tagged = dict(zip(distinct, (n.landmarks for n in nouns_lib.nouns_batch(distinct))))
      for j, text, sc in zip(idx, drafts, scores):
        landmarks[j], clip_s[j], texts[j] = tagged[text], sc, text
      drafted[0] += len(idx)
    spoke, sp_state = verify(sp_state, inputs, jax.tree.map(
        jnp.asarray, speaker_lib.drafts_from(landmarks, clip_s)))
    said = np.flatnonzero(np.asarray(spoke))
    return said, [texts[j] for j in said], (None if emb is None else emb[said])

  def say(i: int, o: dict) -> None:
    """Runs the speaker over chunk i's steps and captions the views it chose."""
    nonlocal sp_state
    act = captioner.activation(o["frame"]) if speaker.needs_activation else None
    inputs = jax.tree.map(lambda x: x[0], episodes_eval.speaker_inputs(
        jax.tree.map(lambda x: x[None], o), inst_cat[None],
        None if act is None else act[None]))
    spoke, sp_state = speak(sp_state, inputs, jax.random.fold_in(sp_key, i))
    steps = i * cfg.chunk + np.arange(1, cfg.chunk + 1)
    idx = np.flatnonzero(np.asarray(spoke) & (steps <= cfg.steps))
    if drafting:            # spoke = the proposals; the check decides what is said
      idx, texts, emb = check(inputs, o, idx)
      if len(idx):
        embeddings.append(emb)
    elif captioner is None or len(idx) == 0:
      captions.extend(dict(step=int(steps[j]), caption="", pose=o["pose"][j].tolist(),
                           rgb=o["rgb"][j]) for j in idx)
      return
    else:
      feats = captioner.encode(o["frame"][idx])
      embeddings.append(feats.embedding)
      texts = captioner.captions(feats.grid)
    for j, text in zip(idx, texts):
      captions.append(dict(step=int(steps[j]), caption=text, pose=o["pose"][j].tolist(),
                           rgb=o["rgb"][j], relevant=episodes_eval.relevant_names(
                               o["visible_fraction"][j], inst_cat)))
      tqdm.write(f"step {int(steps[j])}: {text}")

  def observe(step, obs):
    return dict(step=step, **{k: np.asarray(v) for k, v in obs.items()})

  outs, frames = [], [observe(0, state.env.obs)]
  views0 = np.asarray(state.env.obs["rgb"])
  n_chunks = -(-cfg.steps // cfg.chunk)
  compile_s = None
  with tqdm(total=n_chunks * cfg.chunk, desc="exploring", unit="step") as bar:
    for i in range(n_chunks):
      state, o = run(state, params)
      o = jax.device_get(o)
      if compile_s is None:
        compile_s = time.time() - t0
      outs.append({k: v for k, v in o.items() if k != "frame"})
      say(i, o)
      step = (i + 1) * cfg.chunk
      if step // cfg.frame_every > (step - cfg.chunk) // cfg.frame_every:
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
  description = _describe(captioner, captions, embeddings, scene, cfg.steps,
                          float(o["area"][-1]) / inside)
  summary = dict(
      scene=f"{cfg.family}/{cfg.split}/{cfg.index}", agent=agent_name,
      rooms=episodes_eval.scene_landmarks(scene)["rooms"],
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
      # Cells the map calls free / occupied beyond the apartment's footprint (behind its
      # outer walls): what a planner must not trust (mapping.metrics.map_quality).
      map_outside_free_m2=round(mm["q"]["outside_free_m2"], 3),
      map_outside_occupied_m2=round(mm["q"]["outside_occupied_m2"], 3),
      map_outside_free_percent=round(mm["q"]["outside_free_pct"], 2),
      map_iou_window=round(mm["q"]["iou_window"], 4),
      map_iou_in_seen_area=round(mm["q_seen"]["iou"], 4),
      map_as_m2=round(mm["area"]["as_m2"], 3), map_as_percent=round(mm["area"]["as_pct"], 2),
      map_belief_explored_m2=round(mm["belief"]["as_m2"], 3),
      **{f"pose_{k}": v for k, v in est_err.items()},
      **{f"odometry_{k}": v for k, v in odo_err.items()},
      # The pose map (pose_input="projection") is a second global map.
      map_bytes_per_env=registration.global_map_bytes(pipeline.cfg.global_)
      * (2 if pipeline.cfg.pose_input == "projection" else 1),
      map_state_bytes=_map_state_bytes(state),
      wall_seconds=round(wall, 2), compile_and_first_chunk_seconds=round(compile_s, 2),
      device=jax.devices()[0].device_kind,
      captioner=captioner_path or "none (no captioner weights)",
      caption_grounded=captioner.grounded if captioner else None,
      speaker=speaker.spec, drafts_captioned=drafted[0] if drafting else None, **description,
      captions=[{k: v for k, v in c.items() if k != "rgb"} for c in captions])
  from jaxplore.report import episode as report_lib
  os.makedirs(out, exist_ok=True)
  pred = np.asarray(registration.decode_map(pred_map))
  cell = pipeline.cfg.global_.cell_size
  sections = [report_lib.mapping_section(out, pred, np.asarray(gt_map), traj, cell, summary)]
  if nav is not None:     # a planner agent: its goals (goals.png, goals.json)
    summary["global_goals"] = len(report_lib.goal_runs(o["goal"], nav.cfg.goal_every))
    sections.append(report_lib.goals_section(out, pred, traj["estimate"], o["goal"],
                                             o["local_goal"], nav.cfg.goal_every, cell,
                                             summary, plan_paths=o.get("plan_path")))
  views = (np.concatenate([views0[None], o["rgb"]]) if cfg.video else None)
  report = report_lib.write_report(out, scene, summary, poses, o["area"], frames,
                                   env.config.camera.max_depth, extra_sections=sections,
                                   captions=captions, views=views)
  summary["report"] = report
  return summary


def _map_state_bytes(state) -> dict[str, int]:
  """Bytes of every per-env map the episode carried, from the arrays themselves (packed maps
  by their packed words): the global map, the pose estimator's map (pose_input=
  "projection"), the oracle map (AS, evaluation only) and a navigator's visited / self-seen /
  collision bit maps, with their total."""
  nbytes = lambda tree: sum(int(np.asarray(x).nbytes) for x in jax.tree.leaves(tree))
  out = dict(global_map=nbytes(state.maps.global_map), pose_map=nbytes(state.maps.pose_map),
             oracle_map=nbytes(state.oracle.global_map) if state.oracle is not None else 0,
             navigator_maps=0)
  if isinstance(state.policy, nav_lib.NavigatorState):
    p = state.policy
    out["navigator_maps"] = nbytes([p.visited, p.self_seen, p.collision])
  out["total"] = sum(out.values())
  return out


def _describe(captioner, captions: list[dict], embeddings: list[np.ndarray], scene,
              steps: int, area_share: float) -> dict:
  """The episode's description metrics (`eval.episode`); fills each caption's nouns and
  CLIP-S in place. Without a captioner the speaker's decisions still give Loq."""
  land = episodes_eval.scene_landmarks(scene)
  texts = [c["caption"] for c in captions]
  if captioner is not None and captions:
    from jaxplore.eval import nouns as nouns_lib
    scores = captioner.clip_s(np.concatenate(embeddings), texts)
    distinct = sorted(set(texts))     # spaCy tags each distinct caption once
    tagged = dict(zip(distinct, (n.landmarks for n in nouns_lib.nouns_batch(distinct))))
    for c, sc in zip(captions, scores):
      c.update(nouns=list(tagged[c["caption"]]), clip_s=round(float(sc), 4))
  caps = [episode_lib.Caption(step=c["step"], text=c["caption"], nouns=c.get("nouns", []),
                              relevant=c.get("relevant", []), clip_s=c.get("clip_s", 0.0))
          for c in captions]
  m = episode_lib.episode_metrics(episode_lib.Episode(
      steps=steps, captions=caps if captioner is not None else [], objects=land["objects"],
      rooms=land["rooms"], area_seen=min(max(area_share, 0.0), 1.0),
      activations=len(captions)))
  named = sorted({n for c in caps for n in c.nouns})
  o = episode_lib.landmarks(land["objects"], land["rooms"])
  return {"captions_spoken": len(captions), "Loq_percent": round(100 * m["Loq"], 2),
          "Cov": round(m["Cov"], 4), "Div": round(m["Div"], 4), "CLIP-S": round(m["CLIP-S"], 4),
          "landmark_IoU": round(m["IoU"], 4), "ED-S": round(m["ED-S"], 4),
          "landmarks_named": [n for n in named if n in o],
          "landmarks_named_not_present": [n for n in named if n not in o],
          "landmarks_total": len(o)}
