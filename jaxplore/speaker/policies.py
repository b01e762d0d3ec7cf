"""The speaker policies: the paper's always / depth / objects / activation, and novelty.

Bigazzi et al., "Embodied Agents for Efficient Exploration and Smart Scene Description",
ICRA 2023, Sec. III-C and IV-B:
  - always: caption every step (the reference row of Tables 3-4);
  - depth: caption when the mean depth of the view is >= D metres;
  - objects: caption when >= O relevant objects (>= 10 % of the image each) are in view;
  - activation: caption when the mean of the CNN visual encoder's last feature map, projected
    to d dims, is >= A (`activation.py` computes it with our CLIP and calibrates A).
Beyond the paper:
  - novelty: caption when the view shows object categories a caption would name (or a room
    type) that the episode's captions have not mentioned yet, optionally gated by depth.
    A repeated mention adds nothing to ED-S's IoU(N, O) but can add a wrong noun to N and a
    weak view to the mean CLIP-S, and raises Div; a speaker that remembers what it said
    should cover the same landmarks with far fewer captions, each at a view that shows
    something new.

Each speaker is a frozen (hashable) dataclass of its thresholds with
`speak(state, inputs, key) -> (spoke [] bool, state)`, pure, for one robot; `jax.vmap` it for
a batch. The key is unused by these deterministic speakers (kept for stochastic ones).
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxplore.caption import views as views_lib
from jaxplore.speaker import base
from jaxplore.speaker.base import SpeakerInput, SpeakerState


def fmt(x: float) -> str:
  """A threshold as spec text: 1.0 -> '1.0', 1.25 -> '1.25' (round trips through float)."""
  return f"{x:.1f}" if float(x * 10).is_integer() else repr(float(x))


class Speaker:
  """Base of every speaker: `fires` decides, `speak` decides and updates the memory."""
  name: ClassVar[str] = ""
  needs_activation: ClassVar[bool] = False
  # Fraction of the image an object must cover to be relevant (the memory's landmarks).
  fraction: float = base.RELEVANT_FRACTION

  def init(self) -> SpeakerState:
    """A fresh episode's state."""
    return base.init_state()

  def fires(self, state: SpeakerState, inputs: SpeakerInput) -> jax.Array:
    raise NotImplementedError

  def said(self, inputs: SpeakerInput) -> jax.Array:
    """[NUM_CATEGORIES] bool categories a caption of this view is taken to name (the
    memory's update when the speaker fires): the relevant objects' categories."""
    return base.relevant_categories(inputs, self.fraction)

  def speak(self, state: SpeakerState, inputs: SpeakerInput,
            key: jax.Array | None = None) -> tuple[jax.Array, SpeakerState]:
    """One step: (spoke [] bool, next state). Pure and jittable; vmap for a batch.

    Args:
      state: this robot's `SpeakerState`.
      inputs: this robot's `SpeakerInput` for the current view.
      key: PRNG key (unused by the deterministic speakers).
    """
    del key
    spoke = jnp.asarray(self.fires(state, inputs), bool)
    return spoke, base.record(state, spoke, inputs, self.said(inputs))

  @property
  def spec(self) -> str:
    """The spec string `registry.parse_speaker` turns back into this speaker."""
    raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class Always(Speaker):
  """Speaks every step."""
  name: ClassVar[str] = "always"

  def fires(self, state, inputs):
    return jnp.bool_(True)

  @property
  def spec(self) -> str:
    return "always"


@dataclasses.dataclass(frozen=True)
class Depth(Speaker):
  """Speaks when the view's mean depth (return pixels only, `base.mean_depth`) >= min_depth m."""
  min_depth: float = 1.5
  name: ClassVar[str] = "depth"

  def fires(self, state, inputs):
    return base.mean_depth(inputs.depth) >= self.min_depth

  @property
  def spec(self) -> str:
    return f"depth:{fmt(self.min_depth)}"


