"""Grounded decoding: a caption names only objects that the CLIP's object head sees.

The CLIP's ground-truth head (`CLIP.object_logits`, trained on the views' visible-object
lists) gives, per view, p(category visible) for each catalog category; a category is
*supported* at `threshold` when p >= threshold (`supported_sets`). `infer.caption_split(
grounded=threshold)` keeps captions to the supported categories in two steps:

1. Constrained decoding (`banned_bigrams`): while decoding, the captioner may not emit the
   first word piece of an unsupported category's noun (its names, synonyms and plurals,
   from `describe`) in the context of the token before it: "table" is banned after
   "coffee" when coffee tables are unsupported, and after anything but "coffee" /
   "bedside" / "night" when neither dining tables nor those are. A bigram rule because the
   catalog's names share words ("dining table" / "dining room", "floor lamp" / "on the
   floor"): banning a single word everywhere would forbid supported phrases too. The
   first words of an unsupported multi-word name ("trash" of "trash can") are banned too.
2. Rescoring (`candidates`, `infer.score_captions`): constrained alone writes nonsense
   where the noun it wanted is banned ("a view of a kitchen with a black washing of a
   ..."), in ~45 % of the captions at the shipped threshold. So the candidates that name
   only supported objects (the constrained beams, the plain beams, and the plain beams cut
   before their first unsupported object, `truncate_before`), less the `degenerate` ones,
   are scored by the captioner itself (mean log-probability per token) and the best kept.

`choose` (the first supported of K beams) is the cheaper lever without a constraint; it
buys little, since a captioner's beams name the same objects (benchmarks/README.md,
"Grounded decoding").

Threshold 0 supports everything: plain beam search. Decoding constrained by detected tags
is Anderson et al., "Guided Open Vocabulary Image Captioning with Constrained Beam Search"
(EMNLP 2017), here in its negative form (forbid what the detector does not see). A higher
threshold trades object recall for precision; the shipped value is chosen on val
(`choose_threshold`, scripts/grounded_sweep.py) and kept in weights/captioner/MANIFEST.json
("grounded").

Mentions are read with `describe.mentioned` (the describer's synonym table, the grammar's
own nouns): decoding must not depend on spaCy, which the evaluation's matcher may use.
Host-side numpy and Python; the probabilities come from one jitted CLIP call.
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import jax
import numpy as np
from flax import nnx

from jaxplore.caption import describe
from jaxplore.scenes import catalog


def make_object_probabilities(clip_graphdef) -> Callable:
  """probs(states, grid float [B, G, F]) -> float32 [B, C] sigmoid of the CLIP's object
  head over the catalog categories (`catalog.OBJECTS` order); jitted.

  Raises (when called) ValueError for a CLIP without an object head.
  """
  @jax.jit
  def probs(states, grid):
    logits, _ = nnx.merge(clip_graphdef, *states).object_logits(grid)
    return jax.nn.sigmoid(logits)

  return probs


def supported_sets(probs: np.ndarray, threshold: float) -> list[frozenset]:
  """The categories each view's head supports: probs float [N, C] -> N sets of names."""
  probs = np.asarray(probs)
  names = describe.OBJECT_NAMES
  if probs.ndim != 2 or probs.shape[1] != len(names):
    raise ValueError(f"object probabilities: expected [N, {len(names)}] (one column per "
                     f"catalog category), got {probs.shape}")
  return [frozenset(names[c] for c in np.flatnonzero(p >= threshold)) for p in probs]


# First words of object phrases that the describer also writes elsewhere: room names
# ("dining room") and its empty-room template ("... plain walls and a floor"). Never banned.
_SHARED_FIRST_WORDS = frozenset(
    {w for room in catalog.ROOM_TYPES for w in room.split()}
    | {w for syns in describe.ROOM_SYNONYMS.values() for s in syns for w in s.split()}
    | {"floor"})


