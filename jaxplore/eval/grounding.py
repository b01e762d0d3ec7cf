"""Grounding of captions in what a view shows: object precision / recall, room accuracy, CHAIR.

Every described view (`caption.views`, captions.json) stores its ground truth: the visible
object instances (`objects`: category and image fraction, those >= the generator's
min_fraction, 1.5 %) and the room the robot stands in. A caption is scored against it:

  * mentioned objects: the catalog categories the caption names (`mentions`: eval/nouns'
    spaCy matcher, or the describer's own synonym table where spaCy is not installed);
  * object precision: mentioned objects that are visible / all mentioned objects;
  * object recall: *relevant* objects (an instance covering >= 10 % of the image, the paper's
    relevant object, `speaker.RELEVANT_FRACTION`) that are mentioned / all relevant objects;
  * room accuracy: captions naming exactly the view's room / captions of views with a room;
  * CHAIRi = hallucinated mentions / all mentions, CHAIRs = captions with any hallucinated
    mention / all captions (Rohrbach et al., "Object Hallucination in Image Captioning",
    EMNLP 2018, Sec. 2; there a mention is hallucinated when the object is in neither the
    segmentation nor the references of the image, here when it is not visible).

Units: one mention is one category per caption (a caption naming "two chairs and a chair"
mentions chair once), as CHAIR counts its object words; all ratios are corpus-level (summed
over captions, then divided), so precision + CHAIRi = 1 whenever anything is mentioned.

The *blind* baseline scores, for each view, the caption of a random view of another
apartment (`blind_pairing`), so the share of the score that a caption prior earns without
looking is visible; the *references* row scores each view's first reference caption (it
names only visible objects: precision 1, CHAIR 0, by construction of the grammar).

    truths = view_truths(json.load(open("data/views/val/captions.json")))
    rows = grounding_metrics(captions, [truths[i] for i in image_ids])
    # {"precision": 0.93, "recall": 0.71, "room_accuracy": 0.88, "CHAIRi": 0.07, ...}

Host-side Python (numpy).
"""
from __future__ import annotations

import dataclasses
import importlib.util
from typing import Iterable, Literal, Mapping, Sequence

import numpy as np

from jaxplore.caption import describe
from jaxplore.speaker.base import RELEVANT_FRACTION

METRICS = ("precision", "recall", "room_accuracy", "CHAIRi", "CHAIRs")
Matcher = Literal["auto", "spacy", "synonyms"]


@dataclasses.dataclass(frozen=True)
class ViewTruth:
  """What a view shows, from its captions.json entry.

  Attributes:
    visible: catalog categories with an instance in view (fraction >= the generator's
      min_fraction).
    relevant: categories with an instance covering >= RELEVANT_FRACTION of the image.
    room: the robot's room type (`catalog.ROOM_TYPES`), or None.
    scene: the apartment, 'family/split/index' (None when unknown).
  """
  visible: frozenset
  relevant: frozenset
  room: str | None
  scene: str | None = None

  def to_json(self) -> dict:
    return {"visible": sorted(self.visible), "relevant": sorted(self.relevant),
            "room": self.room, "scene": self.scene}


def truth_of(image: Mapping, fraction: float = RELEVANT_FRACTION) -> ViewTruth:
  """The `ViewTruth` of one captions.json image entry (with `objects`, `room`, `scene`).

  Raises:
    ValueError: the entry has no `objects` list (not a described-views folder).
  """
  objs = image.get("objects")
  if not isinstance(objs, list):
    raise ValueError(f"image {image.get('id')!r} has no 'objects' list: grounding needs a "
                     "described-views folder (`jaxplore data views`)")
  visible = frozenset(str(o["category"]) for o in objs)
  relevant = frozenset(str(o["category"]) for o in objs if float(o["fraction"]) >= fraction)
  return ViewTruth(visible, relevant, image.get("room"), image.get("scene"))


def view_truths(meta: Mapping) -> dict[int, ViewTruth]:
  """{image id: ViewTruth} of a loaded captions.json (`{"images": [...], ...}`)."""
  return {int(im["id"]): truth_of(im) for im in meta["images"]}


# ---------------------------------------------------------------------------------- mentions
def spacy_available() -> bool:
  """Whether eval/nouns' spaCy pipeline can load (spaCy and its English model installed)."""
  from jaxplore.eval import nouns
  return (importlib.util.find_spec("spacy") is not None
          and importlib.util.find_spec(nouns.SPACY_MODEL) is not None)


def resolve_matcher(matcher: Matcher) -> Literal["spacy", "synonyms"]:
  """'auto' -> 'spacy' where spaCy and its model are installed, else 'synonyms'."""
  if matcher not in ("auto", "spacy", "synonyms"):
    raise ValueError(f"matcher={matcher!r}: choose 'auto', 'spacy' or 'synonyms'")
  if matcher == "auto":
    return "spacy" if spacy_available() else "synonyms"
  return matcher


def mentions(captions: Sequence[str], matcher: Matcher = "auto"
             ) -> list[tuple[frozenset, frozenset]]:
  """(object categories, room types) each caption names.

  Args:
    captions: N strings.
    matcher: 'spacy' (eval/nouns: spaCy lemmas + the synonym table), 'synonyms' (the
      describer's table by whole-word regex, `describe.mentioned`; no dependency), or 'auto'.
      Both resolve the same synonyms and plurals; they agree on every reference caption the
      grammar writes (tests/caption/test_grounding.py).

  Returns:
    N pairs of frozensets of catalog names.
  """
  for k, c in enumerate(captions):
    if not isinstance(c, str):
      raise ValueError(f"captions[{k}]: expected a string, got {type(c).__name__}")
  if resolve_matcher(matcher) == "spacy":
    from jaxplore.eval import nouns
    return [(frozenset(n.objects), frozenset(n.rooms)) for n in nouns.nouns_batch(captions)]
  out = []
  for c in captions:
    objs, rooms = describe.mentioned(c)
    out.append((frozenset(objs), frozenset(rooms)))
  return out


