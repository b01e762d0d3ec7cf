"""`jaxplore evaluate episodes`: the speaker policies scored by the episode metrics (Tables 3/4).

    jaxplore evaluate episodes --agent scripted --family small --split val --episodes 4 \
        --steps 500 --csv benchmarks/results/table34.csv          # the table's rows
    jaxplore evaluate episodes --speaker depth:1.5 --speaker novelty --episodes 2 --steps 200

Pipeline (one call; DESIGN.md "evaluation loop"):
  1. Rollout. The agent (`make_agent`: the scripted explorer, the frontier / random-goal
     baselines or a learned navigator, which map as they go) explores apartments
     first_index .. first_index + N - 1 of family/split, one robot per apartment, the N
     episodes batched through `nav.rollout` (one vmap, `chunk` steps per compiled scan).
     Each step records what every speaker and the captioner need: the view at the CLIP's
     input size (uint8, resized on device), the view's mean depth, the instances' visible
     fractions, the robot's room, its true pose and the area seen. Step t = 1..T is the frame
     rendered after the t-th action (T = `steps` views per episode).
  2. Speakers, on device, over the recorded inputs (`speaker.speak_over`, vmapped over
     episodes). The speaker does not change navigation, so ONE rollout serves every speaker
     of the table: rolling out per speaker would repeat the simulator 11 times for identical
     trajectories. (A speaker that steers the agent would have to run inside the rollout.)
     The activation speaker's scalar is computed for every view with our CLIP
     (`LiveCaptioner.activation`); its thresholds `activation:paperA` are calibrated by
     `speaker.calibrate_activation` on the activations of these same episodes (quantile
     matching of the paper's loquacity), and the table says so.
  3. Captioning. The union of the views any speaker selected goes through CLIP and the
     captioner once (fixed-size batches of `caption_batch`, greedy or `--beam K`): decoding
     is deterministic, so a view two speakers select gets one caption. Nouns by spaCy
     (`eval.nouns`), CLIP-S with our CLIP (w = 2.5).
     A speaker that checks its drafts (`needs_draft`: `speaker.Verified`) selects in step 2
     the views it proposes; their captions are its drafts, and its check
     (`speaker.verify_over`, on device, in step order, with the caption memory) decides which
     of them it speaks. Only the spoken ones are its captions (Loq counts them); the drafts
     it declined cost decoding only (the table's `drafts/ep`).
  4. Metrics per speaker and episode (`eval.episode.episode_metrics`: Loq, Cov, Div, CLIP-S,
     IoU(N, O), %AS, ED-S) and the dataset row (their means over episodes). O = the
     apartment's object categories and room types; %AS = the ground-truth area seen
     (`sim` explored cells inside the apartment) / the apartment's area, so every speaker of
     one rollout shares it.

Writes into `out`: episode_XXX.json per episode (every caption of every speaker with its
step, view index, text, nouns, relevant categories, CLIP-S and pose; the episode's metrics
per speaker), views_XXX.npz (the captioned views, uint8 [V, S, S, 3], their steps, captions
and CLIP-S: a caption's `view` indexes it), inputs_XXX.npz (every step's speaker inputs: mean
depth, visible fractions, room, activation, with the instances' categories), table.txt (the
printed table) and result.json. `rescore(out, specs)` scores other speakers on a finished
run without the rollout (any speaker whose views the run captioned: all of them after
`always`). `--csv` appends
the table's rows (`bench.common.finish`: date, commit, command); `--throughput-csv` appends
one row of timings (episodes/s, captions/s; compilation apart).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Any, Literal, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxplore import parallel
from jaxplore import speaker as speaker_lib
from jaxplore.caption import live
from jaxplore.eval import episode as episode_lib
from jaxplore.eval import navigator as navigator_eval
from jaxplore.mapping import pipelines, registration
from jaxplore.nav import rollout, scripted
from jaxplore.scenes import catalog, generate, types
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

# The better speaker's row of the table, the goal check's (speaker.verified.Verified with the
# family's preset: speak the drafted captions that are grounded in their view, name a landmark
# not yet said and reach the preset's CLIP-S). The novelty row (speaker.policies.Novelty,
# which guesses the caption from the view) stays in the table as the earlier attempt.
BETTER_SPEAKER = "verified"


# ----------------------------------------------------------------------------------- agents
@dataclasses.dataclass(frozen=True)
class EpisodeAgent:
  """An agent of the job, ready to roll out (`make_agent`).

  Attributes:
    agent: the static one-robot agent (`nav.rollout.Agent`).
    nav, nav_params: the navigator and its policies' parameters (None, {} for the scripted
      explorer: it steps by `rollout.rollout`; a navigator steps by whole goal windows).
    map_params: the mapping pipeline's parameters (None without a map).
    name: what the rows call it (for a navigator its folder, relative to the working
      directory when below it).
  """
  agent: rollout.Agent
  nav: Any = None
  nav_params: dict = dataclasses.field(default_factory=dict)
  map_params: Any = None
  name: str = "scripted"


def _scripted_agent(env) -> EpisodeAgent:
  """The scripted depth explorer (`nav.scripted`) with no map: the speakers and the metrics
  read only the views and the ground truth, so the table's scripted rows need no map (and
  stay those of the committed table34.csv)."""
  return EpisodeAgent(rollout.Agent(env=env, policy=scripted.make_policy(env.config.camera),
                                    policy_init=scripted.init))


def agent_names() -> str:
  """The `--agent` choices, for messages."""
  return f"auto, {', '.join(navigator_eval.BASELINES)} or a navigator folder"


def make_agent(name: str, env, family: str = "small",
               mapper_checkpoint: str = "auto") -> EpisodeAgent:
  """The agent called `name` on `env` (a one-robot env).

  Args:
    name: 'scripted' (no map); 'frontier' or 'random' (goals + the planner, greedy path
      following); 'auto' (weights/navigator, the shipped learned navigator, else scripted)
      or a `jaxplore train navigator` folder. The map-based agents map with
      `mapper_checkpoint` ('auto' = weights/mapper, 'none' = the depth projection) at the
      family's map size, as `jaxplore explore` and `evaluate navigator` do.

  Raises:
    ValueError: unknown name (the message lists the choices).
  """
  try:
    choice = navigator_eval.agent_choice(name)
  except ValueError:
    raise ValueError(f"--agent={name!r}: choose {agent_names()}") from None
  if choice == "scripted":
    return _scripted_agent(env)
  gm = registration.global_map_config(family, storage="uint8")
  pipeline = pipelines.select_mapping(mapper_checkpoint, env.config.camera, global_map=gm)
  nav, nav_params, _ = navigator_eval.resolve_agent(choice, env, pipeline, family)
  return EpisodeAgent(navigator_eval.navigator_agent(env, pipeline, nav, nav_params,
                                                     oracle=False),
                      nav, nav_params, pipeline.params,
                      choice if choice in navigator_eval.BASELINES else _short(choice))


def table_speakers(family: str) -> list[str]:
  """The rows of Table 3 (small) / 4 (large): always, three depth, three objects and three
  activation thresholds (the paper's, `speaker.paper_specs`), novelty and the better
  speaker."""
  return speaker_lib.paper_specs(family) + ["novelty", BETTER_SPEAKER]


# ----------------------------------------------------------------------------------- config
@dataclasses.dataclass(frozen=True)
class EpisodesEvalConfig:
  """What `jaxplore evaluate episodes` runs (module docstring); configs/episodes/default.py.

  Attributes:
    agent: scripted | frontier | random | auto | a navigator folder (`make_agent`).
    mapper_checkpoint: the map-based agents' mapper ('auto' = weights/mapper, 'none' = the
      depth projection); the scripted explorer maps nothing.
    speakers: speaker spec strings (`speaker.parse_speaker`); () = `table_speakers(family)`.
    family, split: the apartments; first_index: the first apartment's index.
    episodes: N apartments, one episode each; steps: T actions per episode.
    seed: PRNG seed (start poses, noise, policy); noise: actuation / odometry noise scale.
    chunk: steps per compiled scan.
    camera_size: square camera side in pixels; 0 = the env's default (128).
    captioner_checkpoint: 'auto' (weights/captioner/) or a `jaxplore train captioner` workdir.
    beam: 1 = greedy decoding, K > 1 = beam search.
    grounded: grounded decoding's object-head threshold (`caption.grounded`); < 0 = the
      captioner's MANIFEST.json "grounded", 0 = plain decoding.
    caption_batch: views per CLIP / decoder call (fixed shape).
    out: output folder; '' = runs/episodes-<family>-<split>-<time>.
  """
  agent: str = "scripted"
  mapper_checkpoint: str = "auto"
  speakers: tuple[str, ...] = ()
  family: Literal["small", "large"] = "small"
  split: Literal["train", "val", "test"] = "val"
  first_index: int = 0
  episodes: int = 4
  steps: int = 1000
  seed: int = 0
  noise: float = 1.0
  chunk: int = 50
  camera_size: int = 0
  captioner_checkpoint: str = "auto"
  beam: int = 1
  grounded: float = -1.0
  caption_batch: int = 64
  out: str = ""

  def __post_init__(self):
    if isinstance(self.speakers, str):
      raise ValueError(f"speakers: expected a list of spec strings, got the string "
                       f"{self.speakers!r}")
    object.__setattr__(self, "speakers", tuple(self.speakers))
    try:
      navigator_eval.agent_choice(self.agent)
    except ValueError:
      raise ValueError(f"--agent={self.agent!r}: choose {agent_names()}") from None
    if self.family not in types.CAPACITY:
      raise ValueError(f"--family={self.family!r}: choose small or large")
    if self.split not in ("train", "val", "test"):
      raise ValueError(f"--split={self.split!r}: choose train, val or test")
    for name in ("episodes", "steps", "chunk", "beam", "caption_batch"):
      if getattr(self, name) < 1:
        raise ValueError(f"--{name.replace('_', '-')}={getattr(self, name)} must be >= 1")
    if self.first_index < 0:
      raise ValueError(f"--first-index={self.first_index} must be >= 0")
    n = generate.num_scenes(self.family, self.split)
    if self.first_index + self.episodes > n:
      raise ValueError(f"--episodes={self.episodes} from --first-index={self.first_index}: "
                       f"{self.family}/{self.split} has {n} apartments")
    if self.camera_size < 0:
      raise ValueError(f"--camera-size={self.camera_size} must be >= 0 (0 = the default)")
    if self.noise < 0:
      raise ValueError(f"--noise={self.noise} must be >= 0")
    # Parse every spec now so a typo fails before the rollout (activation's relative forms
    # parse against placeholder values here, against the real activations later).
    for spec in self.speaker_specs:
      speaker_lib.parse_speaker(spec, self.family, activation_values=[0.0, 1.0])

  @property
  def speaker_specs(self) -> tuple[str, ...]:
    """The speakers evaluated: `speakers`, or the table's rows."""
    return self.speakers or tuple(table_speakers(self.family))