def _category_tokens(tokenizer) -> tuple[dict[str, list[tuple[int | None, int]]],
                                         dict[str, set[int]]]:
  """Per category: the (previous token or None, first piece of the last word) of each of
  its noun phrases ("coffee tables" -> (coffee, table), "tables" -> (None, table)), and the
  first pieces of its multi-word phrases' first words ("coffee", "trash"), those not in
  `_SHARED_FIRST_WORDS`.

  The last word's first piece, not the phrase's last token: a plural is often its
  singular's piece + "##s", and the pair (table, ##s) would be shared by every kind of
  table. None: a one-word phrase, banned after any token. Phrases with an unknown word
  piece are left out (the captioner cannot write them).
  """
  unk = tokenizer.unk_token_id
  ids = lambda text: tokenizer(text, add_special_tokens=False)["input_ids"]
  pairs, firsts = {}, {}
  for name in describe.OBJECT_NAMES:
    p, f = set(), set()
    for noun in (name,) + describe.SYNONYMS.get(name, ()):
      for form in (noun, describe.plural(noun)):
        *head, last = form.split()
        last_ids, head_ids = ids(last), ids(" ".join(head)) if head else []
        if last_ids and unk not in last_ids + head_ids:
          p.add((head_ids[-1] if head_ids else None, last_ids[0]))
          if head and head[0] not in _SHARED_FIRST_WORDS:
            f.add(ids(head[0])[0])
    pairs[name] = sorted(p, key=lambda q: (q[0] is not None, q[0] or 0, q[1]))
    firsts[name] = f
  return pairs, firsts


def banned_bigrams(tokenizer, supported: Sequence[frozenset], vocab_size: int) -> np.ndarray:
  """The decoding constraint of each view (module docstring, step 1).

  Dense: V² bools a view, 177 kB at the shipped captioner's V = 421 (a chunk of 25 views,
  4.4 MB), but 16 MB a view at V = 4000; a larger vocabulary wants the sparse form (a
  banned-after-anything vector plus the few phrase bigrams), not built yet.

  Args:
    tokenizer: the captioner's; supported: per view, the categories it may name.
    vocab_size: the captioner's V (len(tokenizer)).

  Returns:
    bool [N, V, V]: banned[n, i, j] = token j may not follow token i in view n's caption.
    Rules in order, later ones winning: after any token, an unsupported category's one-word
    phrases, and the first words of its multi-word phrases that no supported category's
    phrase starts with ("trash" of "trash can": a decoder that may write "trash" but not
    "can" after it writes nonsense); a supported category's phrase bigrams allowed; an
    unsupported category's phrase bigrams banned.
  """
  if len(tokenizer) != vocab_size:
    raise ValueError(f"the tokenizer has {len(tokenizer)} tokens but the captioner "
                     f"{vocab_size}: use the tokenizer saved with the captioner")
  pairs, firsts = _category_tokens(tokenizer)
  out = np.zeros((len(supported), vocab_size, vocab_size), bool)
  for n, ok in enumerate(supported):
    unknown = set(ok) - set(pairs)
    if unknown:
      raise ValueError(f"supported categories {sorted(unknown)} are not catalog objects")
    off = [c for c in describe.OBJECT_NAMES if c not in ok]
    kept_first = set().union(*(firsts[c] for c in ok)) if ok else set()
    for c in off:
      for prev, last in pairs[c]:
        if prev is None:
          out[n, :, last] = True
      for first in firsts[c] - kept_first:
        out[n, :, first] = True
    for c in ok:
      for prev, last in pairs[c]:
        if prev is not None:
          out[n, prev, last] = False
    for c in off:
      for prev, last in pairs[c]:
        if prev is not None:
          out[n, prev, last] = True
  return out


def choose(beams: Sequence[Sequence[str]], supported: Sequence[frozenset]) -> list[int]:
  """Index of the chosen beam of each view: the first (best-scored) whose named objects are
  all supported, else the one naming the fewest unsupported.

  Args:
    beams: per view, its K decoded beams, best score first.
    supported: per view, the categories it may name (`supported_sets`).
  """
  if len(beams) != len(supported):
    raise ValueError(f"{len(beams)} views of beams but {len(supported)} supported sets")
  out = []
  for texts, ok in zip(beams, supported):
    unsupported = [len(describe.mentioned(t)[0] - ok) for t in texts]
    out.append(int(np.argmin(unsupported)))   # argmin: the first (best-scored) of ties
  return out


# Words that cannot end a caption cut before an object phrase (connectives, determiners,
# the describer's spatial phrases): `truncate_before`.
_DANGLING = frozenset({"a", "an", "the", "two", "three", "four", "some", "with", "and", "of",
                       "to", "right", "left", "next", "near", "in", "front", "beside",
                       "behind", "on", "is", "are", "there", "by", "at", "its", "it"})
_DETERMINERS = frozenset({"a", "an", "the", "two", "three", "four", "some"})
_CONNECTIVES = frozenset({"with", "and", "of", "to", "near", "beside", "behind", "on", "by"})


