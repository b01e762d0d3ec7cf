"""GAE against a plain numpy loop, with terminations, truncations and resets mixed."""
import jax
import numpy as np
import pytest

from jaxplore.rl.gae import gae


def gae_reference(rewards, values, dones, truncs, bootstrap, gamma, lam, trunc_values=None):
  """The textbook backward loop, one env and one step at a time."""
  T, B = rewards.shape
  adv = np.zeros((T, B))
  for b in range(B):
    acc = 0.0
    for t in reversed(range(T)):
      ended = dones[t, b] or truncs[t, b]
      if truncs[t, b]:
        nxt = values[t, b] if trunc_values is None else trunc_values[t, b]
      elif dones[t, b]:
        nxt = 0.0
      else:
        nxt = values[t + 1, b] if t + 1 < T else bootstrap[b]
      delta = rewards[t, b] + gamma * nxt - values[t, b]
      acc = delta + (0.0 if ended else gamma * lam * acc)
      adv[t, b] = acc
  return adv, adv + values


def _random_rollout(seed, T=13, B=6):
  rng = np.random.default_rng(seed)
  rewards = rng.normal(size=(T, B)).astype(np.float32)
  values = rng.normal(size=(T, B)).astype(np.float32)
  term = rng.random((T, B)) < 0.15
  trunc = (rng.random((T, B)) < 0.15) & ~term
  dones = term | trunc
  bootstrap = rng.normal(size=B).astype(np.float32)
  trunc_values = rng.normal(size=(T, B)).astype(np.float32)
  # Make sure every case occurs.
  assert term.any() and trunc.any() and (~dones).any()
  return rewards, values, dones, trunc, bootstrap, trunc_values


@pytest.mark.parametrize("with_trunc_values", [True, False])
def test_gae_matches_numpy_loop(with_trunc_values):
  r, v, d, tr, boot, tv = _random_rollout(0)
  tv = tv if with_trunc_values else None
  fn = jax.jit(gae, static_argnames=("gamma", "lam"))
  adv, ret = fn(r, v, d, tr, boot, gamma=0.97, lam=0.9, truncation_values=tv)
  ref_adv, ref_ret = gae_reference(r, v, d, tr, boot, 0.97, 0.9, tv)
  np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)
  assert adv.shape == r.shape and adv.dtype == np.float32


def test_gae_hand_values():
  # One env, 4 steps: terminate after step 0, truncate after step 2, continue into bootstrap.
  gamma, lam = 0.5, 0.5
  r = np.array([[1.0], [2.0], [3.0], [4.0]], np.float32)
  v = np.array([[10.0], [20.0], [30.0], [40.0]], np.float32)
  d = np.array([[True], [False], [True], [False]])
  tr = np.array([[False], [False], [True], [False]])
  tv = np.full((4, 1), 100.0, np.float32)
  boot = np.array([50.0], np.float32)
  adv, ret = gae(r, v, d, tr, boot, gamma, lam, truncation_values=tv)
  a3 = 4 + 0.5 * 50 - 40                 # -11: bootstrap into V(s_T)
  a2 = 3 + 0.5 * 100 - 30                # 23: truncated, the final obs's value; no leak of a3
  a1 = (2 + 0.5 * 30 - 20) + 0.25 * a2   # 2.75
  a0 = 1 + 0.0 - 10                      # -9: terminated, no bootstrap, no leak of a1
  np.testing.assert_allclose(np.asarray(adv)[:, 0], [a0, a1, a2, a3], rtol=1e-6)
  np.testing.assert_allclose(np.asarray(ret)[:, 0], np.array([a0, a1, a2, a3]) + v[:, 0])


def test_truncation_is_not_termination():
  # A truncated step's advantage uses the final observation's value, unlike a terminated one.
  r = np.zeros((1, 1), np.float32)
  v = np.zeros((1, 1), np.float32)
  flag = np.ones((1, 1), bool)
  tv = np.full((1, 1), 5.0, np.float32)
  adv_trunc, _ = gae(r, v, flag, flag, np.zeros(1), 0.9, 0.95, truncation_values=tv)
  adv_term, _ = gae(r, v, flag, ~flag, np.zeros(1), 0.9, 0.95, truncation_values=tv)
  assert float(adv_trunc[0, 0]) == pytest.approx(4.5)
  assert float(adv_term[0, 0]) == 0.0


def test_no_leak_across_resets():
  r, v, d, tr, boot, tv = _random_rollout(1)
  adv, _ = gae(r, v, d, tr, boot, 0.99, 0.95, truncation_values=tv)
  # Change everything after the first episode end of env 0: its first episode is unchanged.
  assert d[:-1, 0].any()
  t_end = int(np.argmax(d[:, 0]))
  r2, v2 = r.copy(), v.copy()
  r2[t_end + 1:, 0] += 7.0
  v2[t_end + 1:, 0] -= 3.0
  adv2, _ = gae(r2, v2, d, tr, boot + 1.0, 0.99, 0.95, truncation_values=tv)
  np.testing.assert_allclose(adv2[:t_end + 1, 0], adv[:t_end + 1, 0], rtol=1e-6)


def test_bad_shapes_raise():
  r = np.zeros((4, 3), np.float32)
  with pytest.raises(ValueError, match="bootstrap_value"):
    gae(r, r, r > 0, r > 0, np.zeros(4), 0.99, 0.95)
  with pytest.raises(ValueError, match="values"):
    gae(r, r[:3], r > 0, r > 0, np.zeros(3), 0.99, 0.95)
  with pytest.raises(ValueError, match="gamma"):
    gae(r, r, r > 0, r > 0, np.zeros(3), 1.5, 0.95)


def test_time_limit_fixed_point():
  # Reward 1 every step, episodes cut by the time limit every 5 steps: the true value is
  # 1 / (1 - gamma) everywhere. With it as the critic, bootstrapped truncations leave every
  # advantage at 0; treating the time-outs as terminations would not.
  gamma, T, B = 0.9, 20, 2
  v_star = 1.0 / (1.0 - gamma)
  r = np.ones((T, B), np.float32)
  v = np.full((T, B), v_star, np.float32)
  trunc = np.zeros((T, B), bool)
  trunc[4::5] = True
  adv, ret = gae(r, v, trunc, trunc, np.full(B, v_star), gamma, 0.95, truncation_values=v)
  np.testing.assert_allclose(adv, 0.0, atol=1e-4)
  np.testing.assert_allclose(ret, v_star, rtol=1e-5)
  adv_term, _ = gae(r, v, trunc, np.zeros_like(trunc), np.full(B, v_star), gamma, 0.95)
  assert float(adv_term[4, 0]) == pytest.approx(1.0 - v_star)