# ---------------------------------------------------------------------------------- rollout
def record_views(image_size: int) -> rollout.Record:
  """The per-step outputs the speakers, the captioner and the metrics read (one robot).

  Returns a `rollout.Record` giving, for the frame after each action:
    frame: uint8 [S, S, 3] the view at the CLIP's input size S (`live.resize_frames`);
    depth_mean: [] float32 mean depth of the return pixels (`speaker.mean_depth`), metres;
    visible_fraction: [NI] float32 image fraction of each instance id;
    room: [] int32 room type under the robot, -1 unknown;
    pose: [3] float32 true pose (x m, y m, yaw rad); area: [] float32 area seen, m².
  """
  def record(prev: rollout.AgentState, new: rollout.AgentState) -> dict:
    del prev
    e = new.env
    inp = speaker_lib.speaker_input(e)
    return dict(frame=live.resize_frames(e.obs["rgb"], image_size),
                depth_mean=speaker_lib.mean_depth(inp.depth),
                visible_fraction=inp.visible_fraction, room=inp.room, pose=e.pose,
                area=e.metrics["area_seen_m2"])
  return record


def run_rollouts(agent: rollout.Agent | EpisodeAgent, scenes, keys: jax.Array, steps: int,
                 chunk: int, image_size: int, params: Any = None, progress: bool = True,
                 mesh=None) -> dict:
  """Rolls out B episodes; returns their recorded steps on the host.

  Args:
    agent: the static agent, or a `make_agent` result (its navigator steps by whole goal
      windows, `eval.navigator.chunk_fn`; its map params replace `params`).
    scenes: B apartments stacked [B, ...] (jnp arrays).
    keys: [B] PRNG keys; split(key) gives each episode's (env reset key, agent stream).
    steps, chunk: T and the steps per compiled scan (the last chunk's extra steps dropped).
    image_size: the CLIP's input side.
    params: the agent's mapping parameters (None without a map).
    mesh: a 'data' mesh (`jaxplore.parallel`, B a multiple of its devices): the episodes
      are sharded over it, each device rolling out its own; None: the default device.

  Returns:
    {record_views' keys: numpy [B, T, ...], 'compile_s': the rollout chunk's compilation,
     'rollout_s': the chunks' wall time after it (blocked on their outputs)}.
  """
  nav, nav_params = None, {}
  if isinstance(agent, EpisodeAgent):
    nav, nav_params, params, agent = agent.nav, agent.nav_params, agent.map_params, agent.agent
  t0 = time.perf_counter()
  k_reset, k_run = jax.vmap(jax.random.split, out_axes=1)(keys)
  if mesh is not None:   # the rollout's state follows its inputs' batch sharding
    k_reset, k_run, scenes = parallel.shard_batch((k_reset, k_run, scenes), mesh,
                                                  setting="episodes")
    params = None if params is None else parallel.replicate(params, mesh)
  state = jax.jit(rollout.batched(functools.partial(rollout.reset, agent), shared=(3,)))(
      k_reset, k_run, scenes, params)
  run = jax.jit(navigator_eval.chunk_fn(agent, nav, nav_params, chunk,
                                        record_views(image_size)), donate_argnums=0)
  run = run.lower(state, params).compile()
  jax.block_until_ready(state)
  compile_s = time.perf_counter() - t0
  t1 = time.perf_counter()
  outs = []
  for _ in tqdm(range(-(-steps // chunk)), desc="rollout", unit="chunk", leave=False,
                disable=not progress):
    state, o = run(state, params)
    outs.append(parallel.to_host(o))
  rollout_s = time.perf_counter() - t1
  res = {k: np.concatenate([o[k] for o in outs], axis=1)[:, :steps] for k in outs[0]}
  res.update(compile_s=compile_s, rollout_s=rollout_s)
  return res


def speaker_inputs(rec: dict, instance_category: np.ndarray,
                   activation: np.ndarray | None = None) -> speaker_lib.SpeakerInput:
  """The speakers' `SpeakerInput` [B, T, ...] from recorded steps.

  The depth image is carried as its return-pixel mean, a [1, 1] image: every speaker reads
  depth only through `speaker.mean_depth`, and mean_depth of [[m]] is m (m > 0) or 0 (m = 0,
  a frame with no return), exactly the full frame's value, at 1/H·W of the memory.

  Args:
    rec: `run_rollouts` output; instance_category: int [B, NI] per apartment;
    activation: float32 [B, T] or None (0).
  """
  d = np.asarray(rec["depth_mean"], np.float32)
  b, t = d.shape
  cat = np.broadcast_to(np.asarray(instance_category, np.int32)[:, None],
                        (b, t, instance_category.shape[-1]))
  act = np.zeros((b, t), np.float32) if activation is None else np.asarray(activation,
                                                                            np.float32)
  return speaker_lib.SpeakerInput(
      depth=jnp.asarray(d[..., None, None]),
      visible_fraction=jnp.asarray(rec["visible_fraction"], jnp.float32),
      instance_category=jnp.asarray(cat), room=jnp.asarray(rec["room"], jnp.int32),
      activation=jnp.asarray(act))


def compile_speaker(sp: speaker_lib.Speaker, inputs: speaker_lib.SpeakerInput):
  """The compiled `(inputs [B, T, ...], keys [B]) -> spoke bool [B, T]` of one speaker over
  recorded episodes (`speak_over`, vmapped over episodes)."""
  b = inputs.room.shape[0]
  fn = jax.jit(jax.vmap(lambda x, k: speaker_lib.speak_over(sp, x, k)[0]))
  return fn.lower(inputs, jax.random.split(jax.random.PRNGKey(0), b)).compile()


def run_speaker(sp: speaker_lib.Speaker, inputs: speaker_lib.SpeakerInput,
                key: jax.Array) -> np.ndarray:
  """bool [B, T]: where `sp` fires over B recorded episodes (`speak_over`, vmapped, jitted)."""
  fn = compile_speaker(sp, inputs)
  return np.asarray(fn(inputs, jax.random.split(key, inputs.room.shape[0])))


# ------------------------------------------------------------------------------- landmarks
def scene_landmarks(scene: types.Scene) -> dict:
  """O and the area of one (unbatched, numpy) apartment.

  Returns:
    {'objects': category names of its object instances (repeats kept), 'rooms': room type
     names of its rooms (repeats kept), 'area_m2': inside cells (free or obstacle) x cell²,
     the denominator of %AS}.
  """
  cats = np.asarray(scene.instance_category)
  objects = [catalog.CATEGORY_NAMES[int(c)] for c in cats
             if int(c) >= types.FIRST_OBJECT_CATEGORY]
  rt = np.asarray(scene.room_type)[: int(scene.num_rooms)]
  rooms = [catalog.ROOM_TYPES[int(r)] for r in rt if int(r) >= 0]
  inside = float((np.asarray(scene.occupancy) != types.OCC_OUTSIDE).sum() * types.CELL_SIZE**2)
  return dict(objects=objects, rooms=rooms, area_m2=inside)


def relevant_names(visible_fraction: np.ndarray, instance_category: np.ndarray,
                   fraction: float = speaker_lib.RELEVANT_FRACTION) -> list[str]:
  """Sorted category names of a view's relevant objects (each instance >= `fraction` of the
  image; as `speaker.relevant_categories`, float32 comparison)."""
  vf = np.asarray(visible_fraction, np.float32)
  cat = np.asarray(instance_category)
  keep = (vf >= np.float32(fraction)) & (cat >= types.FIRST_OBJECT_CATEGORY)
  return sorted({catalog.CATEGORY_NAMES[int(c)] for c in cat[keep]})


# ----------------------------------------------------------------------- drafts and checks
def draft_inputs(proposed: np.ndarray, view_of: np.ndarray, landmarks: Sequence[Sequence[str]],
                 clip_s: np.ndarray) -> speaker_lib.Draft:
  """The drafts [B, T] a draft-checking speaker's check reads, from the captioned views.

  Args:
    proposed: bool [B, T] the views the speaker proposed (its stage 1).
    view_of: int [B, T] index of each step's view among the captioned ones, -1 uncaptioned.
    landmarks: V captions' landmark names (`eval.nouns.CaptionNouns.landmarks`).
    clip_s: float [V] their CLIP-S.

  Raises:
    ValueError: a proposed view that was not captioned (no draft to check).
  """
  proposed = np.asarray(proposed, bool)
  missing = proposed & (view_of < 0)
  if missing.any():
    b, t = np.argwhere(missing)[0]
    raise ValueError(f"episode {b} step {t + 1}: proposed but not captioned ({int(missing.sum())}"
                     " such views): the run must caption every view the speaker proposes")
  per_view = speaker_lib.drafts_from(list(landmarks), np.asarray(clip_s, np.float32))
  idx = np.maximum(view_of, 0)
  pick = lambda x: np.asarray(x)[idx] if len(landmarks) else np.zeros(  # noqa: E731
      view_of.shape + np.asarray(x).shape[1:], np.asarray(x).dtype)
  valid = proposed & (view_of >= 0)
  return speaker_lib.Draft(objects=pick(per_view.objects) & valid[..., None],
                           rooms=pick(per_view.rooms) & valid[..., None],
                           clip_s=np.where(valid, pick(per_view.clip_s), 0.0).astype(np.float32),
                           valid=valid)


def compile_verify(sp: speaker_lib.Verified, inputs: speaker_lib.SpeakerInput,
                   drafts: speaker_lib.Draft):
  """The compiled `(inputs [B, T, ...], drafts [B, T, ...]) -> spoke bool [B, T]` of a
  draft-checking speaker's check (`verify_over`, vmapped over episodes)."""
  fn = jax.jit(jax.vmap(lambda x, d: speaker_lib.verify_over(sp, x, d)[0]))
  return fn.lower(inputs, jax.tree.map(jnp.asarray, drafts)).compile()


def _episode_speaker(steps: int, spoke: np.ndarray, view_of: np.ndarray, first: int,
                     texts: Sequence[str], nouns: Sequence[Sequence[str]], scores: np.ndarray,
                     visible_fraction: np.ndarray, instance_category: np.ndarray,
                     pose: np.ndarray | None, land: dict, share: float
                     ) -> tuple[dict, list[dict]]:
  """One speaker's metrics and caption rows on one episode.

  Args:
    spoke: bool [T] where it spoke; view_of: int [T] (index into texts / nouns / scores);
    first: the episode's first view index (rows' `view` is relative to the episode);
    visible_fraction: [T, NI]; pose: [T, 3] or None; land: `scene_landmarks`'s dict;
    share: %AS as a fraction.
  """
  caps, rows = [], []
  for st in np.flatnonzero(spoke):
    v = int(view_of[st])
    rel = relevant_names(visible_fraction[st], instance_category)
    caps.append(episode_lib.Caption(step=int(st) + 1, text=texts[v], nouns=list(nouns[v]),
                                    relevant=rel, clip_s=float(scores[v])))
    row = dict(step=int(st) + 1, view=v - first, text=texts[v], nouns=list(nouns[v]),
               relevant=rel, clip_s=round(float(scores[v]), 4))
    if pose is not None:
      row["pose"] = [round(float(x), 4) for x in pose[st]]
    rows.append(row)
  m = episode_lib.episode_metrics(episode_lib.Episode(
      steps=steps, captions=caps, objects=land["objects"], rooms=land["rooms"],
      area_seen=share))
  return m, rows


# ---------------------------------------------------------------------------------- the job
def _resolve_speakers(specs: Sequence[str], family: str, activations: np.ndarray | None
                      ) -> list[tuple[str, speaker_lib.Speaker]]:
  return [(s, speaker_lib.parse_speaker(s, family, activation_values=activations))
          for s in specs]


def evaluate_episodes(cfg: EpisodesEvalConfig, progress: bool = True,
                      captioner: live.LiveCaptioner | None = None) -> dict:
  """Runs the job (module docstring) and writes its files; returns the result.

  Args:
    cfg: the job.
    progress: tqdm bars on stderr.
    captioner: an already loaded `LiveCaptioner` (tests, benches); default: load
      `cfg.captioner_checkpoint` with `cfg.caption_batch` and `cfg.beam`.

  Returns:
    {'rows': one dict per speaker (the table's row: speaker, threshold, Loq (x 100), Cov, Div,
     CLIP-S, IoU, %AS, ED-S, captions per episode, ...), 'episodes': the per-episode
     documents, 'calibration': {A: our threshold} or None, 'timing': phase seconds and
     throughput, 'out': the folder, 'table': the printed table}.
  """
  t_start = time.perf_counter()
  timing: dict[str, float] = {}
  out = cfg.out or os.path.join("runs", f"episodes-{cfg.family}-{cfg.split}-"
                                + time.strftime("%Y%m%d-%H%M%S"))
  os.makedirs(out, exist_ok=True)
  if captioner is None:
    path = live.resolve(cfg.captioner_checkpoint)
    if path is None:
      raise ValueError(f"--captioner-checkpoint={cfg.captioner_checkpoint!r}: the episode "
                       "metrics need captions; weights/captioner/ holds no checkpoint")
    captioner = live.LiveCaptioner(path, batch=cfg.caption_batch, beam=cfg.beam,
                                   grounded=None if cfg.grounded < 0 else cfg.grounded)
  t = time.perf_counter()
  captioner.warm()
  from jaxplore.eval import nouns as nouns_lib
  nouns_lib.nouns("a chair")      # loads spaCy and the synonym matcher (seconds, once)
  timing["caption_compile_s"] = time.perf_counter() - t

  camera = (CameraConfig() if cfg.camera_size == 0
            else CameraConfig(width=cfg.camera_size, rows=cfg.camera_size))
  env = LocoBotEnv(EnvConfig(camera=camera, noise=NoiseConfig(scale=cfg.noise)))
  agent = make_agent(cfg.agent, env, cfg.family, cfg.mapper_checkpoint)
  indices = list(range(cfg.first_index, cfg.first_index + cfg.episodes))
  scenes_np = generate.generate_batch(cfg.family, cfg.split, indices)
  scenes = jax.tree.map(jnp.asarray, scenes_np)
  keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.episodes)
  # Episodes over as many of this process's devices as share them equally.
  rec = run_rollouts(agent, scenes, keys, cfg.steps, cfg.chunk, captioner.image_size,
                     progress=progress,
                     mesh=parallel.mesh_for(cfg.episodes, jax.local_devices()))
  timing["rollout_compile_s"], timing["rollout_s"] = rec.pop("compile_s"), rec.pop("rollout_s")
  b, steps = rec["depth_mean"].shape
  inst_cat = np.asarray(scenes_np.instance_category)

  # Activation of every view (only when an activation speaker is asked for).
  needs_act = any(speaker_lib.parse_speaker(s, cfg.family, activation_values=[0.0, 1.0])
                  .needs_activation for s in cfg.speaker_specs)
  activation, calibration = None, None
  t = time.perf_counter()
  if needs_act:
    frames = rec["frame"].reshape((-1,) + rec["frame"].shape[2:])
    activation = captioner.activation(frames).reshape(b, steps)
    calibration = speaker_lib.calibrate_activation(activation, cfg.family)
  timing["activation_s"] = time.perf_counter() - t

  # Speakers over the recorded inputs, on device.
  t = time.perf_counter()
  resolved = _resolve_speakers(cfg.speaker_specs, cfg.family, activation)
  inputs = speaker_inputs(rec, inst_cat, activation)
  compiled = [compile_speaker(sp, inputs) for _, sp in resolved]
  timing["speakers_compile_s"] = time.perf_counter() - t
  t = time.perf_counter()
  keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1), b)
  # For a draft-checking speaker these are its proposals; its check runs after captioning.
  spoke = {spec: np.asarray(fn(inputs, keys)) for (spec, _), fn in zip(resolved, compiled)}
  timing["speakers_s"] = time.perf_counter() - t

  # Caption the union of the selected views once.
  union = np.zeros((b, steps), bool)
  for s in spoke.values():
    union |= s
  eb, et = np.nonzero(union)                     # row-major: episode, then step order
  view_of = -np.ones((b, steps), np.int64)       # (episode, step) -> index into the union
  view_of[eb, et] = np.arange(len(eb))
  t = time.perf_counter()
  feats = captioner.encode(rec["frame"][eb, et])
  timing["clip_s"] = time.perf_counter() - t
  t = time.perf_counter()
  texts = captioner.captions(feats.grid)
  timing["decode_s"] = time.perf_counter() - t
  t = time.perf_counter()
  # spaCy runs on the host: tag each distinct caption once (a captioner repeats itself).
  distinct = sorted(set(texts))
  tagged = dict(zip(distinct, (n.landmarks for n in nouns_lib.nouns_batch(distinct))))
  nouns = [tagged[x] for x in texts]
  timing["nouns_s"] = time.perf_counter() - t
  t = time.perf_counter()
  scores = captioner.clip_s(feats.embedding, texts)
  timing["clip_score_s"] = time.perf_counter() - t

  # Draft-checking speakers: their proposals' captions are the drafts; the check speaks.
  t = time.perf_counter()
  drafted = {}
  for spec, sp in resolved:
    if getattr(sp, "needs_draft", False):
      drafted[spec] = spoke[spec].sum(axis=1)
      drafts = draft_inputs(spoke[spec], view_of, nouns, scores)
      spoke[spec] = np.asarray(compile_verify(sp, inputs, drafts)(
          inputs, jax.tree.map(jnp.asarray, drafts)))
  timing["verify_s"] = time.perf_counter() - t
  timing["speakers_s"] += timing["verify_s"]     # a speaker's time includes its check

  # Metrics per speaker and episode.
  t = time.perf_counter()
  docs, per_speaker = [], {spec: [] for spec in spoke}
  for i in range(b):
    land = scene_landmarks(jax.tree.map(lambda x: x[i], scenes_np))
    area_seen = float(rec["area"][i, -1])
    share = min(area_seen / land["area_m2"], 1.0) if land["area_m2"] > 0 else 0.0
    ep_views = view_of[i][union[i]]
    first = int(ep_views[0]) if len(ep_views) else 0
    doc = dict(episode=i, scene=f"{cfg.family}/{cfg.split}/{indices[i]}", agent=agent.name,
               steps=steps, area_seen_m2=round(area_seen, 3),
               apartment_area_m2=round(land["area_m2"], 3), area_seen_fraction=share,
               objects=land["objects"], rooms=land["rooms"],
               views=f"views_{i:03d}.npz", speakers={})
    for spec, sp in resolved:
      m, rows = _episode_speaker(steps, spoke[spec][i], view_of[i], first, texts, nouns, scores,
                                 rec["visible_fraction"][i], inst_cat[i], rec["pose"][i],
                                 land, share)
      if spec in drafted:
        m["drafts"] = int(drafted[spec][i])
      per_speaker[spec].append(m)
      doc["speakers"][spec] = dict(resolved=sp.spec, metrics=m, captions=rows)
    docs.append(doc)
    sel = union[i]
    np.savez_compressed(os.path.join(out, doc["views"]), frames=rec["frame"][i][sel],
                        steps=np.flatnonzero(sel) + 1,
                        texts=np.asarray([texts[v] for v in view_of[i][sel]], dtype=str),
                        clip_s=np.asarray(scores, np.float64)[view_of[i][sel]])
    np.savez_compressed(os.path.join(out, f"inputs_{i:03d}.npz"),
                        depth_mean=rec["depth_mean"][i], room=rec["room"][i],
                        visible_fraction=rec["visible_fraction"][i].astype(np.float32),
                        instance_category=inst_cat[i], pose=rec["pose"][i],
                        activation=(np.zeros(steps, np.float32) if activation is None
                                    else activation[i]))
    with open(os.path.join(out, f"episode_{i:03d}.json"), "w") as f:
      json.dump(doc, f)
  timing["metrics_s"] = time.perf_counter() - t

  device = jax.devices()[0]
  kind = captioner.clip.config.vision.kind
  rows = []
  for spec, sp in resolved:
    d = episode_lib.dataset_metrics(per_speaker[spec])
    caps = float(np.mean([m["captions"] for m in per_speaker[spec]]))
    rows.append(dict(
        family=cfg.family, split=cfg.split, agent=agent.name, episodes=b, steps=steps,
        speaker=spec, resolved=sp.spec, **{k: d[k] for k in episode_lib.METRIC_KEYS},
        captions_per_episode=round(caps, 2), beam=cfg.beam, captioner=_short(captioner.workdir),
        calibration=_note(sp, calibration, kind, per_speaker[spec]),
        device=f"{device.platform}:{device.device_kind}", seed=cfg.seed, noise=cfg.noise,
        camera=f"{camera.rows}x{camera.width}"))
  steady = sum(timing[k] for k in ("rollout_s", "activation_s", "speakers_s", "clip_s",
                                   "decode_s", "nouns_s", "clip_score_s", "metrics_s"))
  timing.update(
      wall_s=time.perf_counter() - t_start, steady_s=steady,
      episodes_per_s=b / steady if steady > 0 else None,
      env_steps_per_s=b * steps / timing["rollout_s"] if timing["rollout_s"] > 0 else None,
      captions_decoded=int(len(texts)),
      captions_spoken=int(sum(int(s.sum()) for s in spoke.values())),
      captions_per_s=(len(texts) / (timing["clip_s"] + timing["decode_s"] + timing["nouns_s"]
                                    + timing["clip_score_s"]) if len(texts) else None))
  result = dict(rows=rows, episodes=docs, calibration=calibration, timing=timing, out=out,
                config=dataclasses.asdict(cfg), encoder=kind,
                drafts={spec: float(np.mean(d)) for spec, d in drafted.items()})
  result["table"] = format_table(result)
  with open(os.path.join(out, "table.txt"), "w") as f:
    f.write(result["table"] + "\n")
  with open(os.path.join(out, "result.json"), "w") as f:
    json.dump({k: v for k, v in result.items() if k != "episodes"}, f, indent=1,
              default=float)
  return result


