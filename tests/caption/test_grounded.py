"""Grounded decoding (`caption.grounded`): the bigram constraint, which beam is kept, the
threshold rule, and the decoders honouring the constraint."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore.caption import captioner as cap
from jaxplore.caption import decode as decode_lib
from jaxplore.caption import describe, grounded, infer
from jaxplore.caption import tokenizer as tok_lib

NAMES = describe.OBJECT_NAMES


def test_supported_sets_follow_the_threshold_and_check_the_shape():
  p = np.zeros((2, len(NAMES)), np.float32)
  p[0, NAMES.index("chair")] = 0.9
  p[0, NAMES.index("bed")] = 0.4
  p[1, NAMES.index("bed")] = 0.6
  assert grounded.supported_sets(p, 0.5) == [frozenset({"chair"}), frozenset({"bed"})]
  assert grounded.supported_sets(p, 0.3) == [frozenset({"chair", "bed"}), frozenset({"bed"})]
  with pytest.raises(ValueError, match="one column per catalog category"):
    grounded.supported_sets(p[:, :5], 0.5)


@pytest.fixture(scope="module")
def phrase_tokenizer():
  text = ("a coffee table and a dining table in the dining room , a lamp and a floor lamp on "
          "the floor , coffee tables , tables , a chair and two chairs")
  return tok_lib.train_tokenizer([text] * 4, vocab_size=80)


def test_banned_bigrams_follow_the_phrases(phrase_tokenizer):
  tok = phrase_tokenizer
  i = tok.convert_tokens_to_ids
  sets = [frozenset({"coffee table"}), frozenset({"dining table", "lamp"}), frozenset(NAMES)]
  b = grounded.banned_bigrams(tok, sets, len(tok))
  assert b.shape == (3, len(tok), len(tok))
  # view 0: coffee tables only. "table" is banned after anything but "coffee"; so are
  # lamps and chairs; the room name stays free.
  assert not b[0, i("coffee"), i("table")]
  assert b[0, i("dining"), i("table")] and b[0, i("a"), i("table")]
  assert b[0, i("a"), i("lamp")] and b[0, i("floor"), i("lamp")] and b[0, i("two"), i("chairs")]
  assert not b[0, i("dining"), i("room")] and not b[0, i("the"), i("floor")]
  # view 1: dining tables and lamps, so "table" is free except after "coffee".
  assert b[1, i("coffee"), i("table")]
  assert not b[1, i("a"), i("table")] and not b[1, i("floor"), i("lamp")]
  assert not b[2].any()                                        # everything supported
  with pytest.raises(ValueError, match="tokenizer has"):
    grounded.banned_bigrams(tok, sets, len(tok) + 1)
  with pytest.raises(ValueError, match="not catalog objects"):
    grounded.banned_bigrams(tok, [frozenset({"spaceship"})], len(tok))


def test_decoders_never_emit_a_banned_bigram():
  cfg = cap.tiny_test_config(vocab_size=24, feature_dim=16, max_len=8)
  graphdef, params = nnx.split(cap.make_captioner(cfg, seed=1))
  feats = jax.random.normal(jax.random.key(2), (3, 5, 16))
  free = decode_lib.greedy_decode(graphdef, params, feats, max_len=8)[0]
  none = np.zeros((3, 24, 24), bool)
  np.testing.assert_array_equal(                       # an empty constraint changes nothing
      decode_lib.greedy_decode(graphdef, params, feats, None, None, jnp.asarray(none),
                               max_len=8)[0], free)
  # Ban, per view, the tokens the free greedy caption used (after any token) and one
  # specific bigram; neither decoder may write them.
  banned = none.copy()
  free = np.asarray(free)
  for n in range(3):
    used = [t for t in free[n] if t > cfg.eos_id]
    banned[n][:, used] = True
  banned[:, cfg.bos_id, 5] = True
  greedy = np.asarray(decode_lib.greedy_decode(graphdef, params, feats, None, None,
                                               jnp.asarray(banned), max_len=8)[0])
  beams = np.asarray(decode_lib.beam_search(graphdef, params, feats, None, None,
                                            jnp.asarray(banned), max_len=8, beam_size=4)[2])
  for n in range(3):
    for seq in [greedy[n]] + list(beams[n]):
      prev = [cfg.bos_id] + list(seq[:-1])
      for a, t in zip(prev, seq):
        if t in (cfg.pad_id,) or a in (cfg.eos_id, cfg.pad_id):
          break
        assert not banned[n, a, t], (n, a, t, seq)


def test_choose_keeps_the_first_supported_beam_else_the_fewest_unsupported():
  beams = [["a chair and a bed in a bedroom", "a chair in a bedroom", "a bedroom"],
           ["a sofa, a television and a table", "a couch and a tv", "a dining table"],
           ["a bed", "a chair"]]
  ok = [frozenset({"chair"}), frozenset({"couch"}), frozenset()]
  # view 0: beam 1 names only the chair; view 1: no beam is supported, beam 1 names one
  # unsupported object (tv) against beam 0's two; view 2: a tie, the better-scored beam 0.
  assert grounded.choose(beams, ok) == [1, 1, 0]
  # synonyms count as their category ("couch" = "sofa", "tv" = "television")
  assert grounded.choose([["a sofa", "a bed"]], [frozenset({"couch"})]) == [0]
  with pytest.raises(ValueError, match="supported sets"):
    grounded.choose(beams, ok[:2])


def test_choose_threshold_keeps_the_worst_split_furthest_inside_the_goals():
  goals = {"precision": (">=", 0.9), "recall": (">=", 0.6), "CHAIRs": ("<=", 0.1)}
  m = lambda p, r, c: {"precision": p, "recall": r, "CHAIRs": c}
  table = {0.0: [m(0.75, 0.90, 0.30), m(0.76, 0.88, 0.32)],     # margin -0.22 (CHAIRs)
           0.5: [m(0.93, 0.70, 0.06), m(0.95, 0.68, 0.05)],     # margin  0.03 (precision)
           0.8: [m(0.97, 0.65, 0.02), m(0.96, 0.62, 0.03)]}     # margin  0.02 (recall)
  assert grounded.goal_margin(table[0.5][0], goals) == pytest.approx(0.03)
  assert grounded.goal_margin(m(0.95, 0.55, 0.0), goals) == pytest.approx(-0.05)
  t, rows = grounded.choose_threshold(lambda t: table[t], [0.0, 0.5, 0.8], goals)
  assert t == 0.5
  assert [r[0] for r in rows] == [0.0, 0.5, 0.8]
  assert rows[0][1] == pytest.approx(-0.22) and rows[2][1] == pytest.approx(0.02)


def test_caption_split_grounded_picks_the_best_scored_supported_candidate():
  # A tokenizer whose words are mostly catalog nouns, so a random captioner names objects.
  words = ["chair", "bed", "sofa", "lamp", "sink", "desk", "a", "and", "with", "room"]
  tok = tok_lib.train_tokenizer([" ".join(words)] * 4, vocab_size=64)
  cfg = cap.tiny_test_config(vocab_size=len(tok), feature_dim=16, max_len=6)
  graphdef, params = nnx.split(cap.make_captioner(cfg, seed=3))
  n, k = 6, 4
  grid = jax.random.normal(jax.random.key(0), (n, 5, 16))
  probs = np.zeros((n, len(NAMES)), np.float32)
  probs[:, NAMES.index("chair")] = 0.9       # the head sees a chair in every view
  probs[::2, NAMES.index("bed")] = 0.9       # and a bed in every other one
  feats = infer.Features(grid, None, None, jnp.asarray(probs))
  beams = infer.caption_beams(graphdef, params, feats, tok, cfg.max_len, chunk=4, beam=k)
  assert [len(b) for b in beams] == [k] * n
  plain = infer.caption_split(graphdef, params, feats, tok, cfg.max_len, chunk=4, beam=k)
  assert plain == [b[0] for b in beams]                       # threshold 0: the best beam
  chosen = infer.caption_split(graphdef, params, feats, tok, cfg.max_len, chunk=4, beam=k,
                               grounded=0.5)
  ok = grounded.supported_sets(probs, 0.5)
  constrained = infer.caption_beams(graphdef, params, feats, tok, cfg.max_len, chunk=4,
                                    beam=k, supported=ok)
  # the constraint keeps every constrained beam clean (whether the random captioner's plain
  # beams name unsupported objects depends on the tokenizer's id order, which the tokenizers
  # library's trainer breaks ties of by hash: not asserted)
  assert all(not describe.mentioned(t)[0] - s for b, s in zip(constrained, ok) for t in b)
  unfinished = lambda t: len(tok(t)["input_ids"]) > cfg.max_len + 1
  cands = [grounded.candidates(c, p, s, unfinished) for c, p, s in zip(constrained, beams, ok)]
  scores = infer.score_captions(graphdef, params, feats, tok, cands, cfg.max_len, 4, 3 * k)
  for c, cand, sc, allowed in zip(chosen, cands, scores, ok):
    assert not describe.mentioned(c)[0] - allowed            # names only what is seen
    assert c == cand[int(np.argmax(sc))]                      # the captioner's favourite
  with pytest.raises(ValueError, match="object probabilities"):
    infer.caption_split(graphdef, params, infer.Features(grid, None, None), tok,
                        cfg.max_len, chunk=4, beam=k, grounded=0.5)


def test_candidate_scores_are_the_teacher_forced_mean_log_probability():
  cfg = cap.tiny_test_config(vocab_size=20, feature_dim=16, max_len=6)
  graphdef, params = nnx.split(cap.make_captioner(cfg, seed=0))
  feats = jax.random.normal(jax.random.key(1), (2, 5, 16))
  toks, logp = decode_lib.greedy_decode(graphdef, params, feats, max_len=6)
  # two candidates per view: its greedy caption and a fixed one
  other = np.array([7, 8, cfg.eos_id, 0, 0, 0], np.int32)
  flat = np.stack([np.asarray(toks[0]), other, np.asarray(toks[1]), other])
  s = np.asarray(decode_lib.candidate_scores(graphdef, params, feats, jnp.asarray(flat),
                                             candidates=2))
  n = (np.asarray(toks) != cfg.pad_id).sum(axis=1)
  np.testing.assert_allclose(s[:, 0], np.asarray(logp) / n, rtol=1e-5, atol=1e-5)
  assert s.shape == (2, 2) and np.all(s[:, 1] < 0)


def test_truncation_and_degenerate_captions():
  ok = frozenset({"sink", "chair"})
  cut = grounded.truncate_before
  assert cut("a view of a kitchen with a large blue sink and a white oven", ok) == \
      "a view of a kitchen with a large blue sink"
  assert cut("a view of a kitchen with a black oven", ok) == "a view of a kitchen"
  assert cut("a view of a kitchen with a sink, a white oven and a chair", ok) == \
      "a view of a kitchen with a sink"
  assert cut("a view of a kitchen with a sink", ok) == "a view of a kitchen with a sink"
  assert cut("there is a black oven in the kitchen", ok) is None
  bad = grounded.degenerate
  assert bad("a brown bedroom with a brown bedroom with a brown")
  assert bad("a view of a living room with a grey couch and a beige couch")
  assert bad("an indoor scene of a bathroom with a brown")
  assert not bad("a view of a kitchen with an oven in it")
  assert not bad("a view of a living room with two brown bookshelves and a tv")
  # candidates: supported, fluent ones only; the constrained fallback when none is
  c = grounded.candidates(["a view of a kitchen with a brown"],
                          ["a view of a kitchen with a black oven"], ok)
  assert c == ["a view of a kitchen"]
  assert grounded.candidates(["a brown"], ["there is an oven"], ok) == ["a brown"]
