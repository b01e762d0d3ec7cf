"""PPO: the loss on a hand-made batch against numpy, learning on a contextual bandit, and
the jitted update's compile count and optimiser tree."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from jaxplore.rl.gae import gae
from jaxplore.rl.ppo import (GLOBAL_PPO, LOCAL_PPO, Batch, PPOConfig, flatten_rollout,
                             make_optimizer, ppo_loss, ppo_update)


class Table(nnx.Module):
  """obs [N] int32 -> (logits table[obs] [N, A], value table[obs] [N])."""

  def __init__(self, logits, values):
    self.logits = nnx.Param(jnp.asarray(logits, jnp.float32))
    self.values = nnx.Param(jnp.asarray(values, jnp.float32))

  def __call__(self, obs):
    return self.logits[obs], self.values[obs]


class MLP(nnx.Module):
  """obs [N, K] float -> (logits [N, A], value [N])."""

  def __init__(self, k, a, *, rngs):
    self.hidden = nnx.Linear(k, 32, rngs=rngs)
    self.pi = nnx.Linear(32, a, kernel_init=nnx.initializers.orthogonal(0.01), rngs=rngs)
    self.v = nnx.Linear(32, 1, rngs=rngs)

  def __call__(self, obs):
    h = jax.nn.tanh(self.hidden(obs))
    return self.pi(h), self.v(h)[..., 0]


def _hand_batch():
  logits = np.array([[0.5, -1.0, 2.0], [0.0, 0.3, -0.2]], np.float32)
  values = np.array([1.0, -0.5], np.float32)
  obs = np.array([0, 1, 0, 1, 1], np.int32)
  action = np.array([2, 0, 1, 1, 2], np.int32)
  old_logp = np.array([-0.3, -1.5, -2.0, -0.4, -1.2], np.float32)
  old_value = np.array([0.9, -0.1, 1.5, -0.45, -0.6], np.float32)
  advantage = np.array([1.0, -2.0, 0.5, 3.0, -0.7], np.float32)
  returns = np.array([2.0, -1.0, 0.0, 0.2, -0.3], np.float32)
  batch = Batch(obs=obs, action=action, logp=old_logp, value=old_value, advantage=advantage,
                returns=returns)
  return logits, values, batch


def _numpy_loss(logits, values, b, cfg):
  lg = logits[b.obs].astype(np.float64)
  logp_all = lg - np.log(np.exp(lg).sum(-1, keepdims=True))
  logp = logp_all[np.arange(len(b.action)), b.action]
  ratio = np.exp(logp - b.logp)
  adv = b.advantage.astype(np.float64)
  if cfg.normalize_advantages:
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
  eps = cfg.clip_eps
  pg = -np.mean(np.minimum(ratio * adv, np.clip(ratio, 1 - eps, 1 + eps) * adv))
  v = values[b.obs]
  err = (v - b.returns) ** 2
  if cfg.clip_value_loss:
    vc = b.value + np.clip(v - b.value, -eps, eps)
    err = np.maximum(err, (vc - b.returns) ** 2)
  vl = 0.5 * err.mean()
  ent = np.mean(-(np.exp(logp_all) * logp_all).sum(-1))
  return dict(loss=pg + cfg.value_coef * vl - cfg.entropy_coef * ent, policy_loss=pg,
              value_loss=vl, entropy=ent,
              approx_kl=np.mean((ratio - 1) - (logp - b.logp)),
              clip_fraction=np.mean(np.abs(ratio - 1) > eps))


@pytest.mark.parametrize("clip_value,normalize", [(True, True), (False, False)])
def test_ppo_loss_matches_numpy(clip_value, normalize):
  logits, values, batch = _hand_batch()
  cfg = PPOConfig(clip_value_loss=clip_value, normalize_advantages=normalize,
                  entropy_coef=0.05)
  graphdef, params = nnx.split(Table(logits, values))
  loss, metrics = jax.jit(ppo_loss, static_argnums=(1, 3))(params, graphdef, batch, cfg)
  ref = _numpy_loss(logits, values, batch, cfg)
  assert float(loss) == pytest.approx(ref["loss"], rel=1e-5, abs=1e-6)
  for k, want in ref.items():
    assert float(metrics[k]) == pytest.approx(want, rel=1e-5, abs=1e-6), k
  # The hand batch exercises both clip branches and a clipped value.
  assert 0.0 < ref["clip_fraction"] < 1.0


def test_ppo_loss_gradient_hand_case():
  # One sample, ratio 1, advantage unnormalised: d(policy loss)/d logits = -A (onehot - p).
  logits = np.array([[0.2, -0.4, 1.0]], np.float32)
  p = np.exp(logits[0]) / np.exp(logits[0]).sum()
  batch = Batch(obs=np.zeros(1, np.int32), action=np.array([1], np.int32),
                logp=np.log(p[1:2]).astype(np.float32), value=np.zeros(1, np.float32),
                advantage=np.array([2.0], np.float32), returns=np.zeros(1, np.float32))
  cfg = PPOConfig(normalize_advantages=False, entropy_coef=0.0, value_coef=0.0)
  graphdef, params = nnx.split(Table(logits, np.zeros(1)))
  grads = jax.grad(lambda s: ppo_loss(s, graphdef, batch, cfg)[0])(params)
  np.testing.assert_allclose(grads["logits"][...][0], -2.0 * (np.eye(3)[1] - p), rtol=1e-5)


def _bandit_round(params, graphdef, key, n, k):
  """n one-step episodes: context c (one-hot of k), reward 1 iff action == c % 3."""
  kc, ka = jax.random.split(key)
  ctx = jax.random.randint(kc, (n,), 0, k)
  obs = jax.nn.one_hot(ctx, k)
  logits, value = nnx.merge(graphdef, params)(obs)
  action = jax.random.categorical(ka, logits)
  logp = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], -1)[:, 0]
  reward = (action == ctx % 3).astype(jnp.float32)
  done = jnp.ones((1, n), bool)  # every step ends its episode (a terminal bandit)
  adv, ret = gae(reward[None], value[None], done, jnp.zeros_like(done), jnp.zeros(n),
                 0.99, 0.95)
  batch = Batch(obs=obs[None], action=action[None], logp=logp[None], value=value[None],
                advantage=adv, returns=ret)
  return flatten_rollout(batch), reward.mean()


def test_ppo_learns_contextual_bandit():
  k, n = 6, 256
  cfg = PPOConfig(learning_rate=3e-3, epochs=4, minibatches=4, entropy_coef=1e-3)
  tx = make_optimizer(cfg)
  graphdef, params = nnx.split(MLP(k, 3, rngs=nnx.Rngs(0)))
  opt_state = tx.init(params)
  rounds = jax.jit(_bandit_round, static_argnums=(1, 3, 4))
  update = jax.jit(ppo_update, static_argnames=("graphdef", "cfg", "tx"),
                   donate_argnames=("params", "opt_state"))
  key = jax.random.key(0)
  rewards, compiled = [], None
  for i in range(15):
    key, k_roll, k_upd = jax.random.split(key, 3)
    batch, mean_reward = rounds(params, graphdef, k_roll, n, k)
    rewards.append(float(mean_reward))
    params, opt_state, metrics = update(params, opt_state, batch, k_upd, graphdef=graphdef,
                                        cfg=cfg, tx=tx)
    assert all(np.isfinite(float(v)) for v in metrics.values())
    # jit wrappers of one function share a cache: count entries added after the first call.
    compiled = update._cache_size() if compiled is None else compiled
  _, final = rounds(params, graphdef, jax.random.key(99), 4096, k)
  assert rewards[0] < 0.45            # a uniform policy gets 1/3
  assert float(final) > 0.9, rewards
  assert update._cache_size() == compiled   # 14 more calls, no new compile


def test_jitted_update_does_not_recompile():
  cfg = dataclasses.replace(LOCAL_PPO, epochs=2, minibatches=2)
  tx = make_optimizer(cfg)
  graphdef, params = nnx.split(MLP(4, 3, rngs=nnx.Rngs(1)))
  opt_state = tx.init(params)
  update = jax.jit(ppo_update, static_argnames=("graphdef", "cfg", "tx"),
                   donate_argnames=("params", "opt_state"))

  def batch(seed):
    r = np.random.default_rng(seed)
    f = lambda *s: r.normal(size=s).astype(np.float32)
    return Batch(obs=f(8, 4), action=r.integers(0, 3, 8).astype(np.int32), logp=f(8) - 1,
                 value=f(8), advantage=f(8), returns=f(8))

  params, opt_state, m1 = update(params, opt_state, batch(0), jax.random.key(0),
                                 graphdef=graphdef, cfg=cfg, tx=tx)
  compiled = update._cache_size()  # shared by jit wrappers of ppo_update: count new ones
  params, opt_state, m2 = update(params, opt_state, batch(1), jax.random.key(1),
                                 graphdef=graphdef, cfg=cfg, tx=tx)
  assert update._cache_size() == compiled
  assert set(m1) == {"loss", "policy_loss", "value_loss", "entropy", "approx_kl",
                     "clip_fraction", "grad_norm", "approx_kl_last_epoch"}
  assert float(m1["loss"]) != float(m2["loss"])


def test_optimizer_tree_independent_of_max_grad_norm_and_clips():
  params = {"w": jnp.arange(4.0)}
  clipped, unclipped = PPOConfig(max_grad_norm=0.5), PPOConfig(max_grad_norm=None)
  s1, s2 = make_optimizer(clipped).init(params), make_optimizer(unclipped).init(params)
  assert jax.tree.structure(s1) == jax.tree.structure(s2)
  g = {"w": jnp.array([30.0, -40.0, 0.0, 0.0])}  # global norm 50
  u1, _ = make_optimizer(clipped).update(g, s1, params)
  ref, _ = optax.adam(clipped.learning_rate, eps=clipped.adam_eps).update(
      {"w": g["w"] * (0.5 / 50.0)}, optax.adam(1.0).init(params), params)
  np.testing.assert_allclose(u1["w"], ref["w"], rtol=1e-6)
  u2, _ = make_optimizer(unclipped).update(g, s2, params)
  ref2, _ = optax.adam(unclipped.learning_rate, eps=unclipped.adam_eps).update(
      g, optax.adam(1.0).init(params), params)
  np.testing.assert_allclose(u2["w"], ref2["w"], rtol=1e-6)


def test_config_defaults_and_errors():
  assert GLOBAL_PPO.entropy_coef == 1e-3 and LOCAL_PPO.entropy_coef == 1e-2
  assert (GLOBAL_PPO.clip_eps, GLOBAL_PPO.epochs, GLOBAL_PPO.gamma, GLOBAL_PPO.gae_lambda,
          GLOBAL_PPO.value_coef, GLOBAL_PPO.max_grad_norm, GLOBAL_PPO.learning_rate) == (
              0.2, 4, 0.99, 0.95, 0.5, 0.5, 2.5e-4)
  with pytest.raises(ValueError, match="PPOConfig.clip_eps"):
    PPOConfig(clip_eps=0.0)
  with pytest.raises(ValueError, match="PPOConfig.max_grad_norm"):
    PPOConfig(max_grad_norm=-1.0)
  graphdef, params = nnx.split(MLP(4, 3, rngs=nnx.Rngs(0)))
  tx = make_optimizer(LOCAL_PPO)
  b = Batch(obs=np.zeros((6, 4), np.float32), action=np.zeros(6, np.int32),
            logp=np.zeros(6, np.float32), value=np.zeros(6, np.float32),
            advantage=np.zeros(6, np.float32), returns=np.zeros(6, np.float32))
  with pytest.raises(ValueError, match="minibatches"):
    ppo_update(params, tx.init(params), b, jax.random.key(0), graphdef, LOCAL_PPO, tx)