def _short(path: str) -> str:
  """A path relative to the working directory when it lies below it (CSV rows that read the
  same on every clone)."""
  rel = os.path.relpath(os.path.abspath(path))
  return path if rel.startswith(os.pardir) else rel


def _note(sp: speaker_lib.Speaker, calibration: dict[float, float] | None, kind: str,
          metrics: Sequence[dict]) -> str:
  """The row's `calibration` column: where its thresholds come from, in words."""
  if sp.needs_activation:
    return _calibration_note(calibration, kind)
  if getattr(sp, "needs_draft", False):
    drafts = float(np.mean([m.get("drafts", 0) for m in metrics]))
    return (f"drafts checked before speaking (speaker/verified.py): {drafts:.1f} views "
            "proposed and captioned per episode; thresholds per family from the sweep on "
            "small/val and large/val (speaker.verified.PRESETS)")
  return ""


def _calibration_note(calibration: dict[float, float] | None, kind: str) -> str:
  """Where the activation thresholds come from, in words, with their values."""
  if not calibration:
    return ""
  pairs = ", ".join(f"A {a:g} -> {v:.4f}" for a, v in calibration.items())
  what = ("the mean of the ViT tower's projected [CLS] embedding: the shipped CLIP has no "
          "conv feature map" if kind == "vit" else "the mean of the ResNet tower's last "
          "feature map projected by its attention pool")
  return ("calibrated on these episodes' activations by speaker.calibrate_activation (the "
          f"quantiles of the paper's Loq per A; activation = {what}): {pairs}")


