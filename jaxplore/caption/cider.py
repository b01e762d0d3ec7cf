"""Fast CIDEr-D on the host, for the SCST reward.

CIDEr-D (Vedantam et al., "CIDEr: Consensus-based Image Description Evaluation", CVPR 2015,
the "-D" variant of their Sec. 5/8 as in the coco-caption code): for n = 1..4,

  CIDEr_n(c, S) = 10/|S| · Σ_{s∈S} exp(-(ℓ(c)-ℓ(s))² / 2σ²) · Σ_g min(g^n(c), g^n(s)) g^n(s)
                                                                   / (‖g^n(c)‖ ‖g^n(s)‖)

with g^n the tf-idf vectors, idf = log(|D|) - log(max(1, df)), σ = 6, and CIDEr-D = mean_n.
This reproduces pycocoevalcap 1.2's `Cider` term by term (that scorer *is* CIDEr-D: it has
the clipping `min(...)` and the Gaussian length penalty), including two quirks:
  * ℓ is the number of *bigrams* (len - 1), not words (`if n == 1: length += tf`);
  * a cosine is left unnormalised when either norm is zero (only happens when it is 0 anyway).

The speed-up over pycocoevalcap for SCST (Rennie et al. 2017) is that the document
frequencies and the reference tf-idf vectors are computed once from the *training*
references (as in ruotianluo/self-critical.pytorch's CiderD), so each reward call only
vectorises the sampled captions. Inputs are whitespace-tokenised strings or token-id lists;
both are n-grammed the same way.
"""
from __future__ import annotations

import math
import re
from collections import Counter, defaultdict
from typing import Hashable, Sequence

import numpy as np

Tokens = Sequence[Hashable]

# pycocoevalcap's PTBTokenizer drops these tokens after Stanford's PTB tokenisation.
PTB_PUNCTUATIONS = frozenset(["''", "'", "``", "`", "-LRB-", "-RRB-", "-LCB-", "-RCB-", ".",
                              "?", "!", ",", ":", "-", "--", "...", ";"])
_BRACKETS = {"(": " -lrb- ", ")": " -rrb- ", "[": " -lsb- ", "]": " -rsb- ", "{": " -lcb- ",
             "}": " -rcb- "}
_CLITIC = re.compile(r"(?<=\w)(n't|'(?:s|re|ve|ll|d|m))(?!\w)")
_TOKEN = re.compile(r"-[lr][rsc]b-|n't|'(?:s|re|ve|ll|d|m)(?!\w)|\d+(?:[.,]\d+)+"
                    r"|\w+(?:[-/]\w+)*|\.\.\.|--|\S")


def coco_tokenize(caption: str) -> str:
  """The tokens pycocoevalcap scores a caption by, without Java, joined by spaces.

  What `PTBTokenizer().tokenize` (Stanford PTBTokenizer -preserveLines -lowerCase, then the
  punctuation tokens removed) gives on caption text: Unicode lower-casing (non-ASCII letters
  kept: "café", "straße"), punctuation split off words and dropped, clitics split ("robot's" ->
  "robot 's", "isn't" -> "is n't"), hyphenated words and numbers with separators kept whole
  ("t-shirt", "3.5", "1,000", "tv_stand"), brackets as -lrb- / -rrb- (lower-cased, so they stay, as in
  pycocoevalcap), other symbols as tokens ("x&y" -> "x & y", "50%" -> "50 %"). Equal to the
  Java tokenizer on the tests' corpus (every reference caption the grammar writes and hand
  cases); it differs on abbreviations ("mr." keeps its period there), ?/! inside a word and
  "@name", which captions don't have.

  One tokenisation for the training job's validation CIDEr-D, the SCST corpus and the
  grounding evaluation's CIDEr-D, so they agree with `jaxplore evaluate captioner`'s scores.
  """
  text = caption.lower().replace("\n", " ")
  for k, v in _BRACKETS.items():
    text = text.replace(k, v)
  text = _CLITIC.sub(r" \1", text)
  # A double quote becomes `` or '' in PTB, both of them dropped.
  return " ".join(t for t in _TOKEN.findall(text) if t not in PTB_PUNCTUATIONS and t != '"')


