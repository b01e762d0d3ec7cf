"""Training: Noam schedule, XE lowers the loss, SCST advantages, SCST raises CIDEr-D."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.caption import captioner as cap
from jaxplore.caption import decode, train

# Two "images" with distinct features; each has 3 references (ids; 2 = [EOS]).
REFS = {
    0: [[4, 5, 6, 7], [4, 5, 6, 8], [4, 9, 6, 7]],
    1: [[10, 11, 12, 13], [10, 11, 14, 13], [10, 11, 12, 15]],
}
T = 7  # tokens per padded reference: [BOS] 4 words [EOS] [PAD]


def _batch():
  feats = jax.random.normal(jax.random.key(0), (2, 3, 8))
  rows, img = [], []
  for k, refs in REFS.items():
    for r in refs:
      rows.append([1] + r + [2] + [0] * (T - len(r) - 2))
      img.append(k)
  return feats, train.CaptionBatch(features=feats[jnp.array(img)],
                                   tokens=jnp.array(rows, jnp.int32))


def test_noam_schedule_hand_values():
  s = train.noam_schedule(d_model=64, warmup_steps=100)
  assert float(s(0)) == pytest.approx(64 ** -0.5 * 100 ** -1.5)
  assert float(s(99)) == pytest.approx((64 * 100) ** -0.5)            # the peak
  assert float(s(399)) == pytest.approx(64 ** -0.5 * 400 ** -0.5)     # 1/√s decay
  assert float(s(50)) < float(s(99)) > float(s(200))


def test_scst_advantages_hand():
  r = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 6.0])
  np.testing.assert_allclose(train.scst_advantages(r, 3, "mean"),
                             [1 - 2.5, 2 - 2.0, 3 - 1.5, 0 - 3.0, 0 - 3.0, 6 - 0.0])
  np.testing.assert_allclose(train.scst_advantages(r, 3, "greedy", np.array([1.0, 2.0])),
                             [0, 1, 2, -2, -2, 4])
  assert train.strip_tokens([[5, 6, 2, 0], [0, 7, 0, 0]]) == [[5, 6], [7]]


def _xe(steps, lr_scale=4.0, seed=0):
  cfg = cap.tiny_test_config(vocab_size=16, feature_dim=8, max_len=T)
  model = cap.make_captioner(cfg, seed=seed)
  graphdef, params = nnx.split(model)
  tx = train.make_xe_optimizer(train.XEConfig(warmup_steps=10, lr_scale=lr_scale),
                               cfg.d_model)
  opt = tx.init(params)
  feats, batch = _batch()
  losses = []
  for _ in range(steps):
    params, opt, m = train.xe_train_step(graphdef, tx, params, opt, batch)
    losses.append(float(m["loss"]))
  return graphdef, params, feats, losses


def test_xe_lowers_loss():
  # lr_scale 2: at 4 the Noam peak (step 10) makes this 2-sentence batch's loss oscillate
  # back up by step 15 with some optax / XLA versions (3.23 -> 0.56 -> 3.07 with optax
  # 0.2.9, jax 0.10.2), which says nothing about the step's correctness.
  _, _, _, losses = _xe(15, lr_scale=2.0)
  assert np.isfinite(losses).all()
  assert losses[-1] < 0.6 * losses[0], losses
  assert train.xe_train_step._cache_size() == 1


def _mean_sample_reward(graphdef, params, feats, reward_fn, key, k=16):
  toks, _ = decode.sample_decode(graphdef, params, feats, key, max_len=T - 1, num_samples=k)
  return float(np.mean(reward_fn([0] * k + [1] * k, np.asarray(toks))))


@pytest.mark.parametrize("baseline", ["mean", "greedy"])
def test_scst_raises_cider(baseline):
  graphdef, params, feats, _ = _xe(8)          # a short XE warm start: still diverse
  reward_fn = train.cider_reward_fn(REFS)
  eval_key = jax.random.key(123)
  before = _mean_sample_reward(graphdef, params, feats, reward_fn, eval_key)
  # Toy lr (the paper's 5e-6 is for a pretrained Base model and batch 80).
  cfg = train.SCSTConfig(lr=3e-3, num_samples=6, baseline=baseline, max_len=T - 1)
  tx = train.make_scst_optimizer(cfg)
  opt = tx.init(params)
  key = jax.random.key(7)
  for _ in range(25):
    key, sub = jax.random.split(key)
    params, opt, m = train.scst_step(graphdef, tx, params, opt, feats, [0, 1], reward_fn,
                                     sub, cfg)
  after = _mean_sample_reward(graphdef, params, feats, reward_fn, eval_key)
  print(f"SCST[{baseline}] mean sampled CIDEr-D {before:.3f} -> {after:.3f}")
  assert after > before + 0.5, (before, after)


def test_host_data_prep(tokenizer, caption_folder):
  from jaxplore.caption import data

  ds = data.load_caption_folder(caption_folder)
  owner, tokens = train.tokenize_references(ds.captions, tokenizer, max_len=10)
  assert owner.tolist() == [0] * 5 + [1] * 5 + [2] * 5
  assert tokens.shape == (15, 11) and (tokens[:, 0] == 1).all()
  refs = train.reference_ids(ds.image_ids, ds.captions, tokenizer)
  assert train.strip_tokens(tokens[:1, 1:]) == [refs[ds.image_ids[0]][0]]
  # A reference scored against its own image's references gets a high CIDEr-D.
  reward = train.cider_reward_fn(refs)
  r = reward([ds.image_ids[0], ds.image_ids[1]], tokens[:2, 1:])
  assert r[0] > r[1] and r[0] > 1.0
