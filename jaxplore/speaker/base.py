"""What a speaker policy sees and remembers: `SpeakerInput`, `SpeakerState`, shared reductions.

A speaker decides, once per step and on device, whether the current view is captioned
(Bigazzi et al., ICRA 2023, Sec. III-C). Every speaker has the same two pytrees, so the rollout
carries one state shape whatever speaker runs, and the caller vmaps over robots:

    speaker = parse_speaker("depth:1.5")
    state = speaker.init()
    spoke, state = speaker.speak(state, speaker_input(env_state), key)   # one robot
    spoke, states = jax.vmap(speaker.speak)(states, inputs, keys)         # a batch

The activation speaker reads `SpeakerInput.activation`, the scalar that
`jaxplore.speaker.activation.activation_value` computes from the frame with our CLIP; the
caller computes it only when `speaker.needs_activation` (it costs a CLIP forward per step).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore.scenes import catalog, types

NUM_CATEGORIES = catalog.NUM_CATEGORIES
NUM_ROOM_TYPES = len(catalog.ROOM_TYPES)
RELEVANT_FRACTION = 0.10  # the paper's relevant object: >= 10 % of the image area (Sec. IV-C)


@struct.dataclass
class SpeakerInput:
  """One robot's per-step observation for the speaker (add a leading axis under vmap/scan).

  Attributes:
    depth: [H, W] float32 z-depth, metres; 0 = no return (nearer than the camera's min_depth
      or farther than its max_depth).
    visible_fraction: [NI] float32 fraction of the image's pixels covered by each instance id
      (id 0 = no object, always 0), as `sim.env.State.visible_fraction`.
    instance_category: [NI] int32 catalog category id of each instance id (0 for unused ids).
    room: [] int32 `catalog.ROOM_TYPES` index of the room the robot stands in, -1 unknown
      (in a doorway or a wall cell).
    activation: [] float32 CLIP activation of the frame (`activation.activation_value`);
      0 when the speaker does not need it.
  """
  depth: jax.Array
  visible_fraction: jax.Array
  instance_category: jax.Array
  room: jax.Array
  activation: jax.Array


@struct.dataclass
class SpeakerState:
  """One robot's speaker memory for the episode (add a leading axis under vmap).

  Attributes:
    steps: [] int32 steps seen since `init`.
    spoken: [] int32 times the speaker fired (the episode's Loq numerator).
    last_spoken: [] int32 step index of the last caption, -1 before the first.
    said_categories: [NUM_CATEGORIES] bool object categories the episode's captions are
      taken to have mentioned (set when the speaker fires, from `Speaker.said` of the view).
    said_rooms: [NUM_ROOM_TYPES] bool room types taken as mentioned (the robot's room when
      the speaker fired).
  """
  steps: jax.Array
  spoken: jax.Array
  last_spoken: jax.Array
  said_categories: jax.Array
  said_rooms: jax.Array


def init_state() -> SpeakerState:
  """A fresh episode's speaker state (nothing said yet)."""
  return SpeakerState(steps=jnp.int32(0), spoken=jnp.int32(0), last_spoken=jnp.int32(-1),
                      said_categories=jnp.zeros(NUM_CATEGORIES, bool),
                      said_rooms=jnp.zeros(NUM_ROOM_TYPES, bool))


def record(state: SpeakerState, spoke: jax.Array, inputs: SpeakerInput,
           said: jax.Array) -> SpeakerState:
  """Advances the state by one step; where `spoke`, marks the view's landmarks as said.

  Args:
    said: [NUM_CATEGORIES] bool, the object categories a caption of this view is taken to
      name (the speaker's guess; the true nouns are only known after decoding, off the
      device). The robot's room is marked too: the captioner names the room it stands in.
  """
  spoke = jnp.asarray(spoke, bool)
  cats = said
  rooms = room_one_hot(inputs.room)
  return SpeakerState(
      steps=state.steps + 1,
      spoken=state.spoken + spoke.astype(jnp.int32),
      last_spoken=jnp.where(spoke, state.steps, state.last_spoken),
      said_categories=state.said_categories | (spoke & cats),
      said_rooms=state.said_rooms | (spoke & rooms))


def mean_depth(depth: jax.Array) -> jax.Array:
  """[] float32 mean depth over the pixels with a return, metres.

  No-return pixels (depth 0) are left out of the mean: their true distance is unknown (they
  are either closer than min_depth or beyond max_depth), and counting them as 0 m would make a
  view down a long corridor look like a wall. A frame with no return at all has mean 0 m.
  """
  valid = depth > 0
  n = jnp.sum(valid)
  return jnp.where(n > 0, jnp.sum(jnp.where(valid, depth, 0.0)) / jnp.maximum(n, 1), 0.0)


def relevant_instances(inputs: SpeakerInput, fraction: float = RELEVANT_FRACTION) -> jax.Array:
  """[NI] bool object instances covering >= `fraction` of the image (structural ids and the
  unused id 0 never count)."""
  is_object = inputs.instance_category >= types.FIRST_OBJECT_CATEGORY
  return (inputs.visible_fraction >= fraction) & is_object


def relevant_categories(inputs: SpeakerInput, fraction: float = RELEVANT_FRACTION) -> jax.Array:
  """[NUM_CATEGORIES] bool: categories with at least one relevant instance in view."""
  rel = relevant_instances(inputs, fraction)
  cat = jnp.clip(inputs.instance_category, 0, NUM_CATEGORIES - 1)
  return jnp.zeros(NUM_CATEGORIES, bool).at[cat].max(rel)


def category_area(inputs: SpeakerInput, fraction: float) -> jax.Array:
  """[NUM_CATEGORIES] float32 image fraction of each object category, summed over its
  instances that cover >= `fraction` each (structural categories are 0)."""
  keep = relevant_instances(inputs, fraction)
  cat = jnp.clip(inputs.instance_category, 0, NUM_CATEGORIES - 1)
  return jnp.zeros(NUM_CATEGORIES, jnp.float32).at[cat].add(
      jnp.where(keep, inputs.visible_fraction, 0.0))


def nameable_categories(inputs: SpeakerInput, fraction: float, max_mentions: int) -> jax.Array:
  """[NUM_CATEGORIES] bool: the <= max_mentions most visible categories whose instances
  cover >= `fraction` each: the object groups a describer-style caption names
  (`caption.describe.describe` mentions the `max_objects` most visible groups)."""
  area = category_area(inputs, fraction)
  _, top = jax.lax.top_k(area, max_mentions)
  picked = jnp.zeros(NUM_CATEGORIES, bool).at[top].set(True)
  return picked & (area > 0)


def room_one_hot(room: jax.Array) -> jax.Array:
  """[NUM_ROOM_TYPES] bool one-hot of a room type index; all False for -1 (unknown)."""
  return jnp.arange(NUM_ROOM_TYPES) == room


def speaker_input(env_state, activation: jax.Array | None = None) -> SpeakerInput:
  """The `SpeakerInput` of one robot's `sim.env.State` (jittable; vmap for a batch).

  Args:
    env_state: a `jaxplore.sim.env.State` (reads obs['depth'], visible_fraction, pose and the
      scene's instance_category / room_index / room_type).
    activation: [] float32 from `activation.activation_value`, or None (0).
  """
  scene = env_state.scene
  g = scene.room_index.shape[-1]
  pose = env_state.pose
  i = jnp.clip(jnp.floor(pose[1] / types.CELL_SIZE).astype(jnp.int32), 0, g - 1)
  j = jnp.clip(jnp.floor(pose[0] / types.CELL_SIZE).astype(jnp.int32), 0, g - 1)
  r = jnp.asarray(scene.room_index)[i, j].astype(jnp.int32)
  room = jnp.where(r >= 0, jnp.asarray(scene.room_type)[jnp.maximum(r, 0)], -1)
  return SpeakerInput(
      depth=env_state.obs["depth"], visible_fraction=env_state.visible_fraction,
      instance_category=jnp.asarray(scene.instance_category, jnp.int32),
      room=room.astype(jnp.int32),
      activation=jnp.float32(0.0) if activation is None else jnp.asarray(activation,
                                                                         jnp.float32))