# ------------------------------------------------------------------------ re-scoring a run
def load_run(out: str) -> dict:
  """A finished run's recorded steps, captions and landmarks, for scoring other speakers.

  Returns:
    {'family', 'split', 'steps', 'episodes': B, 'inputs': `SpeakerInput` [B, T, ...],
     'view_of': int [B, T] (-1 uncaptioned), 'texts', 'nouns' (landmark names), 'clip_s'
     (float [V]), 'visible_fraction' [B, T, NI], 'instance_category' [B, NI],
     'landmarks': B `scene_landmarks`-like dicts, 'share': B %AS fractions, 'activation'
     [B, T] or None}.

  Raises:
    ValueError: a folder that holds no finished run (result.json, episode_XXX.json,
      views_XXX.npz, inputs_XXX.npz).
  """
  path = os.path.join(out, "result.json")
  if not os.path.isfile(path):
    raise ValueError(f"{out}: no result.json; expected a `jaxplore evaluate episodes` folder")
  with open(path) as f:
    cfg = json.load(f)["config"]
  docs, views, inps = [], [], []
  for i in range(cfg["episodes"]):
    names = [os.path.join(out, f"{k}_{i:03d}.{e}") for k, e in
             (("episode", "json"), ("views", "npz"), ("inputs", "npz"))]
    for n in names:
      if not os.path.isfile(n):
        raise ValueError(f"{out}: {os.path.basename(n)} is missing (runs written before "
                         "inputs_XXX.npz existed cannot be re-scored)")
    with open(names[0]) as f:
      docs.append(json.load(f))
    views.append(dict(np.load(names[1])))
    inps.append(dict(np.load(names[2])))
  b, steps = len(docs), int(docs[0]["steps"])
  texts, scores = [], []
  view_of = -np.ones((b, steps), np.int64)
  for i, v in enumerate(views):
    if "texts" not in v:
      raise ValueError(f"{out}: views_{i:03d}.npz has no captions (an older run)")
    view_of[i, np.asarray(v["steps"]) - 1] = len(texts) + np.arange(len(v["texts"]))
    texts += [str(x) for x in v["texts"]]
    scores.append(np.asarray(v["clip_s"], np.float64))
  from jaxplore.eval import nouns as nouns_lib
  distinct = sorted(set(texts))
  tagged = dict(zip(distinct, (n.landmarks for n in nouns_lib.nouns_batch(distinct))))
  inst_cat = np.stack([x["instance_category"] for x in inps])
  rec = {k: np.stack([x[k] for x in inps]) for k in ("depth_mean", "visible_fraction", "room")}
  act = np.stack([x["activation"] for x in inps]).astype(np.float32)
  has_act = bool(np.any(act != 0))
  return dict(family=cfg["family"], split=cfg["split"], steps=steps, episodes=b,
              inputs=speaker_inputs(rec, inst_cat, act if has_act else None),
              view_of=view_of, texts=texts, nouns=[tagged[x] for x in texts],
              clip_s=np.concatenate(scores) if scores else np.zeros(0),
              visible_fraction=rec["visible_fraction"], instance_category=inst_cat,
              landmarks=[dict(objects=d["objects"], rooms=d["rooms"]) for d in docs],
              share=[float(d["area_seen_fraction"]) for d in docs],
              activation=act if has_act else None)


