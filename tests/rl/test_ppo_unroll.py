"""PPOConfig.unroll (rl/ppo.py): the unrolled update is the rolled one, number for number."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.nav import policies
from jaxplore.rl import ppo


def test_unrolled_update_equals_the_rolled_one():
  cfg = policies.LocalPolicyConfig(view_size=36, hidden=16, embed_dim=4, angle_bins=9,
                                   distance_bins=4, time_bins=2)
  graph, params = policies.init_policy(lambda r: policies.LocalPolicy(cfg, rngs=r),
                                       jax.random.key(0))
  n = 8
  k = jax.random.split(jax.random.key(1), 4)
  batch = ppo.Batch(
      obs=dict(view=jax.random.randint(k[0], (n, 36, 36, 4), 0, 256).astype(jnp.uint8),
               goal=jax.random.uniform(k[1], (n, 2), minval=-3.0, maxval=3.0),
               time=jnp.arange(n, dtype=jnp.int32) % 2),
      action=jnp.arange(n, dtype=jnp.int32) % 3, logp=jnp.full((n,), -1.1),
      value=jnp.zeros(n), advantage=jax.random.normal(k[2], (n,)),
      returns=jax.random.normal(k[3], (n,)))
  out = []
  for unroll in (False, True):
    pcfg = ppo.PPOConfig(epochs=2, minibatches=2, unroll=unroll, learning_rate=1e-2)
    tx = ppo.make_optimizer(pcfg)
    p, _, m = ppo.ppo_update(params, tx.init(params), batch, jax.random.key(2), graph, pcfg,
                             tx)
    out.append((jax.tree.leaves(p), m))
  for a, b in zip(out[0][0], out[1][0]):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
  moved = any(not np.allclose(np.asarray(a), np.asarray(b))
              for a, b in zip(out[0][0], jax.tree.leaves(params)))
  assert moved
  np.testing.assert_allclose(float(out[0][1]["loss"]), float(out[1][1]["loss"]), rtol=1e-4)
