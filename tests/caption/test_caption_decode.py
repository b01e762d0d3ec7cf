"""Captioner + decoding: presets, masking, KV-cache parity, beam 1 = greedy, no recompile."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.caption import captioner as cap
from jaxplore.caption import decode
from jaxplore.caption import train

MAX_LEN = 8


@pytest.fixture(scope="module", params=["grid", "region"])
def setup(request):
  cfg = cap.tiny_test_config(kind=request.param)
  model = cap.make_captioner(cfg, seed=1)
  key = jax.random.key(0)
  feats = jax.random.normal(key, (3, 5, cfg.feature_dim))
  mask = boxes = None
  if request.param == "region":
    mask = jnp.array([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [1, 0, 0, 0, 0]], bool)
    boxes = jax.random.uniform(jax.random.key(1), (3, 5, 4))
  return cfg, model, feats, mask, boxes


def test_paper_presets():
  assert [(c.dec_layers, c.d_model, c.num_heads, c.enc_layers) for c in
          (cap.captioner_config(s, 100, 768) for s in ("tiny", "small", "base"))] == [
              (3, 384, 6, 3), (6, 512, 8, 3), (12, 768, 12, 3)]


def test_masked_regions_are_ignored(setup):
  cfg, model, feats, mask, boxes = setup
  if mask is None:  # grid features: every slot is valid, nothing to mask
    mask = jnp.ones(feats.shape[:2], bool).at[:, -1].set(False)
  tokens = jnp.ones((3, 4), jnp.int32)
  noisy = jnp.where(mask[..., None], feats, 100.0)
  np.testing.assert_allclose(model(feats, tokens, mask, boxes),
                             model(noisy, tokens, mask, boxes), atol=1e-5)


def test_kv_cache_matches_full_decoder(setup):
  cfg, model, feats, mask, boxes = setup
  tokens = jax.random.randint(jax.random.key(2), (3, MAX_LEN), 3, cfg.vocab_size)
  tokens = tokens.at[:, 0].set(cfg.bos_id)
  memory, mem_mask = model.encode(feats, mask, boxes)
  full = model.decode(tokens, memory, mem_mask)                       # [B, L, V]
  cache = model.prefill(memory, mem_mask, MAX_LEN)
  step = nnx.jit(lambda m, tok, t, c: m.extend(tok, t, c))
  steps = []
  for t in range(MAX_LEN):
    logits, cache = step(model, tokens[:, t], jnp.int32(t), cache)
    steps.append(logits)
  np.testing.assert_allclose(jnp.stack(steps, 1), full, atol=1e-5)


def test_beam1_equals_greedy_and_scores_are_logprobs(setup):
  cfg, model, feats, mask, boxes = setup
  graphdef, state = nnx.split(model)
  g_tok, g_lp = decode.greedy_decode(graphdef, state, feats, mask, boxes, max_len=MAX_LEN)
  b_tok, b_lp, _, _ = decode.beam_search(graphdef, state, feats, mask, boxes,
                                         max_len=MAX_LEN, beam_size=1)
  np.testing.assert_array_equal(g_tok, b_tok)
  np.testing.assert_allclose(g_lp, b_lp, rtol=1e-5, atol=1e-5)
  # Beam-3 scores are the teacher-forced log-probabilities of the returned beams.
  _, _, beams, scores = decode.beam_search(graphdef, state, feats, mask, boxes,
                                           max_len=MAX_LEN, beam_size=3)
  assert beams.shape == (3, 3, MAX_LEN)
  assert bool(jnp.all(scores[:, :-1] >= scores[:, 1:]))
  lp, _ = train.sequence_logprobs(model, feats, beams.reshape(9, MAX_LEN), mask, boxes, 3)
  np.testing.assert_allclose(lp.sum(-1).reshape(3, 3), scores, rtol=1e-4, atol=1e-4)
  # Greedy's log-probability too.
  lp, _ = train.sequence_logprobs(model, feats, g_tok, mask, boxes, 1)
  np.testing.assert_allclose(lp.sum(-1), g_lp, rtol=1e-4, atol=1e-4)
  # Output convention: nothing but [PAD] after the first [EOS].
  for row in np.asarray(beams).reshape(-1, MAX_LEN).tolist():
    if cfg.eos_id in row:
      assert all(t == cfg.pad_id for t in row[row.index(cfg.eos_id) + 1:])


def test_second_call_does_not_recompile(setup):
  cfg, model, feats, mask, boxes = setup
  graphdef, state = nnx.split(model)
  decode.greedy_decode(graphdef, state, feats, mask, boxes, max_len=MAX_LEN)
  decode.beam_search(graphdef, state, feats, mask, boxes, max_len=MAX_LEN, beam_size=2)
  n_g, n_b = decode.greedy_decode._cache_size(), decode.beam_search._cache_size()
  other = feats + 1.0
  state2 = jax.tree.map(lambda x: x * 1.01, state)   # new weights, same structure
  decode.greedy_decode(graphdef, state2, other, mask, boxes, max_len=MAX_LEN)
  decode.beam_search(graphdef, state2, other, mask, boxes, max_len=MAX_LEN, beam_size=2)
  assert decode.greedy_decode._cache_size() == n_g
  assert decode.beam_search._cache_size() == n_b


def test_sampling_shapes(setup):
  cfg, model, feats, mask, boxes = setup
  graphdef, state = nnx.split(model)
  toks, lp = decode.sample_decode(graphdef, state, feats, jax.random.key(3), mask, boxes,
                                  max_len=MAX_LEN, num_samples=4)
  assert toks.shape == (12, MAX_LEN) and lp.shape == (12,)
  seq_lp, _ = train.sequence_logprobs(model, feats, toks, mask, boxes, 4)
  np.testing.assert_allclose(seq_lp.sum(-1), lp, rtol=1e-4, atol=1e-4)


def test_bfloat16_compute_keeps_float32_params_and_logits():
  cfg32 = cap.tiny_test_config()
  cfg16 = cap.tiny_test_config(dtype="bfloat16")
  m32, m16 = cap.make_captioner(cfg32, seed=1), cap.make_captioner(cfg16, seed=1)
  _, p16 = nnx.split(m16)
  assert {x.dtype for x in jax.tree.leaves(p16)} == {jnp.dtype(jnp.float32)}
  feats = jax.random.normal(jax.random.key(0), (2, 5, cfg32.feature_dim))
  tokens = jnp.array([[1, 5, 6, 7], [1, 8, 9, 3]], jnp.int32)
  l32, l16 = m32(feats, tokens), m16(feats, tokens)        # same seed: same weights
  assert l16.dtype == jnp.float32
  memory, mask = m16.encode(feats)
  assert memory.dtype == jnp.bfloat16                      # the layers ran in bf16
  ok = l32 > -1e8                                          # [PAD]/[BOS] are banned in both
  np.testing.assert_allclose(l16[ok], l32[ok], atol=0.1)
  g, p = nnx.split(m16)
  toks, _ = decode.greedy_decode(g, p, feats, max_len=MAX_LEN)
  assert toks.shape == (2, MAX_LEN)