def _score_run(run: dict, spoke: np.ndarray) -> list[dict]:
  """Per-episode metrics of one speaker's decisions [B, T] on a loaded run."""
  out = []
  for i in range(run["episodes"]):
    m, _ = _episode_speaker(run["steps"], spoke[i], run["view_of"][i], 0, run["texts"],
                            run["nouns"], run["clip_s"], run["visible_fraction"][i],
                            run["instance_category"][i], None, run["landmarks"][i],
                            run["share"][i])
    out.append(m)
  return out


def rescore(out: str | dict, specs: Sequence[str], seed: int = 0) -> list[dict]:
  """Scores speakers on a finished run's recorded steps and captions (no rollout, no decoding).

  Every view a speaker selects (a draft-checking speaker: proposes) must have been captioned
  in the run (after `always`, all are).

  Args:
    out: the run folder (or `load_run`'s result, to score many spec lists on one load).
    specs: speaker spec strings (the run's family presets; activation's relative forms
      against the run's activations).

  Returns:
    one dict per spec: speaker, resolved, the dataset means of `episode.METRIC_KEYS`,
    captions_per_episode, drafts_per_episode (draft-checking speakers; else None).
  """
  run = load_run(out) if isinstance(out, str) else out
  rows = []
  keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1), run["episodes"])
  for spec in specs:
    sp = speaker_lib.parse_speaker(spec, run["family"], activation_values=run["activation"])
    spoke = np.asarray(compile_speaker(sp, run["inputs"])(run["inputs"], keys))
    drafts = None
    if getattr(sp, "needs_draft", False):
      drafts = float(spoke.sum(axis=1).mean())
      d = draft_inputs(spoke, run["view_of"], run["nouns"], run["clip_s"])
      spoke = np.asarray(compile_verify(sp, run["inputs"], d)(
          run["inputs"], jax.tree.map(jnp.asarray, d)))
    per = _score_run(run, spoke)
    dm = episode_lib.dataset_metrics(per)
    rows.append(dict(speaker=spec, resolved=sp.spec, **{k: dm[k] for k in
                                                        episode_lib.METRIC_KEYS},
                     captions_per_episode=float(np.mean([m["captions"] for m in per])),
                     drafts_per_episode=drafts))
  return rows


