"""The navigator's policies: input builders against numpy references, shapes, vmap, the
policy_fn contract, FLOPs per call."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore.nav import policies as P


def _pool_reference(x, grid):
  """PyTorch adaptive_max_pool2d's bins, by explicit loops."""
  m = x.shape[0]
  out = np.zeros((grid, grid) + x.shape[2:], x.dtype)
  for i in range(grid):
    r0, r1 = math.floor(i * m / grid), math.ceil((i + 1) * m / grid)
    for j in range(grid):
      c0, c1 = math.floor(j * m / grid), math.ceil((j + 1) * m / grid)
      out[i, j] = x[r0:r1, c0:c1].max(axis=(0, 1))
  return out


def _input_reference(gmap, visited, cell, grid):
  m = gmap.shape[0]
  r, c = np.clip(cell, 0, m - 1)
  pos = np.zeros((m, m), np.uint8)
  pos[r, c] = 255
  full = np.concatenate([gmap, pos[..., None], visited[..., None].astype(np.uint8) * 255], -1)
  pooled = _pool_reference(full, grid)
  pad = np.zeros((m + 2 * grid, m + 2 * grid, 4), np.uint8)
  pad[grid:grid + m, grid:grid + m] = full
  r0, c0 = r - grid // 2 + grid, c - grid // 2 + grid
  crop = pad[r0:r0 + grid, c0:c0 + grid]
  return np.concatenate([pooled, crop], -1)


@pytest.mark.parametrize("m,grid,cell", [(37, 8, (18, 18)), (37, 16, (2, 35)),
                                         (40, 8, (39, 0)), (33, 32, (-3, 50))])
def test_global_policy_input_matches_numpy(m, grid, cell):
  rng = np.random.default_rng(m + grid)
  gmap = rng.integers(0, 256, (m, m, 2)).astype(np.uint8)
  gmap[rng.random((m, m)) < 0.5] = 0  # unknown areas, so the max is not always 255-ish
  visited = rng.random((m, m)) < 0.05
  fn = jax.jit(P.global_policy_input, static_argnums=3)
  got = np.asarray(fn(gmap, visited, np.asarray(cell, np.int32), grid))
  assert got.shape == (grid, grid, 8) and got.dtype == np.uint8
  np.testing.assert_array_equal(got, _input_reference(gmap, visited, np.asarray(cell), grid))


def test_global_policy_input_float_map_and_errors():
  rng = np.random.default_rng(0)
  p = rng.random((21, 21, 2)).astype(np.float32)
  visited = np.zeros((21, 21), bool)
  cell = np.array([10, 10], np.int32)
  got = P.global_policy_input(jnp.asarray(p), visited, cell, 7)
  want = P.global_policy_input(np.round(p * 255).astype(np.uint8), visited, cell, 7)
  np.testing.assert_array_equal(got, want)
  with pytest.raises(ValueError, match="grid G=30"):
    P.global_policy_input(p, visited, cell, 30)
  with pytest.raises(ValueError, match="visited"):
    P.global_policy_input(p, visited[:5], cell, 7)


def test_pool_bins_and_goal_cell():
  start, end = P.pool_bins(961, 240)
  assert start[0] == 0 and end[-1] == 961 and (end - start).max() == 5
  assert np.all(start[1:] <= end[:-1])  # the bins cover every cell
  a = np.arange(240 * 240)
  cells = np.asarray(P.goal_cell(a, 961, 240))
  i, j = a // 240, a % 240
  assert np.all((start[i] <= cells[:, 0]) & (cells[:, 0] < end[i]))
  assert np.all((start[j] <= cells[:, 1]) & (cells[:, 1] < end[j]))
  # Hand values: goal (row 1, col 2) of a 4x4 grid over 9 cells: centres floor(1.5 * 2.25) = 3,
  # floor(2.5 * 2.25) = 5.
  np.testing.assert_array_equal(P.goal_cell(jnp.int32(1 * 4 + 2), 9, 4), [3, 5])


GRID = 16


# "rbg" keys: XLA on the CPU compiles an init of threefry draws several times slower.
@pytest.fixture(scope="module")
def global_model():
  return P.init_policy(lambda r: P.GlobalPolicy(P.GlobalPolicyConfig(grid=GRID), rngs=r),
                       jax.random.key(0, impl="rbg"))


@pytest.fixture(scope="module")
def local_model():
  return P.init_policy(lambda r: P.LocalPolicy(P.LocalPolicyConfig(), rngs=r),
                       jax.random.key(0, impl="rbg"))