def truncate_before(caption: str, supported: frozenset) -> str | None:
  """`caption` cut before the noun phrase of its first unsupported object, with the
  connectives that would dangle ("with", "and", "next to", ...) removed: "a view of a
  kitchen with a sink and a white oven" -> "a view of a kitchen with a sink" when ovens are
  unsupported. The caption itself when it names only supported objects; None when fewer
  than 3 words would be left (the object was the subject: "there is a black oven ...").
  """
  first = next((i for i, c in describe.object_mentions(caption) if c not in supported), None)
  if first is None:
    return caption
  words = caption[:first].split()
  while words and not (words[-1].lower() in _DETERMINERS | _CONNECTIVES
                       or words[-1].endswith(",")):            # the phrase's adjectives
    words.pop()
  while words and (words[-1].lower().rstrip(",") in _DANGLING or words[-1].endswith(",")):
    last = words.pop().rstrip(",")
    if last and last.lower() not in _DANGLING:
      words.append(last)
      break
  return " ".join(words) if len(words) >= 3 else None


def degenerate(caption: str) -> bool:
  """What a constrained decoder writes when the noun it wanted is banned: a repeated word
  4-gram ("a brown bedroom with a brown bedroom with"), or one category named in two
  phrases ("a grey couch and a beige couch", the banned noun's stand-in). The describer
  writes neither: its object phrases differ in their noun, and it counts instances of one
  category in one phrase ("two brown bookshelves"). Also a last noun phrase without its
  noun ("... with a brown", where the banned noun would have been)."""
  w = caption.lower().replace(",", " ,").split()
  grams = [tuple(w[i:i + 4]) for i in range(len(w) - 3)]
  named = [c for _, c in describe.object_mentions(caption)]
  # ... or a last noun phrase without its noun ("a view of a bathroom with a brown")
  starts = [i for i, x in enumerate(w) if x in _DETERMINERS]
  tail = " ".join(w[starts[-1] + 1:]) if starts else ""
  headless = bool(starts) and not any(describe.mentioned(tail))
  return len(grams) != len(set(grams)) or len(named) != len(set(named)) or headless


def candidates(constrained: Sequence[str], plain: Sequence[str], supported: frozenset,
               unfinished: Callable[[str], bool] = lambda text: False) -> list[str]:
  """A view's caption candidates that name only supported objects, unique, in order: the
  constrained beams, the plain beams, the plain beams cut before their first unsupported
  object (`truncate_before`). Degenerate ones (`degenerate`, or `unfinished`: no room left
  for [EOS]) are left out while another remains. Never empty: without any, the
  constrained beam that names the fewest unsupported objects (`choose`)."""
  out = []
  for text in [*constrained, *plain, *(truncate_before(t, supported) for t in plain)]:
    if text and text not in out and not describe.mentioned(text)[0] - supported:
      out.append(text)
  fluent = [t for t in out if not degenerate(t) and not unfinished(t)]
  return fluent or out or [constrained[choose([constrained], [supported])[0]]]


# The issue-19 goals on held-out views: (direction, bound) per grounding metric.
GOALS = {"precision": (">=", 0.90), "recall": (">=", 0.60), "CHAIRs": ("<=", 0.10)}


def goal_margin(metrics: Mapping[str, float], goals: Mapping[str, tuple[str, float]] = GOALS
                ) -> float:
  """How far inside the goals a split's metrics are: the smallest (value - bound) of the
  ">=" goals and (bound - value) of the "<=" ones; negative when a goal is missed."""
  return min((metrics[k] - b) if d == ">=" else (b - metrics[k]) for k, (d, b) in goals.items())


def choose_threshold(evaluate: Callable[[float], Sequence[Mapping[str, float]]],
                     thresholds: Sequence[float],
                     goals: Mapping[str, tuple[str, float]] = GOALS) -> tuple[float, list]:
  """The threshold whose worst validation split is furthest inside the goals.

  Args:
    evaluate: threshold -> the grounding metrics of each validation split.
    thresholds: candidates; goals: {metric: (">=" or "<=", bound)}.

  Returns:
    (threshold, [(threshold, worst split's margin)] of every candidate). Precision rises
    and recall falls with the threshold, so the max-min margin balances the two rather
    than pushing one goal to its bound.
  """
  rows = [(float(t), min(goal_margin(m, goals) for m in evaluate(float(t))))
          for t in thresholds]
  return max(rows, key=lambda r: r[1])[0], rows