def sweep_verified(out: str | dict, grid: dict[str, Sequence[float]]) -> list[dict]:
  """Every combination of `grid`'s verified-speaker settings on a finished run, best first.

  The thresholds enter one compiled program as arrays (the speaker's rules are jnp ops on
  its fields), so a grid of thousands compiles once.

  Args:
    out: the run folder or `load_run`'s result (it must have captioned every view: run it
      with `always`).
    grid: {setting: values} over `speaker.Verified`'s fields; the others take the family's
      preset.

  Returns:
    one dict per combination, sorted by ED-S (highest first): the settings, the spec, the
    dataset means of `episode.METRIC_KEYS`, captions_per_episode, drafts_per_episode.
  """
  import itertools

  run = load_run(out) if isinstance(out, str) else out
  fields = [f.name for f in dataclasses.fields(speaker_lib.Verified)]
  for k in grid:
    if k not in fields:
      raise ValueError(f"grid: {k!r} is not a verified-speaker setting; expected {fields}")
  if (run["view_of"] < 0).any():
    raise ValueError("sweep_verified: the run did not caption every view (run it with always)")
  preset = dict(speaker_lib.PRESETS[run["family"]])
  names = list(grid)
  combos = list(itertools.product(*(grid[k] for k in names)))
  params = {k: np.array([c[j] for c in combos], np.float32) for j, k in enumerate(names)}
  all_views = np.ones(run["view_of"].shape, bool)
  drafts = jax.tree.map(jnp.asarray, draft_inputs(all_views, run["view_of"], run["nouns"],
                                                  run["clip_s"]))

  def one(p, x, d):
    sp = speaker_lib.Verified(**{**preset, **p})
    proposed = jax.vmap(sp.propose)(x)
    return speaker_lib.verify_over(sp, x, d.replace(valid=d.valid & proposed))[0], proposed

  fn = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)), in_axes=(0, None, None)))
  spoke, proposed = jax.device_get(fn(params, run["inputs"], drafts))
  ints = {f.name for f in dataclasses.fields(speaker_lib.Verified) if f.type in (int, "int")}
  rows = []
  for c, (s, pr) in enumerate(zip(spoke, proposed)):
    settings = {**preset, **{k: (int(combos[c][j]) if k in ints else float(combos[c][j]))
                             for j, k in enumerate(names)}}
    sp = speaker_lib.Verified(**settings)
    per = _score_run(run, np.asarray(s))
    dm = episode_lib.dataset_metrics(per)
    rows.append(dict(settings, spec=sp.spec, **{k: dm[k] for k in episode_lib.METRIC_KEYS},
                     captions_per_episode=float(np.mean([m["captions"] for m in per])),
                     drafts_per_episode=float(np.asarray(pr).sum(axis=1).mean())))
  rows.sort(key=lambda r: -r["ED-S"])
  return rows


