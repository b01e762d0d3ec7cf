"""Grounding metrics (eval/grounding.py) on hand-made views and captions, hand-computed."""
import json

import numpy as np
import pytest

from jaxplore.eval import grounding as g

# Three hand-made views: what captions.json stores per image (objects >= 1.5 % of the image).
IMAGES = [
    {"id": 0, "scene": "small/val/0", "room": "bedroom", "objects": [
        {"category": "bed", "fraction": 0.30}, {"category": "nightstand", "fraction": 0.12},
        {"category": "lamp", "fraction": 0.02}]},
    {"id": 1, "scene": "small/val/0", "room": "kitchen", "objects": [
        {"category": "refrigerator", "fraction": 0.25}, {"category": "oven", "fraction": 0.05}]},
    {"id": 2, "scene": "small/val/1", "room": None, "objects": []},
]
CAPTIONS = [
    # bed (ok), nightstand via its synonym (ok), a sofa (hallucinated); room right.
    "a view of a bedroom with a large bed, a bedside table and a grey sofa",
    # fridge (ok), stove = oven (ok); names the wrong room.
    "there is a white fridge next to a stove in the living room",
    # nothing visible, a chair named (hallucinated), room None: not counted for rooms.
    "a chair in an empty room",
]


@pytest.fixture(scope="module")
def truths():
  return g.view_truths({"images": IMAGES})


def test_truth_of_the_view_entries(truths):
  t = truths[0]
  assert t.visible == {"bed", "nightstand", "lamp"} and t.relevant == {"bed", "nightstand"}
  assert t.room == "bedroom" and t.scene == "small/val/0"
  assert truths[1].relevant == {"refrigerator"} and truths[2].visible == frozenset()
  with pytest.raises(ValueError, match="no 'objects' list"):
    g.truth_of({"id": 7, "room": "bedroom"})


@pytest.mark.parametrize("matcher", ["synonyms", "spacy"])
def test_metrics_by_hand(truths, matcher):
  if matcher == "spacy" and not g.spacy_available():
    pytest.skip("spaCy or en_core_web_sm is not installed")
  m = g.grounding_metrics(CAPTIONS, [truths[i] for i in range(3)], matcher)
  # Mentions: {bed, nightstand, couch}, {refrigerator, oven}, {chair}: 6, 2 hallucinated.
  assert m["precision"] == pytest.approx(4 / 6) and m["CHAIRi"] == pytest.approx(2 / 6)
  assert m["precision"] + m["CHAIRi"] == pytest.approx(1.0)
  # Relevant: {bed, nightstand} + {refrigerator}: all three named.
  assert m["recall"] == pytest.approx(1.0)
  assert m["room_accuracy"] == pytest.approx(1 / 2)         # view 2 has no room
  assert m["CHAIRs"] == pytest.approx(2 / 3)                 # captions 0 and 2
  assert m["mentions_per_caption"] == pytest.approx(2.0) and m["captions"] == 3
  rows = g.scored_rows(CAPTIONS, [truths[i] for i in range(3)], matcher)
  assert rows[0] == {"mentioned": ["bed", "couch", "nightstand"], "hallucinated": ["couch"],
                     "missed": []}
  assert rows[2]["hallucinated"] == ["chair"]


def test_recall_counts_relevant_objects_only_and_rooms_exactly(truths):
  t = [truths[0]]
  # The lamp (2 %) is visible but not relevant: naming only it scores recall 0, precision 1.
  m = g.grounding_metrics(["a lamp in a bedroom"], t, "synonyms")
  assert m["recall"] == 0.0 and m["precision"] == 1.0 and m["CHAIRs"] == 0.0
  # A caption naming two rooms is not room-accurate; one naming none neither.
  assert g.grounding_metrics(["a bed in a bedroom next to the kitchen"], t,
                             "synonyms")["room_accuracy"] == 0.0
  assert g.grounding_metrics(["a large bed"], t, "synonyms")["room_accuracy"] == 0.0
  # Nothing mentioned: precision and CHAIRi are undefined (None), CHAIRs is 0.
  m = g.grounding_metrics(["a view of a bedroom"], t, "synonyms")
  assert m["precision"] is None and m["CHAIRi"] is None and m["CHAIRs"] == 0.0
  with pytest.raises(ValueError, match="2 given for 1 views"):
    g.grounding_metrics(["a", "b"], t)
  with pytest.raises(ValueError, match="matcher='regex'"):
    g.mentions(["a bed"], "regex")


def test_blind_pairing_picks_another_apartment():
  scenes = ["a", "a", "b", "c", "c", "c"]
  pair = g.blind_pairing(scenes, seed=3)
  assert all(scenes[j] != scenes[i] for i, j in enumerate(pair))
  np.testing.assert_array_equal(pair, g.blind_pairing(scenes, seed=3))   # deterministic
  assert list(g.blind_pairing(["a", "a"])) == [1, 0]   # one apartment: any other view
  assert list(g.blind_pairing([None, None, None], 0)) != [0, 1, 2]
  assert list(g.blind_pairing(["a"])) == [0]


def test_split_grounding_blocks(truths):
  refs = [["a view of a bedroom with a bed and a nightstand"],
          ["a view of a kitchen with a refrigerator"], ["a view of an empty room"]]
  block = g.split_grounding(CAPTIONS, refs, [truths[i] for i in range(3)], "synonyms", seed=0)
  assert block["matcher"] == "synonyms"
  assert block["references"]["precision"] == 1.0 and block["references"]["CHAIRs"] == 0.0
  pair = block["blind_pairing"]
  assert pair[2] in (0, 1) and pair[0] == 2 and pair[1] == 2   # only view 2 is elsewhere
  # View 0 gets caption 2 ("a chair"): hallucinated; so do views 1 (chair) and 2.
  assert block["blind"]["CHAIRs"] == pytest.approx(1.0)
  assert g.meets({"precision": 0.95, "recall": 0.7, "CHAIRs": 0.05})
  assert not g.meets(block["captions"])


def test_matchers_agree_on_the_grammar_and_model_like_captions(views_folder):
  if not g.spacy_available():
    pytest.skip("spaCy or en_core_web_sm is not installed")
  with open(f"{views_folder}/captions.json") as f:
    caps = [a["caption"] for a in json.load(f)["annotations"]]
  caps += CAPTIONS + ["two chairs and a dining table in the dining room",
                      "a tv on a cabinet next to a couch in the lounge",
                      "a potted plant and a bookcase in the study",
                      "a washing machine next to the washer in the bathroom",
                      "the bed is to the left of the wardrobe in this bedroom",
                      "a trash can , a microwave oven and a countertop in a kitchen"]
  assert g.mentions(caps, "spacy") == g.mentions(caps, "synonyms")
  truths = g.view_truths(json.load(open(f"{views_folder}/captions.json")))
  with open(f"{views_folder}/captions.json") as f:
    meta = json.load(f)
  refs = {}
  for a in meta["annotations"]:
    refs.setdefault(a["image_id"], []).append(a["caption"])
  ids = sorted(refs)
  # Every reference caption names only what is in view.
  for k in range(5):
    m = g.grounding_metrics([refs[i][k] for i in ids], [truths[i] for i in ids], "synonyms")
    assert m["CHAIRs"] == 0.0 and m["precision"] in (None, 1.0)


def test_evaluate_captioner_names_the_same_metrics():
  from jaxplore.eval import evaluate_captioner as ev
  assert ev.GROUNDING_METRICS == g.METRICS