@dataclasses.dataclass(frozen=True)
class Objects(Speaker):
  """Speaks when >= min_objects relevant object instances (each >= `fraction` of the image)
  are in view. Instances are counted, not categories: two chairs are two objects."""
  min_objects: int = 1
  fraction: float = base.RELEVANT_FRACTION
  name: ClassVar[str] = "objects"

  def fires(self, state, inputs):
    n = jnp.sum(base.relevant_instances(inputs, self.fraction))
    return n >= self.min_objects

  @property
  def spec(self) -> str:
    extra = "" if self.fraction == base.RELEVANT_FRACTION else f",fraction={fmt(self.fraction)}"
    return f"objects:{self.min_objects}" if not extra else (
        f"objects:min_objects={self.min_objects}{extra}")


@dataclasses.dataclass(frozen=True)
class Activation(Speaker):
  """Speaks when `SpeakerInput.activation` >= min_activation (on our encoder's scale; see
  `activation.calibrate_activation` for the paper's A values mapped onto it)."""
  min_activation: float = 0.0
  name: ClassVar[str] = "activation"
  needs_activation: ClassVar[bool] = True

  def fires(self, state, inputs):
    return inputs.activation >= self.min_activation

  @property
  def spec(self) -> str:
    return f"activation:{fmt(self.min_activation)}"


# The described-views captions the captioner learns from name an object group when its
# instances cover >= min_fraction of the image, and at most max_objects groups per caption.
_VIEWS = views_lib.ViewsConfig()


@dataclasses.dataclass(frozen=True)
class Novelty(Speaker):
  """Speaks when the view shows landmarks the episode's captions have not mentioned yet.

  A caption of a view is taken to name its room and its `max_mentions` most visible object
  categories whose instances cover >= `fraction` of the image each (what our captioner's
  training captions name: `caption.views.ViewsConfig` min_fraction 0.015, max_objects 3).
  The speaker fires when the mean depth is >= min_depth (0 = no gate) and either
    - at least `min_new` of those nameable categories are not yet in the memory, or
    - `rooms` is on, the robot's room type is known and not yet in the memory, and the view
      shows a nameable object (a new room is described with something in it, not as a wall).
  When it fires, the nameable categories and the room enter the memory (`base.record`), so
  the next caption needs something new again.

  Attributes:
    min_new: new nameable object categories needed (>= 1).
    min_depth: depth gate, metres (0 = off).
    rooms: count an unmentioned room type as new.
    fraction: image fraction an instance must cover to be nameable.
    max_mentions: object categories a caption names at most.
  """
  min_new: int = 1
  min_depth: float = 0.0
  rooms: bool = True
  fraction: float = _VIEWS.min_fraction
  max_mentions: int = _VIEWS.max_objects
  name: ClassVar[str] = "novelty"

  def said(self, inputs):
    return base.nameable_categories(inputs, self.fraction, self.max_mentions)

  def fires(self, state, inputs):
    cats = self.said(inputs)
    new_objects = jnp.sum(cats & ~state.said_categories)
    room_new = jnp.any(base.room_one_hot(inputs.room) & ~state.said_rooms)
    new = (new_objects >= self.min_new) | (self.rooms & room_new & jnp.any(cats))
    return new & (base.mean_depth(inputs.depth) >= self.min_depth)

  @property
  def spec(self) -> str:
    return (f"novelty:min_new={self.min_new},min_depth={fmt(self.min_depth)},"
            f"rooms={int(self.rooms)},fraction={fmt(self.fraction)},"
            f"max_mentions={self.max_mentions}")


def speak_over(speaker: Speaker, inputs: SpeakerInput, key: jax.Array,
               state: SpeakerState | None = None) -> tuple[jax.Array, SpeakerState]:
  """Runs a speaker over an episode's recorded inputs with `lax.scan` (one robot).

  Args:
    speaker: any speaker.
    inputs: `SpeakerInput` with a leading [T] axis (steps in order).
    key: PRNG key, split per step.
    state: the starting state (default: `speaker.init()`).

  Returns:
    (spoke [T] bool, final state).
  """
  state = speaker.init() if state is None else state
  t = jax.tree.leaves(inputs)[0].shape[0]
  keys = jax.random.split(key, t)

  def step(s, x):
    obs, k = x
    spoke, s = speaker.speak(s, obs, k)
    return s, spoke

  state, spoke = jax.lax.scan(step, state, (inputs, keys))
  return spoke, state
