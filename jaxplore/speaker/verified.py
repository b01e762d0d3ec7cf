"""The verified-novelty speaker: propose on device, draft a caption, speak only if it checks out.

Why. The threshold speakers decide from the view alone and speak hundreds of times an
episode; the novelty speaker (`policies.Novelty`) guesses what a caption would name and so
speaks ~8 times, naming few landmarks: a captioner names objects that are not in view (the
CPU one in most captions, the shipped one in about a third), so the view is a poor guess of
the caption. ED-S = mean CLIP-S x IoU(N, O) x %AS rewards a description that (a) names many
of the home's landmarks, (b) names few that are not there and (c) is said on views its
captions fit. This speaker looks at the caption itself before it is said:

  1. Proposal (on device, per step, `Verified.speak`): the view is worth a draft when its mean
     depth is >= `min_depth` m (0 = off) and some object instance covers >= `min_object` of
     the image (0 = off; the semantic sensor, as the paper's object speaker reads it).
  2. Draft: the proposed view is captioned (the evaluation job's union of views, or one
     batched call per chunk in `jaxplore explore`); its landmark nouns (`eval.nouns`, synonyms
     resolved) and its CLIP-S with the view make a `Draft`.
  3. Check (on device, `Verified.verify`, in step order, the caption memory in
     `SpeakerState.said_categories` / `said_rooms`): the draft is spoken when
       - grounded: at most `max_ungrounded` of its landmarks fail the check against what the
         agent observes: an object category is grounded when its instances cover >=
         `ground_fraction` of the view in the semantic image (summed over instances); a room
         type when it is the room the view is taken in (`SpeakerInput.room`, the simulator's
         room sensor; the captioner's training captions name that room, `caption.describe`);
         a room named while the room is unknown (-1, a doorway) is ungrounded;
       - novel: it names >= `min_new` landmarks (objects or rooms) that no spoken caption of
         the episode has named;
       - fitting: its CLIP-S is >= `min_clip_s`;
     or, instead of novel and fitting, a repeat that fits very well: its CLIP-S is >=
     `repeat_clip_s` (off above 2.5). ED-S is mean CLIP-S x landmark IoU x %AS, so such
     repeats raise the mean CLIP-S and leave the landmark set, and so the IoU, as it is.
     When it speaks, the caption's landmarks (all of them, as ED-S's N counts them) enter the
     memory.

It reads only what the agent observes: the RGB-D view (depth, CLIP), the semantic / instance
sensor (`visible_fraction` with its instances' categories), the room sensor, and its own
captions with their CLIP-S; never the environment's object list (ED-S's O) or the pose.

Thresholds per family (`PRESETS`; `parse_speaker("verified", family)`) were chosen by a
sweep (`eval.episodes.sweep_verified`, the grid `SWEEP_GRID`: 6,480 settings) over the
always-captioned views of the scripted explorer's 8 x 500-step episodes (seed 0, noise 1, the
shipped captioner, greedy) on small/VAL and large/VAL: the setting with the best mean ED-S
per family (the first of equal ones in the grid's order). The tables are reported on
small/val and large/TEST, so the small row's selection set is also its evaluation set (as
the paper's thresholds were chosen), the large row's is not. The presets belong to the
captioner they were swept with: a captioner that grounds better changes what pays.

What the sweeps found, with their numbers, is in benchmarks/README.md ("The verified
speaker's sweeps"). In short: with a captioner that names what is in view, speaking every
caption already reaches the highest landmark IoU, so a rule that drops captions to raise the
mean CLIP-S loses landmarks; on large apartments the lever is to keep every grounded caption
that names a new landmark and add the repeats that fit their view very well
(`repeat_clip_s`).
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxplore.scenes import catalog
from jaxplore.speaker import base
from jaxplore.speaker.base import SpeakerInput, SpeakerState
from jaxplore.speaker.policies import Speaker, fmt


# Thresholds per family (the module docstring says how they were chosen); a spec's explicit
# settings override them. max_ungrounded=9 turns the grounding check off (a caption names at
# most 3 object groups and a room).
PRESETS: dict[str, dict[str, float | int]] = {
    "small": dict(min_depth=0.0, min_object=0.0, ground_fraction=0.005, max_ungrounded=0,
                  min_new=1, min_clip_s=1.5, repeat_clip_s=2.0),
    "large": dict(min_depth=0.0, min_object=0.0, ground_fraction=0.005, max_ungrounded=3,
                  min_new=1, min_clip_s=0.0, repeat_clip_s=1.9),
}
# The sweep's grid (module docstring): 9 x 5 x 3 x 2 x 2 x 2 x 6 = 6,480 settings.
SWEEP_GRID: dict[str, tuple[float, ...]] = dict(
    min_clip_s=(0.0, 1.2, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0), max_ungrounded=(0, 1, 2, 3, 9),
    ground_fraction=(0.005, 0.015, 0.05), min_new=(1, 2), min_depth=(0.0, 1.0),
    min_object=(0.0, 0.05), repeat_clip_s=(1.8, 1.9, 2.0, 2.1, 2.2, 3.0))


@struct.dataclass
class Draft:
  """A drafted caption of one view, as the check reads it (one robot, one step; add leading
  axes under scan / vmap).

  Attributes:
    objects: [NUM_CATEGORIES] bool object categories the caption names (synonyms resolved).
    rooms: [NUM_ROOM_TYPES] bool room types it names.
    clip_s: [] float32 CLIP-S of the caption with its view, in [0, 2.5].
    valid: [] bool there is a draft (the view was proposed and captioned); a step without
      one never speaks.
  """
  objects: jax.Array
  rooms: jax.Array
  clip_s: jax.Array
  valid: jax.Array


def mentions(landmarks: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
  """The mention vectors of a caption's landmark names (`eval.nouns.CaptionNouns.landmarks`).

  Returns:
    (objects bool [NUM_CATEGORIES], rooms bool [NUM_ROOM_TYPES]).

  Raises:
    ValueError: a name that is neither a catalog category nor a room type.
  """
  objects = np.zeros(base.NUM_CATEGORIES, bool)
  rooms = np.zeros(base.NUM_ROOM_TYPES, bool)
  for name in landmarks:
    if name in catalog.ROOM_ID:
      rooms[catalog.ROOM_ID[name]] = True
    elif name in catalog.CATEGORY_ID:
      objects[catalog.CATEGORY_ID[name]] = True
    else:
      raise ValueError(f"landmarks: {name!r} is neither a catalog category nor a room type")
  return objects, rooms


def drafts_from(landmarks: Sequence[Sequence[str] | None], clip_s: Sequence[float]) -> Draft:
  """A [T] `Draft` (numpy leaves) from per-step landmark names and CLIP-S; None = no draft.

  Args:
    landmarks: T entries, each a caption's landmark names or None (no caption at that step).
    clip_s: T CLIP-S values (ignored where landmarks is None).
  """
  if len(landmarks) != len(clip_s):
    raise ValueError(f"landmarks / clip_s: expected one CLIP-S per step, got {len(landmarks)} "
                     f"and {len(clip_s)}")
  t = len(landmarks)
  objects = np.zeros((t, base.NUM_CATEGORIES), bool)
  rooms = np.zeros((t, base.NUM_ROOM_TYPES), bool)
  valid = np.zeros(t, bool)
  for k, names in enumerate(landmarks):
    if names is not None:
      objects[k], rooms[k] = mentions(names)
      valid[k] = True
  scores = np.where(valid, np.asarray(clip_s, np.float32), 0.0).astype(np.float32)
  return Draft(objects=objects, rooms=rooms, clip_s=scores, valid=valid)


def category_fraction(inputs: SpeakerInput) -> jax.Array:
  """[NUM_CATEGORIES] float32 image fraction of each object category in the view, summed over
  all its visible instances (structural categories are 0)."""
  return base.category_area(inputs, 0.0)


@dataclasses.dataclass(frozen=True)
class Verified(Speaker):
  """Proposes views on device, speaks the drafts that check out (module docstring).

  `speak` is the proposal stage only (it leaves the memory alone); `verify` is the check,
  which updates the memory from the spoken caption's landmarks. `verify_over` runs it over an
  episode's steps. Callers test `needs_draft` to run the two stages.

  Attributes:
    min_depth: proposal: mean depth gate, metres (0 = off).
    min_object: proposal: some object instance covers >= this image fraction (0 = off).
    ground_fraction: check: a named category is grounded when its instances cover >= this
      image fraction.
    max_ungrounded: check: landmarks a spoken caption may name that fail grounding (>= 0).
    min_new: check: landmarks not yet said that a spoken caption names (>= 1).
    min_clip_s: check: CLIP-S a spoken caption reaches (0..2.5).
    repeat_clip_s: check: a grounded draft that names nothing new is still spoken when its
      CLIP-S reaches this (> 2.5 = never, the default). ED-S averages CLIP-S over the spoken
      captions, so well-matched repeats raise it without lowering the landmark IoU.
  """
  min_depth: float = 0.0
  min_object: float = 0.0
  ground_fraction: float = 0.015
  max_ungrounded: int = 0
  min_new: int = 1
  min_clip_s: float = 1.6
  repeat_clip_s: float = 3.0
  name: ClassVar[str] = "verified"
  needs_draft: ClassVar[bool] = True

  def propose(self, inputs: SpeakerInput) -> jax.Array:
    """[] bool: the view gets a draft (stage 1)."""
    depth_ok = base.mean_depth(inputs.depth) >= self.min_depth
    # relevant_instances at fraction 0: every object instance (structural ids never count).
    biggest = jnp.max(jnp.where(base.relevant_instances(inputs, 0.0), inputs.visible_fraction,
                                0.0))
    object_ok = (self.min_object <= 0) | (biggest >= self.min_object)
    return depth_ok & object_ok

  def fires(self, state, inputs):
    return self.propose(inputs)

  def speak(self, state: SpeakerState, inputs: SpeakerInput,
            key: jax.Array | None = None) -> tuple[jax.Array, SpeakerState]:
    """Stage 1: (proposed [] bool, state unchanged): the memory is the spoken captions', which
    `verify` keeps."""
    del key
    return self.propose(inputs), state

  def ungrounded(self, inputs: SpeakerInput, draft: Draft) -> jax.Array:
    """[] int32: the draft's landmarks that fail grounding in this view."""
    seen = category_fraction(inputs) >= self.ground_fraction
    bad_objects = jnp.sum(draft.objects & ~seen)
    bad_rooms = jnp.sum(draft.rooms & ~base.room_one_hot(inputs.room))
    return (bad_objects + bad_rooms).astype(jnp.int32)

  def new_landmarks(self, state: SpeakerState, draft: Draft) -> jax.Array:
    """[] int32: the draft's landmarks no spoken caption of the episode has named."""
    return (jnp.sum(draft.objects & ~state.said_categories)
            + jnp.sum(draft.rooms & ~state.said_rooms)).astype(jnp.int32)

  def verify(self, state: SpeakerState, inputs: SpeakerInput,
             draft: Draft) -> tuple[jax.Array, SpeakerState]:
    """Stage 3, one step: (spoke [] bool, next state). Pure, jittable; vmap for a batch."""
    novel = ((self.new_landmarks(state, draft) >= self.min_new)
             & (draft.clip_s >= self.min_clip_s))
    spoke = (jnp.asarray(draft.valid, bool)
             & (self.ungrounded(inputs, draft) <= self.max_ungrounded)
             & (novel | (draft.clip_s >= self.repeat_clip_s)))
    return spoke, SpeakerState(
        steps=state.steps + 1,
        spoken=state.spoken + spoke.astype(jnp.int32),
        last_spoken=jnp.where(spoke, state.steps, state.last_spoken),
        said_categories=state.said_categories | (spoke & draft.objects),
        said_rooms=state.said_rooms | (spoke & draft.rooms))

  @property
  def spec(self) -> str:
    return (f"verified:min_depth={fmt(self.min_depth)},min_object={fmt(self.min_object)},"
            f"ground_fraction={fmt(self.ground_fraction)},max_ungrounded={self.max_ungrounded},"
            f"min_new={self.min_new},min_clip_s={fmt(self.min_clip_s)}"
            + (f",repeat_clip_s={fmt(self.repeat_clip_s)}" if self.repeat_clip_s <= 2.5 else ""))


def verify_over(speaker: Verified, inputs: SpeakerInput, drafts: Draft,
                state: SpeakerState | None = None) -> tuple[jax.Array, SpeakerState]:
  """The check over an episode's steps in order with `lax.scan` (one robot).

  Args:
    speaker: a `Verified` speaker.
    inputs: `SpeakerInput` with a leading [T] axis.
    drafts: `Draft` with a leading [T] axis (valid False where no view was drafted).
    state: the starting memory (default: `speaker.init()`).

  Returns:
    (spoke [T] bool, final state).
  """
  state = speaker.init() if state is None else state

  def step(s, x):
    spoke, s = speaker.verify(s, *x)
    return s, spoke

  state, spoke = jax.lax.scan(step, state, (inputs, drafts))
  return spoke, state
