"""Episode description metrics: Loq, Cov, Div, CLIP-S and ED-S (Bigazzi et al., ICRA 2023,
Sec. IV-C, Tables 3-4).

Inputs are plain python / numpy values, so the evaluation job calls this after decoding:
one `Caption` per spoken caption (its step, text, landmark nouns from `eval.nouns`, the
categories of the relevant objects in its view, its CLIP-S) and one `Episode` (its steps,
the times the speaker fired, the environment's objects and rooms, the share of its area seen).

Definitions, with every choice the paper leaves open:
  - Loq = activations / steps, a fraction in [0, 1] (the tables print it x 100).
  - Cov (soft coverage): per caption, |M ∩ R| / |R| with M the set of object categories the
    caption names and R the set of categories of the view's relevant objects (>= 10 % of
    the image): the paper's "intersection score", read as the share of the relevant
    categories the caption mentions (the score's stated purpose is "to mention all the
    relevant objects"). Categories, not instances: a caption says "two chairs" once.
    Captions whose view has no relevant object have nothing to cover and are left out of the
    mean; an episode with no such caption has Cov 0.
  - Div: IoU of the landmark noun sets (objects and rooms) of consecutive captions in speaking
    order, averaged over the pairs (higher = more repetitive, as in the paper's tables). A
    pair of captions that both name no landmark has IoU 0 (nothing repeated); fewer than two
    captions give Div 0.
  - CLIP-S: Hessel et al. 2021, w · max(cos(E_img, E_txt), 0), w = 2.5, per caption
    (`clip_scores` from embeddings, via `eval.caption_metrics.clip_s_from_embeddings`);
    the episode's CLIP-S is the mean over its captions, 0 when it has none.
  - ED-S = mean CLIP-S × IoU(N, O) × %AS:
      N = the distinct landmark nouns of all the episode's captions. The paper calls N a
        "list", but its own numbers rule repeats out: Table 3's Always row (1000 captions per
        1000-step episode) has ED-S 0.120 with CLIP-S 0.692, so IoU(N, O) >= 0.120 / 0.692
        = 0.17 (as %AS <= 1); with repeats kept |N| >= 1000 and IoU <= |O| / |N|, which would
        take >= 173 landmarks in a Gibson-tiny apartment. `distinct_nouns=False` keeps the
        repeats (every repeated mention then only grows the union). Only nouns mapped to an
        object category or room type count (the caption's `nouns`): a noun outside the
        landmark vocabulary ("view", "photo") could never match and would score the template
        wording rather than the description;
      O = the environment's landmarks, "objects and rooms" (Sec. IV-C): the distinct object
        categories of its instances and the distinct room types of its rooms (an apartment
        with six chairs and two bedrooms has one 'chair' and one 'bedroom' landmark, because
        captions name categories, and a distinct N can match one 'chair' only);
        `distinct_landmarks=False` keeps O as given instead;
      IoU(N, O) = S / (|N| + |O| - S), S = the total similarity of the best one-to-one
        assignment of N to O (Jonker-Volgenant, `scipy.optimize.linear_sum_assignment`,
        maximised). Similarity: 1 for the same landmark name, else 0, since names are
        already mapped through the synonym table (with distinct N and O the assignment then
        equals the set intersection); `similarity` takes any [|N|, |O|] matrix in [0, 1]
        (e.g. word-embedding cosines, for captions whose nouns are not mapped). Empty N or
        O give 0.
      %AS = the share of the environment's area seen, a fraction in [0, 1] (the paper's
        ED-S values, 0.015-0.26 with CLIP-S near 0.6, need a fraction, not a percentage).
    An episode with no caption has ED-S 0.
The dataset score of every metric is the mean over episodes (`dataset_metrics`).
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from jaxplore.eval import caption_metrics

CLIP_S_WEIGHT = caption_metrics.CLIP_S_WEIGHT  # w = 2.5
METRIC_KEYS = ("Loq", "Cov", "Div", "CLIP-S", "IoU", "%AS", "ED-S")


@dataclasses.dataclass(frozen=True)
class Caption:
  """One spoken caption.

  Attributes:
    step: episode step index at which the speaker fired (>= 0).
    text: the caption.
    nouns: its landmark nouns in order, repeats kept: catalog object categories and room
      types (`eval.nouns.CaptionNouns.landmarks`).
    relevant: categories of the relevant objects (>= 10 % of the image) in the captioned view.
    clip_s: the caption's CLIP-S with its view, in [0, w].
  """
  step: int
  text: str
  nouns: Sequence[str]
  relevant: Sequence[str]
  clip_s: float


@dataclasses.dataclass(frozen=True)
class Episode:
  """One episode's facts.

  Attributes:
    steps: episode length in steps (>= 1).
    captions: the spoken captions, in speaking order.
    objects: object categories of the environment's instances (repeats allowed).
    rooms: room types of the environment's rooms (repeats allowed).
    area_seen: share of the environment's area seen by the agent, in [0, 1].
    activations: times the speaker fired; None = len(captions).
  """
  steps: int
  captions: Sequence[Caption]
  objects: Sequence[str]
  rooms: Sequence[str]
  area_seen: float
  activations: int | None = None


def clip_scores(image_emb, text_emb, w: float = CLIP_S_WEIGHT) -> np.ndarray:
  """Per-caption CLIP-S from paired embeddings: float64 [B] in [0, w].

  Args:
    image_emb: float [B, D] image embeddings of the captioned views (any scale).
    text_emb: float [B, D] text embeddings of their captions.
  """
  a, b = np.asarray(image_emb), np.asarray(text_emb)
  if a.ndim != 2 or a.shape != b.shape:
    raise ValueError(f"image_emb / text_emb: expected two [B, D] arrays of one shape, got "
                     f"{a.shape} and {b.shape}")
  return caption_metrics.clip_s_from_embeddings(a, b, w)


def clip_scores_with(embed: Callable, images, texts: Sequence[str],
                     w: float = CLIP_S_WEIGHT) -> np.ndarray:
  """Per-caption CLIP-S with a CLIP callable: embed(images, texts) -> (image_emb [B, D],
  text_emb [B, D]) (e.g. our CLIP with its tokenizer); returns float64 [B]."""
  if len(images) != len(texts):
    raise ValueError(f"images / texts: expected as many images as captions, got "
                     f"{len(images)} and {len(texts)}")
  if len(texts) == 0:
    return np.zeros(0, np.float64)
  img, txt = embed(images, list(texts))
  return clip_scores(img, txt, w)


def assignment_iou(n: Sequence[str], o: Sequence[str],
                   similarity: np.ndarray | None = None) -> float:
  """IoU of two landmark lists through their best one-to-one assignment.

  Args:
    n: nouns (repeats count).
    o: landmarks (repeats count).
    similarity: float [|n|, |o|] in [0, 1]; default 1 where the names are equal, else 0.

  Returns:
    S / (|n| + |o| - S) with S the maximal total similarity of a matching (each item used at
    most once), by `scipy.optimize.linear_sum_assignment`; 0.0 when both lists are empty.
  """
  n, o = list(n), list(o)
  if similarity is None:
    sim = np.array([[1.0 if a == b else 0.0 for b in o] for a in n], np.float64)
    sim = sim.reshape(len(n), len(o))
  else:
    sim = np.asarray(similarity, np.float64)
    if sim.shape != (len(n), len(o)):
      raise ValueError(f"similarity: expected shape {(len(n), len(o))} (|n|, |o|), got "
                       f"{sim.shape}")
    if not np.all(np.isfinite(sim)) or sim.min(initial=0.0) < 0 or sim.max(initial=0.0) > 1:
      raise ValueError("similarity: expected finite values in [0, 1]")
  if not n and not o:
    return 0.0
  if not n or not o:
    return 0.0
  rows, cols = linear_sum_assignment(sim, maximize=True)
  s = float(sim[rows, cols].sum())
  return s / (len(n) + len(o) - s)


def brute_force_iou(n: Sequence[str], o: Sequence[str],
                    similarity: np.ndarray | None = None) -> float:
  """`assignment_iou` by trying every matching (reference for tests; tiny lists only)."""
  n, o = list(n), list(o)
  if not n or not o:
    return 0.0
  sim = (np.array([[1.0 if a == b else 0.0 for b in o] for a in n]) if similarity is None
         else np.asarray(similarity, np.float64))
  if len(n) > len(o):
    sim = sim.T
  small, big = sim.shape
  best = max(sum(sim[i, p[i]] for i in range(small))
             for p in itertools.permutations(range(big), small))
  return best / (len(n) + len(o) - best)


def _iou_sets(a: set, b: set) -> float:
  union = a | b
  return len(a & b) / len(union) if union else 0.0


def coverage(captions: Sequence[Caption]) -> tuple[float, int]:
  """Cov and the number of captions it averages (module docstring): (value, count)."""
  scores = []
  for c in captions:
    rel = set(c.relevant)
    if rel:
      scores.append(len(set(c.nouns) & rel) / len(rel))
  return (float(np.mean(scores)) if scores else 0.0), len(scores)


def diversity(captions: Sequence[Caption]) -> tuple[float, int]:
  """Div and the number of consecutive pairs it averages: (value, count)."""
  sets = [set(c.nouns) for c in captions]
  pairs = [_iou_sets(a, b) for a, b in zip(sets, sets[1:])]
  return (float(np.mean(pairs)) if pairs else 0.0), len(pairs)


def landmarks(objects: Iterable[str], rooms: Iterable[str], distinct: bool = True) -> list[str]:
  """O: the environment's objects and rooms, distinct names by default (sorted)."""
  o = list(objects) + list(rooms)
  return sorted(set(o)) if distinct else o