def _ngrams(words: Tokens, n: int) -> Counter:
  counts: Counter = Counter()
  for k in range(1, n + 1):
    for i in range(len(words) - k + 1):
      counts[tuple(words[i:i + k])] += 1
  return counts


def _split(s) -> list:
  return s.split() if isinstance(s, str) else list(s)


class CiderD:
  """CIDEr-D with document frequencies fixed from a reference corpus.

  Args:
    corpus: {key: [reference, ...]}; each reference a string (whitespace-split) or a token
      sequence. Its images define df and |D|.
    n: largest n-gram order (4).
    sigma: length-penalty width (6.0).
  """

  def __init__(self, corpus: dict, n: int = 4, sigma: float = 6.0):
    self.n = n
    self.sigma = sigma
    self.df: defaultdict = defaultdict(float)
    cooked = {k: [_ngrams(_split(r), n) for r in refs] for k, refs in corpus.items()}
    for refs in cooked.values():
      for g in set(g for r in refs for g in r):
        self.df[g] += 1.0
    self.log_d = math.log(float(len(cooked)))
    self._refs = {k: [self._vec(r) for r in refs] for k, refs in cooked.items()}

  def _vec(self, counts: Counter):
    """tf-idf vectors per order, their norms, and the bigram count ℓ."""
    vec = [dict() for _ in range(self.n)]
    norm = np.zeros(self.n)
    length = 0
    for g, tf in counts.items():
      k = len(g) - 1
      w = float(tf) * (self.log_d - math.log(max(1.0, self.df.get(g, 0.0))))
      vec[k][g] = w
      norm[k] += w * w
      if k == 1:
        length += tf
    return vec, np.sqrt(norm), length

  def _sim(self, hyp, ref) -> float:
    vh, nh, lh = hyp
    vr, nr, lr = ref
    penalty = math.exp(-((lh - lr) ** 2) / (2 * self.sigma ** 2))
    total = 0.0
    for k in range(self.n):
      val = 0.0
      rk = vr[k]
      for g, w in vh[k].items():
        r = rk.get(g)
        if r is not None:
          val += min(w, r) * r
      if nh[k] != 0 and nr[k] != 0:
        val /= nh[k] * nr[k]
      total += val * penalty
    return total / self.n

  def score(self, key, candidate, refs=None) -> float:
    """CIDEr-D of one candidate against the references of `key` (or explicit `refs`)."""
    hyp = self._vec(_ngrams(_split(candidate), self.n))
    ref_vecs = (self._refs[key] if refs is None else
                [self._vec(_ngrams(_split(r), self.n)) for r in refs])
    return 10.0 * sum(self._sim(hyp, r) for r in ref_vecs) / len(ref_vecs)

  def batch_scores(self, keys: Sequence, candidates: Sequence) -> np.ndarray:
    """float64 [B] CIDEr-D of candidates[i] against corpus[keys[i]]."""
    return np.array([self.score(k, c) for k, c in zip(keys, candidates)], np.float64)


def corpus_cider_d(gts: dict, res: dict, n: int = 4, sigma: float = 6.0):
  """pycocoevalcap-style corpus CIDEr-D: df from `gts` itself.

  Args:
    gts: {key: [tokenised reference strings]}.
    res: {key: [one tokenised candidate string]} (the pycocoevalcap format) or {key: str}.

  Returns:
    (mean score, float64 [K] per-key scores in gts order).
  """
  scorer = CiderD(gts, n=n, sigma=sigma)
  keys = list(gts.keys())
  cands = [res[k][0] if isinstance(res[k], list) else res[k] for k in keys]
  s = scorer.batch_scores(keys, cands)
  return float(s.mean()), s
