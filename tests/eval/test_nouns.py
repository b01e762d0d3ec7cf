"""The spaCy noun mapper on every caption template the describer can produce."""
import numpy as np
import pytest

from jaxplore.caption import describe
from jaxplore.eval import nouns as N
from jaxplore.scenes import catalog


@pytest.fixture(scope="module")
def corpus():
  """Captions over random view facts, with the templates each caption set was offered.

  `describe._choice` is wrapped to record every template (the lambdas of the single / pair /
  triple / relation families) it is offered and the ones it picks, so the test can require
  that every template was produced at least once.
  """
  offered, picked = set(), set()
  choice = describe._choice

  def recording(rng, options):
    out = choice(rng, options)
    if options and all(callable(o) for o in options):
      offered.update(o.__code__ for o in options)
      picked.add(out.__code__)
    return out

  mp = pytest.MonkeyPatch()
  mp.setattr(describe, "_choice", recording)
  rng = np.random.default_rng(0)
  names = describe.OBJECT_NAMES
  rooms = list(catalog.ROOM_TYPES) + [None]
  captions, facts = [], []
  try:
    for k in range(700):
      n = int(rng.integers(0, 5))
      cats = rng.choice(len(names), size=n, replace=False)
      if k < len(names):                # every category leads a view at least once
        cats = np.concatenate([[k], cats[cats != k]])[:max(n, 1)]
      objs = tuple(describe.ObjectFact(
          names[c], int(rng.choice([1, 1, 2, 3, 7])),
          rng.choice(list(describe.COLOURS) + [None]), rng.choice(["small", "large", None]),
          0.1) for c in cats)
      rel = {(i, j): describe.RELATIONS[int(rng.integers(len(describe.RELATIONS)))]
             for i in range(len(objs)) for j in range(len(objs)) if i != j and rng.random() < .5}
      f = describe.ViewFacts(rooms[k % len(rooms)], objs, rel)
      caps = describe.describe(f, rng)
      captions += caps
      facts += [(f, i) for i in range(len(caps))]
  finally:
    mp.undo()
  return captions, facts, offered, picked


def test_every_template_is_produced(corpus):
  captions, _, offered, picked = corpus
  assert len(offered) == 14                      # 4 single, 4 pair, 2 triple, 4 relation
  assert offered == picked
  empty = ("with nothing but plain walls", "nothing but bare walls in this",
           "in an apartment", "the robot looks at the empty walls of",
           "a view of an empty")            # the 4 free empty-room templates and caption 0's
  for phrase in empty:
    assert any(phrase in c for c in captions), phrase


def test_every_caption_names_come_back(corpus):
  captions, facts, _, _ = corpus
  results = N.nouns_batch(captions)
  seen_objects, seen_rooms = set(), set()
  for caption, (f, index), r in zip(captions, facts, results):
    objects, rooms = describe.mentioned(caption)   # the describer's own (regex) reading
    assert set(r.objects) == objects and set(r.rooms) == rooms, caption
    assert sorted(r.landmarks) == sorted(r.objects + r.rooms)
    if index == 0:
      # Caption 0 names the room and lists its objects by their catalog names.
      if f.room is not None:
        assert f.room in r.rooms, caption
      assert set(r.objects) <= {o.category for o in f.objects}
    seen_objects |= set(r.objects)
    seen_rooms |= set(r.rooms)
  assert seen_objects == set(describe.OBJECT_NAMES)
  assert seen_rooms == set(catalog.ROOM_TYPES)
  # Every name and synonym occurred, objects also in the plural ("two sofas").
  text = f" {' '.join(captions)} "
  for name in describe.OBJECT_NAMES:
    for phrase in (name,) + describe.SYNONYMS.get(name, ()):
      for form in (phrase, describe.plural(phrase)):
        assert f" {form} " in text or f" {form}," in text, form
  for room in catalog.ROOM_TYPES:
    for phrase in (room,) + describe.ROOM_SYNONYMS.get(room, ()):
      assert f" {phrase} " in text, phrase


def test_multiword_synonyms_plurals_and_repeats():
  r = N.nouns("a view of a living room with two sofas, a coffee table and another table")
  assert r.objects == ("couch", "coffee table", "dining table")
  assert r.rooms == ("living room",)
  assert r.landmarks == ("living room", "couch", "coffee table", "dining table")
  assert r.other == ("view",)
  r = N.nouns("two chests of drawers and a bedside table next to the bed in the hallway")
  assert r.objects == ("dresser", "nightstand", "bed") and r.rooms == ("corridor",)
  r = N.nouns("a garbage can, a coat rack and a grey oven by the bookshelves")
  assert r.objects == ("trash can", "coat rack", "oven", "bookshelf")
  r = N.nouns("a bed and a bed in a bedroom")
  assert r.objects == ("bed", "bed") and r.rooms == ("bedroom",)
  assert N.nouns("A Bathroom With A TUB").landmarks == ("bathroom", "bathtub")
  assert N.nouns("").landmarks == ()


def test_model_is_loaded_once_and_bad_input_fails():
  assert N.load_nlp() is N.load_nlp()
  with pytest.raises(ValueError, match="caption: expected a string"):
    N.nouns(3)
  with pytest.raises(ValueError, match=r"captions\[1\]: expected a string"):
    N.nouns_batch(["a bed", None])


def test_synonym_table_is_unambiguous():
  table = N.synonym_table()
  assert table["sofa"] == ("object", "couch") and table["hallways"] == ("room", "corridor")
  assert table["living room"] == ("room", "living room")
  assert all(kind in ("object", "room") for kind, _ in table.values())