# ----------------------------------------------------------------------------------- scores
@dataclasses.dataclass(frozen=True)
class CaptionCounts:
  """One caption against its view.

  mentioned: object categories named; hallucinated: those not visible; relevant: the view's
  relevant categories; found: relevant ones named; room_ok: names exactly the view's room
  (None when the view has no room).
  """
  mentioned: frozenset
  hallucinated: frozenset
  relevant: frozenset
  found: frozenset
  room_ok: bool | None


def caption_counts(objects: frozenset, rooms: frozenset, truth: ViewTruth) -> CaptionCounts:
  """Scores one caption's mentions (`mentions`) against its view's truth."""
  room_ok = None if truth.room is None else set(rooms) == {truth.room}
  return CaptionCounts(frozenset(objects), frozenset(objects - truth.visible), truth.relevant,
                       frozenset(truth.relevant & objects), room_ok)


def aggregate(counts: Sequence[CaptionCounts]) -> dict:
  """Corpus-level metrics of scored captions (module docstring).

  Returns:
    {"precision", "recall", "room_accuracy", "CHAIRi", "CHAIRs": float or None (None when its
     denominator is 0: no mention, no relevant object, no room), "mentions_per_caption",
     "captions": N}.
  """
  n = len(counts)
  mentioned = sum(len(c.mentioned) for c in counts)
  halluc = sum(len(c.hallucinated) for c in counts)
  relevant = sum(len(c.relevant) for c in counts)
  found = sum(len(c.found) for c in counts)
  rooms = [c.room_ok for c in counts if c.room_ok is not None]
  ratio = lambda a, b: float(a / b) if b else None  # noqa: E731
  return {"precision": ratio(mentioned - halluc, mentioned), "recall": ratio(found, relevant),
          "room_accuracy": ratio(sum(rooms), len(rooms)), "CHAIRi": ratio(halluc, mentioned),
          "CHAIRs": ratio(sum(bool(c.hallucinated) for c in counts), n),
          "mentions_per_caption": ratio(mentioned, n), "captions": n}


def grounding_metrics(captions: Sequence[str], truths: Sequence[ViewTruth],
                      matcher: Matcher = "auto") -> dict:
  """Precision, recall, room accuracy, CHAIRi/s of captions[i] against truths[i] (`aggregate`).

  Raises:
    ValueError: captions and truths differ in length.
  """
  if len(captions) != len(truths):
    raise ValueError(f"captions: {len(captions)} given for {len(truths)} views")
  return aggregate([caption_counts(o, r, t) for (o, r), t in
                    zip(mentions(list(captions), matcher), truths)])


def blind_pairing(scenes: Sequence[str | None], seed: int = 0) -> np.ndarray:
  """For each view i, a random view j of another apartment: int64 [N] indices.

  Views with an unknown apartment (None) or a set with one apartment fall back to any other
  view (j != i); a one-view set pairs with itself. Deterministic in (scenes, seed).
  """
  n = len(scenes)
  rng = np.random.default_rng(seed)
  out = np.arange(n)
  idx = np.arange(n)
  names = np.array([s if s is not None else f"\0{i}" for i, s in enumerate(scenes)],
                   dtype=object)
  for i in range(n):
    pool = idx[names != names[i]]
    if len(pool) == 0:
      pool = idx[idx != i]
    if len(pool):
      out[i] = pool[rng.integers(len(pool))]
  return out


def split_grounding(captions: Sequence[str], references: Sequence[Sequence[str]],
                    truths: Sequence[ViewTruth], matcher: Matcher = "auto",
                    seed: int = 0) -> dict:
  """The grounding block of an evaluation: the captions, the blind baseline, the references.

  Args:
    captions: N model captions; references: N lists of reference captions (the first is
      scored as the references row); truths: N views.
    seed: of `blind_pairing`.

  Returns:
    {"matcher": resolved name, "captions": metrics, "blind": metrics of captions[pair[i]]
     against truths[i], "references": metrics of references[i][0], "blind_pairing": [N]}.
  """
  m = resolve_matcher(matcher)
  pair = blind_pairing([t.scene for t in truths], seed)
  return {"matcher": m, "captions": grounding_metrics(captions, truths, m),
          "blind": grounding_metrics([captions[j] for j in pair], truths, m),
          "references": grounding_metrics([r[0] for r in references], truths, m),
          "blind_pairing": pair.tolist()}


def meets(metrics: Mapping, precision: float = 0.90, recall: float = 0.60,
          chair_s: float = 0.10) -> bool:
  """Whether metrics reach the issue's targets (precision, recall, CHAIRs)."""
  p, r, c = (metrics.get(k) for k in ("precision", "recall", "CHAIRs"))
  return p is not None and r is not None and c is not None and (
      p >= precision and r >= recall and c <= chair_s)


def scored_rows(captions: Iterable[str], truths: Sequence[ViewTruth], matcher: Matcher = "auto"
                ) -> list[dict]:
  """Per-caption detail for an evaluation's rows: {"mentioned", "hallucinated", "missed"}
  (sorted category lists; missed = relevant objects not named)."""
  out = []
  for (o, r), t in zip(mentions(list(captions), matcher), truths):
    c = caption_counts(o, r, t)
    out.append({"mentioned": sorted(c.mentioned), "hallucinated": sorted(c.hallucinated),
                "missed": sorted(c.relevant - c.found)})
  return out