# ------------------------------------------------------------------------------------ table
def _label(spec: str) -> str:
  name, _, arg = spec.partition(":")
  if name == "depth":
    return f"D >= {arg}"
  if name == "objects":
    return f"O >= {arg}"
  if name == "activation":
    return f"A >= {arg[len('paper'):]}" if arg.startswith("paper") else f"A >= {arg}"
  return spec


def goal_check(rows: Sequence[dict]) -> dict | None:
  """The better speaker's ED-S against the best threshold policy's (depth / objects /
  activation rows), or None when either is missing: {'better', 'best_threshold', 'ed_s',
  'best_ed_s', 'gain' (ratio - 1)}."""
  better = [r for r in rows if r["speaker"].split(":")[0] == BETTER_SPEAKER]
  thresh = [r for r in rows if r["speaker"].split(":")[0] in ("depth", "objects", "activation")]
  if not better or not thresh:
    return None
  bt = max(thresh, key=lambda r: r["ED-S"])
  bs = max(better, key=lambda r: r["ED-S"])
  gain = bs["ED-S"] / bt["ED-S"] - 1.0 if bt["ED-S"] > 0 else None
  return dict(better=bs["speaker"], best_threshold=bt["speaker"], ed_s=bs["ED-S"],
              best_ed_s=bt["ED-S"], gain=gain)


