"""The caption grammar: COCO-like reference captions written from a view's ground truth.

A view is summarised as `ViewFacts` (the room the robot stands in, the visible object groups
with colour and size words, pairwise spatial relations); `describe` turns it into N varied
captions of 8-20 lower-case words. Every noun a caption uses is a visible object's catalog
name or one of its `SYNONYMS`, and caption 0 always lists the mentioned objects by their
catalog names, so noun matching against the catalog (eval/nouns, `mentioned`) works on every
caption set. Host-side numpy; randomness only from the caller's `np.random.Generator`.

    facts = ViewFacts(room="bedroom", objects=[ObjectFact("bed", 1, "white", "large", ...)])
    describe(facts, np.random.default_rng(0))
    # ['a view of a bedroom with a large white bed and a nightstand', 'there is a ...', ...]
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np

from jaxplore.scenes import catalog

MIN_WORDS, MAX_WORDS = 8, 20  # COCO reference captions are mostly 8-20 words

COLOURS: tuple[str, ...] = ("white", "black", "grey", "brown", "beige", "red", "orange",
                            "yellow", "green", "blue", "purple", "pink")

# Prototype albedos (sRGB in [0, 1]) per colour word; a colour is named by its nearest
# prototype in CIE Lab. Several prototypes per word cover the catalog's palettes (light and
# dark woods are both "brown", dusty fabric blues are still "blue").
_PROTOTYPES: dict[str, tuple[tuple[float, float, float], ...]] = {
    "white": ((0.96, 0.96, 0.96), (0.9, 0.9, 0.87), (0.85, 0.88, 0.92)),
    "black": ((0.04, 0.04, 0.04), (0.18, 0.18, 0.2)),
    "grey": ((0.5, 0.5, 0.5), (0.68, 0.69, 0.71), (0.33, 0.33, 0.35)),
    "brown": ((0.55, 0.38, 0.24), (0.35, 0.24, 0.16), (0.7, 0.53, 0.36), (0.5, 0.42, 0.35)),
    "beige": ((0.86, 0.76, 0.6), (0.9, 0.85, 0.74), (0.8, 0.75, 0.65)),
    "red": ((0.8, 0.12, 0.12), (0.68, 0.3, 0.25), (0.55, 0.15, 0.15)),
    "orange": ((0.95, 0.55, 0.15), (0.85, 0.45, 0.2)),
    "yellow": ((0.95, 0.85, 0.2), (0.9, 0.8, 0.45)),
    "green": ((0.25, 0.5, 0.2), (0.2, 0.4, 0.15), (0.45, 0.56, 0.48), (0.55, 0.7, 0.3)),
    "blue": ((0.2, 0.3, 0.7), (0.45, 0.5, 0.62), (0.28, 0.33, 0.46), (0.4, 0.6, 0.8)),
    "purple": ((0.5, 0.25, 0.6), (0.6, 0.45, 0.7)),
    "pink": ((0.95, 0.6, 0.7), (0.85, 0.5, 0.6)),
}

# Other nouns a caption may use for a catalog category. None of them is another category's
# name, and multi-word ones are matched before single words (`mentioned`), so "bedside table"
# is a nightstand and "microwave oven" a microwave, never a dining table or an oven.
SYNONYMS: dict[str, tuple[str, ...]] = {
    "couch": ("sofa",),
    "tv": ("television",),
    "potted plant": ("houseplant", "plant"),
    "dining table": ("table",),
    "refrigerator": ("fridge",),
    "nightstand": ("bedside table", "night table"),
    "bookshelf": ("bookcase",),
    "wardrobe": ("closet",),
    "dresser": ("chest of drawers",),
    "lamp": ("floor lamp",),
    "trash can": ("bin", "garbage can"),
    "cabinet": ("cupboard",),
    "counter": ("countertop",),
    "sink": ("washbasin",),
    "oven": ("stove",),
    "bathtub": ("tub", "bath"),
    "washing machine": ("washer",),
    "coat rack": ("coat stand",),
}
ROOM_SYNONYMS: dict[str, tuple[str, ...]] = {
    "living room": ("lounge",),
    "office": ("study",),
    "corridor": ("hallway", "hall"),
}
OBJECT_NAMES: tuple[str, ...] = tuple(o.name for o in catalog.OBJECTS)
assert set(SYNONYMS) <= set(OBJECT_NAMES)
assert set(ROOM_SYNONYMS) <= set(catalog.ROOM_TYPES)

RELATIONS: tuple[str, ...] = ("left of", "right of", "in front of", "behind", "next to", "on")
_RELATION_WORDS = {
    "left of": ("to the left of", "left of"),
    "right of": ("to the right of", "right of"),
    "in front of": ("in front of",),
    "behind": ("behind",),
    "next to": ("next to", "beside"),
    "on": ("on", "on top of"),
}
_NUMBERS = {2: "two", 3: "three", 4: "four", 5: "five"}
_SIZE_WORDS = {"small": ("small", "little"), "large": ("large", "big")}


@dataclasses.dataclass(frozen=True)
class ObjectFact:
  """One visible object category in a view (its instances above the area threshold).

  Attributes:
    category: catalog name (`catalog.CATEGORY_NAMES`).
    count: visible instances of the category (>= 1).
    colour: a `COLOURS` word for the largest instance, or None when unnamed.
    size: 'small', 'large' or None (typical) for the largest instance.
    fraction: image fraction covered by the category's visible instances, in [0, 1].
  """
  category: str
  count: int
  colour: str | None
  size: str | None
  fraction: float


@dataclasses.dataclass(frozen=True)
class ViewFacts:
  """What a view shows.

  Attributes:
    room: `catalog.ROOM_TYPES` name of the room the robot stands in, or None (unknown).
    objects: object groups, most visible first.
    relations: {(i, j): relation} for object indices i != j: objects[i] is `relation`
      (a `RELATIONS` key) objects[j], e.g. (0, 1): 'next to'.
  """
  room: str | None
  objects: tuple[ObjectFact, ...] = ()
  relations: dict[tuple[int, int], str] = dataclasses.field(default_factory=dict)


def _srgb_to_lab(rgb: np.ndarray) -> np.ndarray:
  """[..., 3] sRGB in [0, 1] -> [..., 3] CIE Lab (D65)."""
  rgb = np.asarray(rgb, np.float64)
  lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
  m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
  xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
  f = np.where(xyz > 216 / 24389, np.cbrt(xyz), (24389 / 27 * xyz + 16) / 116)
  return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]),
                   200 * (f[..., 1] - f[..., 2])], -1)


_PROTO_NAMES = [name for name, ps in _PROTOTYPES.items() for _ in ps]
_PROTO_LAB = _srgb_to_lab(np.array([p for ps in _PROTOTYPES.values() for p in ps]))
assert set(_PROTO_NAMES) == set(COLOURS)


def colour_names(rgb: np.ndarray) -> list[str]:
  """Names albedos: [N, 3] sRGB in [0, 1] -> N `COLOURS` words (nearest prototype in Lab)."""
  lab = _srgb_to_lab(np.asarray(rgb, np.float64).reshape(-1, 3))
  d = np.linalg.norm(lab[:, None] - _PROTO_LAB[None], axis=-1)
  return [_PROTO_NAMES[k] for k in np.argmin(d, axis=1)]


def plural(noun: str) -> str:
  """English plural of a (possibly multi-word) noun: 'chair' -> 'chairs', 'bookshelf' ->
  'bookshelves', 'chest of drawers' -> 'chests of drawers'."""
  if " of " in noun:
    head, tail = noun.split(" of ", 1)
    return f"{plural(head)} of {tail}"
  if noun.endswith("shelf"):
    return noun[:-1] + "ves"
  if noun.endswith(("ch", "sh", "s", "x")):
    return noun + "es"
  return noun + "s"


def _article(word: str) -> str:
  return "an" if word[0] in "aeiou" else "a"


def _choice(rng: np.random.Generator, options):
  return options[int(rng.integers(len(options)))]


def _noun(category: str, canonical: bool, rng: np.random.Generator) -> str:
  if canonical:
    return category
  return _choice(rng, (category,) + SYNONYMS.get(category, ()))


def _room(room: str | None, canonical: bool, rng: np.random.Generator) -> str:
  if room is None:
    return "room"
  if canonical:
    return room
  return _choice(rng, (room,) + ROOM_SYNONYMS.get(room, ()))


def _phrase(obj: ObjectFact, canonical: bool, detail: int, rng: np.random.Generator,
            definite: bool = False, single: bool = False) -> str:
  """A noun phrase: 'a large white bed', 'two chairs', 'the sofa'.

  Args:
    detail: 0 no adjectives, 1 colour or size, 2 size and colour.
    definite: 'the' instead of a quantity.
    single: describe one instance even when several are visible (relations are between the
      largest instances).
  """
  noun = _noun(obj.category, canonical, rng)
  count = 1 if single else obj.count
  adjs = []
  if detail >= 1 and count == 1 and obj.size is not None and (detail >= 2 or rng.random() < 0.5):
    adjs.append(obj.size if canonical else _choice(rng, _SIZE_WORDS[obj.size]))
  if detail >= 1 and obj.colour is not None and (detail >= 2 or not adjs):
    adjs.append(obj.colour)
  words = adjs + [noun if count == 1 else plural(noun)]
  if definite:
    return " ".join(["the"] + words)
  if count == 1:
    return " ".join([_article(words[0])] + words)
  return " ".join([_NUMBERS.get(count, "several")] + words)


def _listing(phrases: list[str]) -> str:
  if len(phrases) == 1:
    return phrases[0]
  return ", ".join(phrases[:-1]) + " and " + phrases[-1]


def _canonical_caption(facts: ViewFacts, k: int, detail: int, rng) -> str:
  """Caption 0: every mentioned object and the room by their catalog names."""
  room = _room(facts.room, True, rng)
  if k == 0:
    return f"a view of an empty {room} with plain walls and a floor"
  objs = [_phrase(o, True, detail, rng) for o in facts.objects[:k]]
  return f"a view of {_article(room)} {room} with {_listing(objs)}"


def _free_caption(facts: ViewFacts, k: int, detail: int, rng) -> str:
  """One varied template, with synonyms, over (some of) the first k (<= 3) object groups."""
  room = _room(facts.room, False, rng)
  a_room = f"{_article(room)} {room}"
  if k == 0:
    return _choice(rng, (
        f"an empty {room} with nothing but plain walls",
        f"there is nothing but bare walls in this {room}",
        f"a view of an empty {room} in an apartment",
        f"the robot looks at the empty walls of {a_room}",
    ))
  objs = facts.objects
  p = lambda i, **kw: _phrase(objs[i], False, detail, rng, **kw)  # noqa: E731
  is_ = "is" if objs[0].count == 1 else "are"
  single = [
      lambda: f"{a_room} with {p(0)} in it",
      lambda: f"there {is_} {p(0)} in the {room}",
      lambda: f"inside {a_room} there {is_} {p(0)}",
      lambda: f"an indoor scene of {a_room} with {p(0)}",
  ]
  pair = [
      lambda: f"there {is_} {p(0)} and {p(1)} in the {room}",
      lambda: f"{p(0)} and {p(1)} in {a_room}",
      lambda: f"{a_room} containing {p(0)} and {p(1)}",
      lambda: f"this {room} has {p(0)} and {p(1)}",
  ]
  triple = [lambda: f"{a_room} with {_listing([p(0), p(1), p(2)])}",
            lambda: f"there {is_} {_listing([p(0), p(1), p(2)])} in this {room}"]
  relations = []
  rel = [(i, j, r) for (i, j), r in sorted(facts.relations.items()) if i < k and j < k]
  if rel:
    i, j, r = rel[int(rng.integers(len(rel)))]
    words = lambda: _choice(rng, _RELATION_WORDS[r])  # noqa: E731
    relations = [
        lambda: f"{a_room} with {p(i, single=True)} {words()} {p(j, single=True)}",
        lambda: f"there is {p(i, single=True)} {words()} {p(j, single=True)} in the {room}",
        lambda: (f"the {_noun(objs[i].category, False, rng)} is {words()} the "
                 f"{_noun(objs[j].category, False, rng)} in this {room}"),
        lambda: f"a photo of {p(i, single=True)} {words()} {p(j, single=True)}",
    ]
  # Relations and pairs are what COCO-style references say most about a scene with
  # several objects; single-object templates stay common for one-object views.
  families = [(single, 1.0), (pair if k >= 2 else [], 1.0), (triple if k >= 3 else [], 0.5),
              (relations, 2.0)]
  families = [(f, w) for f, w in families if f]
  weights = np.array([w for _, w in families])
  family = families[int(rng.choice(len(families), p=weights / weights.sum()))][0]
  return _choice(rng, family)()


def _fit(caption: str) -> str | None:
  """Lengthens a short caption with room-neutral words; None when it cannot fit 8-20 words."""
  words = caption.split()
  if len(words) < MIN_WORDS and words[0] in ("a", "an"):
    words = ["a", "photo", "of"] + words
  if len(words) < MIN_WORDS:
    words = words + ["in", "the", "apartment"]
  if not MIN_WORDS <= len(words) <= MAX_WORDS:
    return None
  return " ".join(words)


def describe(facts: ViewFacts, rng: np.random.Generator, num: int = 5,
             max_objects: int = 3) -> list[str]:
  """Writes `num` distinct reference captions for a view (distinct when the grammar allows).

  Args:
    facts: the view's ground truth.
    rng: the view's generator (the only source of randomness).
    num: captions to write.
    max_objects: at most this many object groups (the most visible) are mentioned.

  Returns:
    `num` lower-case strings of MIN_WORDS..MAX_WORDS words, no trailing spaces. Caption 0
    names every object group any caption mentions, and the room, by catalog names.
  """
  k = min(max_objects, len(facts.objects))
  out: list[str] = []
  for detail in (2, 1, 0):  # fewer adjectives until the full listing fits 20 words
    for kk in range(k, -1, -1):
      cap = _fit(_canonical_caption(facts, kk, detail, rng))
      if cap is not None:
        break
    if cap is not None and kk == k:
      break
  out.append(cap)
  k = kk  # the other captions mention no object that caption 0 leaves out
  tries = 0
  while len(out) < num:
    tries += 1
    detail = int(rng.integers(3))
    cap = _fit(_free_caption(facts, k, detail, rng))
    if cap is None or (cap in out and tries < 50):
      continue
    out.append(cap)
  return out


_NOUN_TO_CATEGORY: dict[str, str] = {}
for _name in OBJECT_NAMES:
  for _n in (_name,) + SYNONYMS.get(_name, ()):
    _NOUN_TO_CATEGORY[_n] = _name
    _NOUN_TO_CATEGORY[plural(_n)] = _name
_NOUN_TO_ROOM: dict[str, str] = {}
for _name in catalog.ROOM_TYPES:
  for _n in (_name,) + ROOM_SYNONYMS.get(_name, ()):
    _NOUN_TO_ROOM[_n] = _name
# Longest phrases first, whole words only, so 'bedside table' never also counts as 'table'.
_NOUN_RE = re.compile(r"\b(" + "|".join(
    re.escape(n) for n in sorted({**_NOUN_TO_CATEGORY, **_NOUN_TO_ROOM}, key=len,
                                 reverse=True)) + r")\b")


def object_mentions(caption: str) -> list[tuple[int, str]]:
  """The catalog objects a caption names, in order: (character offset, category name) per
  mention (synonyms resolved; a category named twice appears twice)."""
  return [(m.start(), _NOUN_TO_CATEGORY[m.group(1)])
          for m in _NOUN_RE.finditer(caption.lower()) if m.group(1) in _NOUN_TO_CATEGORY]


def mentioned(caption: str) -> tuple[set[str], set[str]]:
  """The catalog object categories and room types a caption names (synonyms resolved).

  Returns:
    (object category names, room type names).
  """
  objects, rooms = set(), set()
  for m in _NOUN_RE.finditer(caption.lower()):
    word = m.group(1)
    if word in _NOUN_TO_CATEGORY:
      objects.add(_NOUN_TO_CATEGORY[word])
    else:
      rooms.add(_NOUN_TO_ROOM[word])
  return objects, rooms
