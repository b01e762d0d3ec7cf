"""Episode metrics (Loq, Cov, Div, CLIP-S, ED-S) on hand-made episodes, against hand values."""
import itertools
import math

import numpy as np
import pytest

from jaxplore.eval import episode as E


def hand_episode(**kw):
  caps = [
      E.Caption(step=1, text="a bedroom with a bed and a nightstand",
                nouns=["bedroom", "bed", "nightstand"], relevant=["bed", "wardrobe"], clip_s=0.8),
      E.Caption(step=4, text="a bed in the bedroom", nouns=["bedroom", "bed"], relevant=[],
                clip_s=0.7),
      E.Caption(step=9, text="a kitchen with a fridge and two ovens",
                nouns=["kitchen", "refrigerator", "oven", "oven"], relevant=["refrigerator"],
                clip_s=0.6),
  ]
  args = dict(steps=10, captions=caps,
              objects=["bed", "nightstand", "chair", "chair", "refrigerator"],
              rooms=["bedroom", "kitchen", "bathroom"], area_seen=0.6)
  args.update(kw)
  return E.Episode(**args)


def test_hand_made_episode():
  m = E.episode_metrics(hand_episode())
  assert m["Loq"] == pytest.approx(3 / 10)
  # Cov: caption 1 covers {bed} of {bed, wardrobe}; caption 2's view has no relevant object
  # (left out); caption 3 covers {refrigerator} of {refrigerator}.
  assert m["Cov"] == pytest.approx((1 / 2 + 1) / 2) and m["cov_captions"] == 2
  # Div: {bedroom, bed, nightstand} vs {bedroom, bed} = 2/3; {bedroom, bed} vs
  # {kitchen, refrigerator, oven} = 0.
  assert m["Div"] == pytest.approx((2 / 3 + 0) / 2) and m["div_pairs"] == 2
  assert m["CLIP-S"] == pytest.approx(0.7)
  # N = {bedroom, bed, nightstand, kitchen, refrigerator, oven} (6 distinct of 9 mentions);
  # O = {bed, nightstand, chair, refrigerator, bedroom, kitchen, bathroom};
  # matched: bedroom, bed, nightstand, kitchen, refrigerator (5).
  assert (m["N"], m["O"]) == (6, 7)
  assert m["IoU"] == pytest.approx(5 / (6 + 7 - 5))
  assert m["%AS"] == 0.6
  assert m["ED-S"] == pytest.approx(0.7 * 5 / 8 * 0.6)
  # N with its repeats (9 mentions): 5 / (9 + 7 - 5); O as given too (chair twice): 5 / 12.
  rep = E.episode_metrics(hand_episode(), distinct_nouns=False)
  assert rep["N"] == 9 and rep["IoU"] == pytest.approx(5 / 11)
  both = E.episode_metrics(hand_episode(), distinct_nouns=False, distinct_landmarks=False)
  assert both["IoU"] == pytest.approx(5 / 12)
  # The speaker fired more often than captions came back: Loq counts the firings.
  assert E.episode_metrics(hand_episode(activations=5))["Loq"] == pytest.approx(0.5)


def test_repetition_raises_div_and_costs_iou_only_with_repeats_kept():
  once = hand_episode(captions=hand_episode().captions[:1])
  again = hand_episode(captions=list(hand_episode().captions[:1]) * 3)
  a, b = E.episode_metrics(once), E.episode_metrics(again)
  assert a["IoU"] == b["IoU"] == pytest.approx(3 / (3 + 7 - 3))
  assert b["Div"] == 1.0 and a["Div"] == 0.0
  a, b = (E.episode_metrics(x, distinct_nouns=False) for x in (once, again))
  assert b["IoU"] == pytest.approx(3 / (9 + 7 - 3)) and b["ED-S"] < a["ED-S"]
  # A caption naming a landmark the apartment lacks grows the union.
  wrong = E.Caption(2, "a piano", ["piano"], [], 0.8)
  c = E.episode_metrics(hand_episode(captions=[once.captions[0], wrong]))
  assert c["IoU"] == pytest.approx(3 / (4 + 7 - 3))