def format_table(result: dict) -> str:
  """The printed table: the paper's columns (Loq x 100) plus IoU(N, O), %AS and captions."""
  rows = result["rows"]
  r0 = rows[0]
  tm = result["timing"]
  lines = [f"{r0['family']}/{r0['split']}: {r0['episodes']} episodes x {r0['steps']} steps, "
           f"agent {r0['agent']}, captioner {r0['captioner']} (beam {r0['beam']}), "
           f"{r0['device']}, camera {r0['camera']}",
           f"{'speaker':<14} {'Loq':>7} {'Cov':>6} {'Div':>6} {'CLIP-S':>7} {'ED-S':>7} "
           f"{'IoU':>6} {'%AS':>6} {'caps/ep':>8}"]
  for r in rows:
    lines.append(f"{_label(r['speaker']):<14} {100 * r['Loq']:>7.2f} {r['Cov']:>6.3f} "
                 f"{r['Div']:>6.3f} {r['CLIP-S']:>7.3f} {r['ED-S']:>7.4f} {r['IoU']:>6.3f} "
                 f"{r['%AS']:>6.3f} {r['captions_per_episode']:>8.1f}")
  if result.get("calibration"):
    lines.append("activation thresholds " + _calibration_note(result["calibration"],
                                                              result["encoder"]))
  for spec, d in (result.get("drafts") or {}).items():
    r = next(x for x in rows if x["speaker"] == spec)
    lines.append(f"{spec}: {d:.1f} views proposed and drafted per episode, "
                 f"{r['captions_per_episode']:.1f} spoken (their check: {r['resolved']})")
  g = goal_check(rows)
  if g is not None:
    gain = "n/a (best threshold ED-S is 0)" if g["gain"] is None else f"{100 * g['gain']:+.1f} %"
    lines.append(f"goal check: {g['better']} ED-S {g['ed_s']:.4f} vs best threshold policy "
                 f"{g['best_threshold']} {g['best_ed_s']:.4f}: {gain} (goal >= +10 %)")
  lines.append(f"time: {tm['wall_s']:.1f} s wall (rollout {tm['rollout_s']:.1f} s + compile "
               f"{tm['rollout_compile_s']:.1f} s; {tm['captions_decoded']} views captioned in "
               f"{tm['decode_s']:.1f} s)")
  return "\n".join(lines)


def throughput_row(result: dict) -> dict:
  """One CSV row of the job's throughput (benchmarks/results/episodes.csv)."""
  r0, tm, cfg = result["rows"][0], result["timing"], result["config"]
  keep = ("episodes_per_s", "env_steps_per_s", "captions_per_s", "captions_decoded",
          "captions_spoken", "rollout_s", "activation_s", "speakers_s", "clip_s", "decode_s",
          "nouns_s", "clip_score_s", "metrics_s", "steady_s", "rollout_compile_s",
          "caption_compile_s", "speakers_compile_s", "wall_s")
  return dict(family=r0["family"], split=r0["split"], agent=r0["agent"],
              episodes=r0["episodes"], steps=r0["steps"], speakers=len(result["rows"]),
              beam=r0["beam"], caption_batch=cfg["caption_batch"], chunk=cfg["chunk"],
              camera=r0["camera"], device=r0["device"],
              **{k: (None if tm[k] is None else round(float(tm[k]), 4)) for k in keep})


def _main(argv: Sequence[str] | None = None) -> int:
  """`python -m jaxplore.eval.episodes sweep RUN_DIR [--top K] [--json FILE]`: the verified
  speaker's sweep (`sweep_verified` over `speaker.verified.SWEEP_GRID`) on a finished run
  that captioned every view (run with `always`, e.g. the table's speakers)."""
  import argparse

  p = argparse.ArgumentParser(prog="python -m jaxplore.eval.episodes")
  sub = p.add_subparsers(dest="cmd", required=True)
  sw = sub.add_parser("sweep", help="sweep the verified speaker's settings on a run folder")
  sw.add_argument("run_dir")
  sw.add_argument("--top", type=int, default=20, help="rows to print (best ED-S first)")
  sw.add_argument("--json", default=None, help="write every row to this file")
  a = p.parse_args(argv)
  rows = sweep_verified(a.run_dir, {k: list(v) for k, v in speaker_lib.SWEEP_GRID.items()})
  if a.json:
    with open(a.json, "w") as f:
      json.dump(rows, f, indent=1)
  for r in rows[:a.top]:
    print(f"{r['ED-S']:.4f}  CLIP-S {r['CLIP-S']:.3f}  IoU {r['IoU']:.3f}  "
          f"captions/ep {r['captions_per_episode']:5.1f}  {r['spec']}")
  return 0


if __name__ == "__main__":
  raise SystemExit(_main())
