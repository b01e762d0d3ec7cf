"""The verified-novelty speaker on hand-made observations and drafted captions: it speaks where
the draft is grounded, names a new landmark and fits its view by CLIP-S, and nowhere else."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore import speaker as S
from jaxplore.scenes import catalog

CHAIR, BED, SOFA, LAMP = (catalog.CATEGORY_ID[n] for n in ("chair", "bed", "couch", "lamp"))
BEDROOM, KITCHEN = catalog.ROOM_ID["bedroom"], catalog.ROOM_ID["kitchen"]
STRICT = "verified:min_depth=0,min_object=0,ground_fraction=0.015,max_ungrounded=0,min_new=1," \
         "min_clip_s=1.6,repeat_clip_s=3"


def view(fractions=(), room=-1, depth=2.0):
  """A SpeakerInput: instances 1.. with (category, image fraction); id 0 is 'no object'."""
  cats, frac = np.zeros(8, np.int32), np.zeros(8, np.float32)
  for k, (c, f) in enumerate(fractions):
    cats[k + 1], frac[k + 1] = c, f
  return S.SpeakerInput(depth=jnp.full((2, 2), depth, jnp.float32),
                        visible_fraction=jnp.asarray(frac), instance_category=jnp.asarray(cats),
                        room=jnp.int32(room), activation=jnp.float32(0.0))


def stack(xs):
  return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *xs)


def run(speaker, views, landmarks, clip_s):
  """(proposed [T], spoke [T], final state) of the two stages over hand-made steps."""
  inputs = stack(views)
  proposed, _ = S.speak_over(speaker, inputs, jax.random.key(0))
  drafts = S.drafts_from(landmarks, clip_s)
  drafts = drafts.replace(valid=drafts.valid & np.asarray(proposed))
  spoke, state = jax.jit(lambda x, d: S.verify_over(speaker, x, d))(
      inputs, jax.tree.map(jnp.asarray, drafts))
  return [bool(p) for p in proposed], [bool(s) for s in spoke], state


def test_speaks_only_grounded_new_and_fitting_drafts():
  steps = [  # (view, draft landmarks, CLIP-S, fires?, why)
      (view([(CHAIR, 0.2)], BEDROOM), ["bedroom", "chair"], 2.0, True, "grounded, all new"),
      (view([(CHAIR, 0.3)], BEDROOM), ["bedroom", "chair"], 2.2, False, "nothing new"),
      (view([(CHAIR, 0.3)], BEDROOM), ["bedroom", "chair", "bed"], 2.0, False,
       "bed not in view: a hallucination"),
      (view([(BED, 0.01)], BEDROOM), ["bedroom", "bed"], 2.0, False, "bed under 1.5 %"),
      (view([(BED, 0.01), (BED, 0.01)], BEDROOM), ["bedroom", "bed"], 1.5, False,
       "two beds cover 2 %: grounded, but CLIP-S 1.5 < 1.6"),
      (view([(BED, 0.01), (BED, 0.01)], BEDROOM), ["bedroom", "bed"], 1.6, True,
       "grounded (summed over instances), new bed, CLIP-S at the threshold"),
      (view([(SOFA, 0.2)], BEDROOM), ["kitchen", "couch"], 2.0, False,
       "a kitchen named in a bedroom"),
      (view([(SOFA, 0.2)], -1), ["kitchen", "couch"], 2.0, False, "room unknown: unverified"),
      (view([(SOFA, 0.2)], KITCHEN), None, 2.5, False, "no draft"),
      (view([(SOFA, 0.2), (CHAIR, 0.2)], KITCHEN), ["kitchen", "chair"], 2.0, True,
       "a new room, grounded"),
      (view([(SOFA, 0.2)], KITCHEN), [], 2.4, False, "a caption without landmarks"),
  ]
  sp = S.parse_speaker(STRICT)
  _, spoke, state = run(sp, [s[0] for s in steps], [s[1] for s in steps],
                        [s[2] for s in steps])
  for (*_, want, why), got in zip(steps, spoke):
    assert got == want, why
  assert int(state.spoken) == 3 and int(state.steps) == len(steps)
  assert int(state.last_spoken) == 9
  said = set(np.flatnonzero(np.asarray(state.said_categories)).tolist())
  assert said == {CHAIR, BED}
  assert set(np.flatnonzero(np.asarray(state.said_rooms)).tolist()) == {BEDROOM, KITCHEN}
  # One ungrounded landmark allowed: the hallucinated bed (index 2) and the misplaced kitchen
  # (index 6) are spoken; the bed and the kitchen are then said, so the grounded bed (5) and
  # the real kitchen (9) name nothing new.
  loose = S.parse_speaker(STRICT.replace("max_ungrounded=0", "max_ungrounded=1"))
  _, spoke, _ = run(loose, [s[0] for s in steps], [s[1] for s in steps], [s[2] for s in steps])
  assert spoke == [True, False, True, False, False, False, True, False, False, False, False]


def test_repeats_speak_only_grounded_and_at_repeat_clip_s():
  # repeat_clip_s: a grounded draft that names nothing new speaks when its CLIP-S reaches
  # it; a new landmark still needs min_clip_s; a hallucination never speaks.
  steps = [  # (view, draft landmarks, CLIP-S, fires?, why)
      (view([(CHAIR, 0.2)], BEDROOM), ["bedroom", "chair"], 1.7, True, "new, >= min_clip_s"),
      (view([(CHAIR, 0.3)], BEDROOM), ["bedroom", "chair"], 1.9, False, "repeat under 2.0"),
      (view([(CHAIR, 0.3)], BEDROOM), ["bedroom", "chair"], 2.0, True, "repeat at 2.0"),
      (view([(CHAIR, 0.3)], BEDROOM), ["bedroom", "bed"], 2.3, False, "bed hallucinated"),
      (view([(BED, 0.3)], BEDROOM), ["bedroom", "bed"], 1.5, False, "new bed, CLIP-S < 1.6"),
      (view([(BED, 0.3)], BEDROOM), ["bed"], 2.1, True, "new bed, repeat-level CLIP-S"),
  ]
  sp = S.parse_speaker(STRICT.replace("repeat_clip_s=3", "repeat_clip_s=2.0"))
  assert sp.repeat_clip_s == 2.0 and "repeat_clip_s=2" in sp.spec
  _, spoke, state = run(sp, [s[0] for s in steps], [s[1] for s in steps],
                        [s[2] for s in steps])
  for (*_, want, why), got in zip(steps, spoke):
    assert got == want, why
  assert int(state.spoken) == 3
  # Off (> 2.5, the default): the spec does not name it and the repeats stay silent.
  off = S.parse_speaker(STRICT)
  assert "repeat_clip_s" not in off.spec
  assert run(off, [s[0] for s in steps], [s[1] for s in steps], [s[2] for s in steps])[1] \
      == [True, False, False, False, False, True]


def test_proposal_gates():
  sp = S.parse_speaker("verified:min_depth=1.0,min_object=0.1,min_clip_s=0,repeat_clip_s=3")
  views = [view([(CHAIR, 0.2)], depth=0.9), view([(CHAIR, 0.2)], depth=1.0),
           view([(CHAIR, 0.09), (BED, 0.09)]), view([(catalog.CATEGORY_ID["door frame"], 0.5)]),
           view([(BED, 0.1)])]
  landmarks = [["chair"], ["chair"], ["chair"], [], ["bed"]]
  proposed, spoke, _ = run(sp, views, landmarks, [2.0] * 5)
  assert proposed == [False, True, False, False, True]
  assert spoke == [False, True, False, False, True]
  # Gates off: every view is proposed.
  every = S.parse_speaker("verified:min_depth=0,min_object=0")
  assert run(every, views, landmarks, [2.0] * 5)[0] == [True] * 5


def test_random_drafts_never_hallucinate_and_never_repeat_a_landmark_set():
  rng = np.random.default_rng(0)
  names = ["chair", "bed", "couch", "lamp", "tv", "bedroom", "kitchen"]
  cats = [catalog.CATEGORY_ID[n] for n in names[:5]]
  views, landmarks, scores = [], [], []
  for _ in range(120):
    seen = [(c, float(rng.choice([0.005, 0.02, 0.2]))) for c in cats if rng.random() < 0.4]
    views.append(view(seen, room=int(rng.choice([-1, BEDROOM, KITCHEN]))))
    landmarks.append(list(rng.choice(names, size=int(rng.integers(0, 4)), replace=False)))
    scores.append(float(rng.uniform(1.0, 2.4)))
  sp = S.parse_speaker(STRICT)
  _, spoke, state = run(sp, views, landmarks, scores)
  assert 3 <= sum(spoke) < 30
  said: set[str] = set()
  for v, names_k, score, s in zip(views, landmarks, scores, spoke):
    frac = np.asarray(S.category_fraction(v))
    grounded = all(frac[catalog.CATEGORY_ID[n]] >= 0.015 if n in catalog.CATEGORY_ID
                   else catalog.ROOM_ID[n] == int(v.room) for n in names_k)
    new = set(names_k) - said
    assert s == (grounded and bool(new) and score >= 1.6)     # the rule, by hand
    if s:
      said |= set(names_k)
  assert said == ({catalog.CATEGORY_NAMES[c] for c in np.flatnonzero(state.said_categories)}
                  | {catalog.ROOM_TYPES[r] for r in np.flatnonzero(state.said_rooms)})


def test_batched_episodes_equal_single_ones_and_compile_once():
  sp = S.parse_speaker(STRICT)
  a = [view([(CHAIR, 0.2)], BEDROOM), view([(BED, 0.2)], BEDROOM)]
  b = [view([(SOFA, 0.2)], KITCHEN), view([(SOFA, 0.2)], KITCHEN)]
  da = S.drafts_from([["bedroom", "chair"], ["bed"]], [1.7, 2.0])
  db = S.drafts_from([["couch"], ["kitchen", "couch"]], [1.9, 1.0])
  fn = jax.jit(jax.vmap(lambda x, d: S.verify_over(sp, x, d)[0]))
  both = fn(stack([stack(a), stack(b)]), stack([da, db]))
  assert np.asarray(both).tolist() == [[True, True], [True, False]]
  fn(stack([stack(b), stack(a)]), stack([db, da]))
  assert fn._cache_size() == 1


def test_spec_presets_and_round_trip():
  for family, preset in S.PRESETS.items():
    sp = S.parse_speaker("verified", family)
    assert {k: getattr(sp, k) for k in preset} == preset
    assert S.parse_speaker(sp.spec, family) == sp
    assert sp.needs_draft and not sp.needs_activation
  assert S.parse_speaker("verified:1.9", "large").min_clip_s == 1.9
  assert S.parse_speaker("verified:max_ungrounded=2", "small").max_ungrounded == 2
  assert not getattr(S.parse_speaker("depth:1.0"), "needs_draft", False)


@pytest.mark.parametrize("spec, match", [
    ("verified:3.0", r"min_clip_s must be in \[0, 2.5\]"),
    ("verified:max_ungrounded=-1", ">= 0 landmarks"),
    ("verified:max_ungrounded=0.5", "expected an integer"),
    ("verified:ground_fraction=0", r"in \(0, 1\]"),
    ("verified:min_object=2", r"in \[0, 1\]"), ("verified:min_new=0", ">= 1"),
    ("verified:loud=1", "no setting 'loud'"), ("verified:repeat_clip_s=-1", ">= 0"),
])
def test_bad_specs_fail_clearly(spec, match):
  with pytest.raises(ValueError, match=match):
    S.parse_speaker(spec)


def test_mentions_and_drafts():
  objects, rooms = S.mentions(["living room", "couch", "coffee table", "couch"])
  assert set(np.flatnonzero(objects)) == {catalog.CATEGORY_ID["couch"],
                                          catalog.CATEGORY_ID["coffee table"]}
  assert list(np.flatnonzero(rooms)) == [catalog.ROOM_ID["living room"]]
  d = S.drafts_from([["bed"], None], [1.5, 2.0])
  assert d.valid.tolist() == [True, False] and d.clip_s.tolist() == [1.5, 0.0]
  with pytest.raises(ValueError, match="'view' is neither"):
    S.mentions(["view"])
  with pytest.raises(ValueError, match="one CLIP-S per step"):
    S.drafts_from([["bed"]], [1.0, 2.0])
  for combo in itertools.combinations(catalog.ROOM_TYPES[:3], 2):
    assert S.mentions(combo)[1].sum() == 2