def test_episode_without_captions_has_defined_values():
  m = E.episode_metrics(hand_episode(captions=[]))
  expect = {"Loq": 0.0, "Cov": 0.0, "Div": 0.0, "CLIP-S": 0.0, "IoU": 0.0, "ED-S": 0.0,
            "%AS": 0.6, "captions": 0, "cov_captions": 0, "div_pairs": 0, "N": 0, "O": 7}
  assert m == expect
  assert all(math.isfinite(v) for v in m.values())
  empty_env = E.episode_metrics(hand_episode(captions=[], objects=[], rooms=[]))
  assert empty_env["IoU"] == 0.0 and empty_env["ED-S"] == 0.0
  # Two captions without a landmark noun: their pair repeats nothing.
  blank = [E.Caption(0, "a wall", [], [], 0.1), E.Caption(1, "a wall", [], [], 0.1)]
  m = E.episode_metrics(hand_episode(captions=blank))
  assert m["Div"] == 0.0 and m["div_pairs"] == 1 and m["IoU"] == 0.0


def test_assignment_iou_equals_brute_force():
  rng = np.random.default_rng(0)
  vocab = ["bed", "chair", "sofa", "tv", "kitchen"]
  for trial in range(60):
    n = list(rng.choice(vocab, size=int(rng.integers(0, 6))))
    o = list(rng.choice(vocab, size=int(rng.integers(0, 6))))
    assert E.assignment_iou(n, o) == pytest.approx(E.brute_force_iou(n, o)), (n, o)
    if n and o:
      # Exact similarity: the matching is sum over names of min(count in N, count in O).
      s = sum(min(n.count(w), o.count(w)) for w in set(n))
      assert E.assignment_iou(n, o) == pytest.approx(s / (len(n) + len(o) - s))
      sim = rng.uniform(0, 1, (len(n), len(o)))
      assert E.assignment_iou(n, o, sim) == pytest.approx(E.brute_force_iou(n, o, sim))


def test_brute_force_reference_itself():
  # A 3 x 3 case by hand: the greedy pick (0.9) is not the optimum (0.8 + 0.8 + 0.7).
  sim = np.array([[0.9, 0.8, 0.0], [0.8, 0.0, 0.0], [0.0, 0.0, 0.7]])
  best = max(sum(sim[i, p[i]] for i in range(3)) for p in itertools.permutations(range(3)))
  assert best == pytest.approx(2.3)
  assert E.brute_force_iou("abc", "xyz", sim) == pytest.approx(2.3 / (6 - 2.3))
  assert E.assignment_iou("abc", "xyz", sim) == pytest.approx(2.3 / (6 - 2.3))


def test_clip_scores():
  img = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
  txt = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, 0.5]])
  np.testing.assert_allclose(E.clip_scores(img, txt), [2.5 / math.sqrt(2), 0.0, 2.5])

  def embed(images, texts):
    return np.asarray(images, float), np.array([[1.0, 0.0] if "bed" in t else [0.0, 1.0]
                                                for t in texts])
  s = E.clip_scores_with(embed, [[1.0, 0.0], [1.0, 0.0]], ["a bed", "a sofa"])
  np.testing.assert_allclose(s, [2.5, 0.0])
  assert E.clip_scores_with(embed, [], []).shape == (0,)
  with pytest.raises(ValueError, match="as many images as captions"):
    E.clip_scores_with(embed, [[1.0, 0.0]], [])
  with pytest.raises(ValueError, match=r"\[B, D\]"):
    E.clip_scores(img, txt[:2])


def test_dataset_mean_and_input_checks():
  a = E.episode_metrics(hand_episode())
  b = E.episode_metrics(hand_episode(captions=[]))
  row = E.dataset_metrics([a, b])
  assert row["ED-S"] == pytest.approx(a["ED-S"] / 2) and row["episodes"] == 2
  assert set(E.METRIC_KEYS) <= set(row)
  with pytest.raises(ValueError, match="at least one episode"):
    E.dataset_metrics([])
  with pytest.raises(ValueError, match="episode.steps"):
    E.episode_metrics(hand_episode(steps=0))
  with pytest.raises(ValueError, match="area_seen"):
    E.episode_metrics(hand_episode(area_seen=60.0))
  with pytest.raises(ValueError, match="activations"):
    E.episode_metrics(hand_episode(activations=11))
  bad = E.Caption(0, "x", ["bed"], [], float("nan"))
  with pytest.raises(ValueError, match=r"captions\[0\].clip_s"):
    E.episode_metrics(hand_episode(captions=[bad]))
  with pytest.raises(ValueError, match="not a string"):
    E.episode_metrics(hand_episode(captions=[E.Caption(0, "x", "bed", [], 0.5)]))
  with pytest.raises(ValueError, match="similarity: expected shape"):
    E.assignment_iou(["a"], ["a", "b"], np.ones((2, 2)))
  with pytest.raises(ValueError, match=r"in \[0, 1\]"):
    E.assignment_iou(["a"], ["a"], np.array([[2.0]]))