def _check(episode: Episode) -> None:
  if not isinstance(episode.steps, (int, np.integer)) or episode.steps < 1:
    raise ValueError(f"episode.steps: expected an integer >= 1, got {episode.steps!r}")
  a = episode.area_seen
  if not (isinstance(a, (int, float, np.floating)) and math.isfinite(a) and 0 <= a <= 1):
    raise ValueError(f"episode.area_seen: expected a fraction in [0, 1], got {a!r}")
  if episode.activations is not None and not 0 <= episode.activations <= episode.steps:
    raise ValueError(f"episode.activations: expected 0..steps={episode.steps}, got "
                     f"{episode.activations!r}")
  for k, c in enumerate(episode.captions):
    if not math.isfinite(c.clip_s) or c.clip_s < 0:
      raise ValueError(f"episode.captions[{k}].clip_s: expected a finite score >= 0, got "
                       f"{c.clip_s!r}")
    if isinstance(c.nouns, str) or isinstance(c.relevant, str):
      raise ValueError(f"episode.captions[{k}]: nouns and relevant must be lists of names, "
                       "not a string")


def episode_metrics(episode: Episode, distinct_nouns: bool = True,
                    distinct_landmarks: bool = True,
                    similarity: Callable[[Sequence[str], Sequence[str]], np.ndarray] | None = None
                    ) -> dict:
  """Loq, Cov, Div, CLIP-S, IoU(N, O), %AS and ED-S of one episode (module docstring).

  Args:
    episode: the episode.
    distinct_nouns: N as distinct names (default) or with every repeated mention.
    distinct_landmarks: O as distinct names (default) or as given.
    similarity: optional (N, O) -> float [|N|, |O|] in [0, 1] for the assignment.

  Returns:
    {"Loq", "Cov", "Div", "CLIP-S", "IoU", "%AS", "ED-S": float (fractions; CLIP-S in
    [0, 2.5]), "captions": int, "cov_captions": int, "div_pairs": int, "N": int, "O": int}.
    Every value is finite, also for an episode with no caption.
  """
  _check(episode)
  caps = list(episode.captions)
  activations = len(caps) if episode.activations is None else int(episode.activations)
  n = [x for c in caps for x in c.nouns]
  if distinct_nouns:
    n = sorted(set(n))
  o = landmarks(episode.objects, episode.rooms, distinct_landmarks)
  sim = similarity(n, o) if similarity is not None and n and o else None
  iou = assignment_iou(n, o, sim)
  cov, cov_n = coverage(caps)
  div, div_n = diversity(caps)
  clip = float(np.mean([c.clip_s for c in caps])) if caps else 0.0
  area = float(episode.area_seen)
  return {"Loq": activations / episode.steps, "Cov": cov, "Div": div, "CLIP-S": clip,
          "IoU": iou, "%AS": area, "ED-S": clip * iou * area, "captions": len(caps),
          "cov_captions": cov_n, "div_pairs": div_n, "N": len(n), "O": len(o)}


def dataset_metrics(per_episode: Sequence[Mapping]) -> dict:
  """The dataset row: the mean over episodes of each of `METRIC_KEYS`, plus "episodes"."""
  if not per_episode:
    raise ValueError("per_episode: expected the metrics of at least one episode, got none")
  out = {k: float(np.mean([m[k] for m in per_episode])) for k in METRIC_KEYS}
  out["episodes"] = len(per_episode)
  return out