def test_global_policy_shapes_and_vmap(global_model):
  graphdef, params = global_model
  obs = jax.random.randint(jax.random.key(1), (3, 2, GRID, GRID, 8), 0, 256).astype(jnp.uint8)

  @jax.jit
  def run(params, obs):
    apply = lambda o: nnx.merge(graphdef, params)(o)
    batched = apply(obs)
    mapped = jax.vmap(apply)(obs[:, 0])
    # d(first goal logit)/d(input): reaches the far corner through the global context.
    grad = jax.grad(lambda o: apply(o)[0][0])(obs[0, 0].astype(jnp.float32) / 255.0)
    return batched, mapped, grad

  (logits, value), (vl, vv), grad = run(params, obs)
  assert logits.shape == (3, 2, GRID * GRID) and value.shape == (3, 2)
  np.testing.assert_allclose(vl, logits[:, 0], rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(vv, value[:, 0], rtol=1e-4, atol=1e-5)
  # Near-uniform goals at initialisation (head scale 0.01), but not constant.
  assert float(jnp.std(logits)) > 0 and float(jnp.max(jnp.abs(logits))) < 1.0
  assert float(jnp.abs(grad[-4:, -4:]).sum()) > 0


def test_global_policy_config_errors():
  with pytest.raises(ValueError, match="multiple of"):
    P.GlobalPolicyConfig(grid=20)
  with pytest.raises(ValueError, match="equal length"):
    P.GlobalPolicyConfig(grid=16, features=(8, 8), decoder=(8,))


def test_global_policy_rejects_wrong_grid(global_model):
  graphdef, params = global_model
  with pytest.raises(ValueError, match="16, 16, 8"):
    jax.eval_shape(nnx.merge(graphdef, params), jax.ShapeDtypeStruct((32, 32, 8), jnp.uint8))


def test_local_policy_input_matches_numpy():
  rng = np.random.default_rng(3)
  cfg = P.LocalPolicyConfig(view_size=64)
  rgb = rng.integers(0, 256, (128, 128, 3)).astype(np.uint8)
  depth = rng.uniform(0.0, 12.0, (128, 128)).astype(np.float32)
  depth[rng.random((128, 128)) < 0.1] = 0.0
  obs = jax.jit(P.local_policy_input, static_argnums=4)(
      rgb, depth, np.array([0.7, -0.3], np.float32), np.int32(4), cfg)
  d = np.where(depth > 0, np.minimum(depth, 10.0), 10.0) * 25.5
  x = np.concatenate([rgb.astype(np.float64), d[..., None]], -1)
  want = x.reshape(64, 2, 64, 2, 4).mean(axis=(1, 3))
  assert obs["view"].shape == (64, 64, 4) and obs["view"].dtype == np.uint8
  assert np.abs(np.asarray(obs["view"], np.float64) - want).max() <= 0.5 + 1e-3
  np.testing.assert_allclose(obs["goal"], [0.7, -0.3])
  assert int(obs["time"]) == 4


def test_goal_buckets_hand_values():
  cfg = P.LocalPolicyConfig(distance_bins=4, min_distance=0.1, max_distance=10.0,
                            angle_bins=4, time_bins=30)
  # Edges geomspace(0.1, 10, 3) = 0.1, 1, 10.
  goal = jnp.array([[0.05, 0.0], [0.5, math.pi / 2 + 0.1], [1.0, -math.pi + 0.01],
                    [50.0, 3 * math.pi / 2 + 0.1]])
  time = jnp.array([0, 7, 29, 40])
  dist, angle, tbin = P.goal_buckets(goal, time, cfg)
  np.testing.assert_array_equal(dist, [0, 1, 2, 3])
  # Bins of 90 deg from -180: 0 -> bin 2, 100 deg -> 3, -179 deg -> 0, 270+6 deg = -84 -> 1.
  np.testing.assert_array_equal(angle, [2, 3, 0, 1])
  np.testing.assert_array_equal(tbin, [0, 7, 29, 29])


def _local_obs(key, shape, size=64):
  k1, k2, k3 = jax.random.split(key, 3)
  return dict(view=jax.random.randint(k1, shape + (size, size, 4), 0, 256).astype(jnp.uint8),
              goal=jax.random.uniform(k2, shape + (2,), minval=-3.0, maxval=3.0),
              time=jax.random.randint(k3, shape, 0, 25))


def test_local_policy_shapes_and_vmap(local_model):
  graphdef, params = local_model
  obs = _local_obs(jax.random.key(0), (5, 2))

  @jax.jit
  def run(params, obs):
    apply = lambda o: nnx.merge(graphdef, params)(o)
    return apply(obs), jax.vmap(apply)(jax.tree.map(lambda x: x[:, 1], obs))

  (logits, value), (vl, vv) = run(params, obs)
  assert logits.shape == (5, 2, 3) and value.shape == (5, 2)
  np.testing.assert_allclose(vl, logits[:, 1], rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(vv, value[:, 1], rtol=1e-4, atol=1e-5)
  assert len(P.LOCAL_ACTIONS) == 3
  # bfloat16 activations: same parameters, float32 outputs close to the float32 ones.
  bf16 = P.LocalPolicyConfig(compute_dtype="bfloat16")
  graphdef16, _ = nnx.split(nnx.eval_shape(lambda: P.LocalPolicy(bf16, rngs=nnx.Rngs(0))))
  l16, v16 = jax.jit(lambda s, o: nnx.merge(graphdef16, s)(o))(params, obs)
  assert l16.dtype == jnp.float32 and v16.dtype == jnp.float32
  np.testing.assert_allclose(l16, logits, atol=0.05)
  np.testing.assert_allclose(v16, value, atol=0.1 * float(jnp.abs(value).max()) + 0.05)
  with pytest.raises(ValueError, match="obs\\['view'\\]"):
    jax.eval_shape(nnx.merge(graphdef, params), dict(obs, view=obs["view"][..., :32, :32, :]))


def test_policy_fn_contract(local_model):
  graphdef, params = local_model
  # Large logits so sampling is visibly non-uniform: scale the policy head (a copy).
  params = jax.tree.map(lambda x: x, params)
  params["policy"]["kernel"] = params["policy"]["kernel"] * 300.0
  obs = _local_obs(jax.random.key(1), (16,))
  keys = jax.random.split(jax.random.key(2), 16)
  state = jax.vmap(lambda _: P.init_policy_state())(jnp.arange(16))

  @jax.jit
  def run(params, state, obs, keys):
    fn = P.make_policy_fn(graphdef, params)
    greedy = P.make_policy_fn(graphdef, params, deterministic=True)
    one = jax.tree.map(lambda x: x[0], obs)
    draws, _ = jax.vmap(lambda k: fn(P.init_policy_state(), one, k))(
        jax.random.split(jax.random.key(3), 4000))
    return (jax.vmap(fn)(state, obs, keys), jax.vmap(greedy)(state, obs, keys)[0], draws,
            nnx.merge(graphdef, params)(obs))

  (action, new), a_det, draws, (logits, value) = run(params, state, obs, keys)
  assert action.shape == (16,) and action.dtype == jnp.int32
  assert new.logp.shape == (16,) and new.value.shape == (16,)
  logp_all = jax.nn.log_softmax(logits)
  np.testing.assert_allclose(new.logp, logp_all[jnp.arange(16), action], rtol=1e-5,
                             atol=1e-5)
  np.testing.assert_allclose(new.value, value, rtol=1e-5, atol=1e-6)
  np.testing.assert_array_equal(a_det, jnp.argmax(logits, -1))
  # Sampling follows the softmax: one env, many keys.
  freq = np.bincount(np.asarray(draws), minlength=3) / 4000
  np.testing.assert_allclose(freq, np.exp(logp_all[0]), atol=0.03)


def test_global_policy_fn_goal(global_model):
  graphdef, params = global_model
  grid = GRID
  gmap = np.zeros((33, 33, 2), np.uint8)

  @jax.jit
  def run(params, gmap, key):
    obs = P.global_policy_input(gmap, jnp.zeros((33, 33), bool), jnp.array([16, 16]), grid)
    return P.make_policy_fn(graphdef, params)(P.init_policy_state(), obs, key)

  action, state = run(params, gmap, jax.random.key(0))
  assert action.shape == () and 0 <= int(action) < grid * grid
  assert state.logp.shape == () and float(state.logp) < 0
  assert P.goal_cell(action, 33, grid).shape == (2,)


def test_flops_per_call():
  """The docstring's FLOPs per call (XLA's count of the lowered forward, batch 1)."""
  def flops(model, obs):
    graphdef, params = nnx.split(model)
    lowered = jax.jit(lambda s, o: nnx.merge(graphdef, s)(o)).lower(params, obs)
    return lowered.cost_analysis()["flops"]

  # Shapes only: the models are built under eval_shape (no initialisation is run).
  g = flops(nnx.eval_shape(lambda: P.GlobalPolicy(P.GlobalPolicyConfig(), rngs=nnx.Rngs(0))),
            jax.ShapeDtypeStruct((1, 240, 240, 8), jnp.uint8))
  local = flops(nnx.eval_shape(lambda: P.LocalPolicy(P.LocalPolicyConfig(), rngs=nnx.Rngs(0))),
                dict(view=jax.ShapeDtypeStruct((1, 64, 64, 4), jnp.uint8),
                     goal=jax.ShapeDtypeStruct((1, 2), jnp.float32),
                     time=jax.ShapeDtypeStruct((1,), jnp.int32)))
  assert 1.5e8 < g < 1.8e8, g         # docstring: 1.6e8
  assert 6.5e6 < local < 7.8e6, local  # docstring: 7.1e6
