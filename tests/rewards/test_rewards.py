"""The exploration rewards (jaxplore/rewards) on hand-made sequences, under jit and vmap.

Expected values are computed by hand in the comments (coverage, anticipation, counts, the
DME pseudo-count formula) or from the full-map metric they must equal (incremental
anticipation vs `metrics.map_quality` on whole maps). Every batched step runs as
jax.jit(jax.vmap(step)) and is checked not to recompile across steps. Small shapes: 24 x 24
views, 16 x 16 encoder inputs, 8 x 8 density images.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore import rewards
from jaxplore.mapping import metrics, registration
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.rewards import (anticipation, base, counts, curiosity, encoders, impact_dme,
                              pixelcnn)

H = 24                                                     # view side, pixels
ENC = {"input_size": 16, "channels": 8, "num_convs": 2}    # phi: 4 x 4 x 8 = 128 features
DENSITY = {"image_size": 8, "hidden": 8, "out_hidden": 8, "gated_blocks": 1}
CONFIGS = {
    "coverage": None,
    "anticipation": None,   # built per test (small maps)
    "curiosity": {"encoder": ENC, "hidden": 32, "learning_rate": 1e-3},
    "impact_grid": {"encoder": ENC},
    # lr 1e-2 (FoI: 1e-3): the tiny test model fits a view within ~40 steps.
    "impact_dme": {"encoder": ENC, "density": DENSITY, "learning_rate": 1e-2},
    "novelty": None,
}
_JITTED = {}


def batched(reward: base.Reward):
  """(init, step) of `reward` as jit(vmap(.)), cached per reward name and config (frozen,
  hashable), so tests that share a config share the compiled programs."""
  key = (reward.name, reward.config)
  if key not in _JITTED:
    _JITTED[key] = (jax.jit(jax.vmap(reward.init, in_axes=(None, 0, 0))),
                    jax.jit(jax.vmap(reward.step, in_axes=(None, 0, 0))))
  return _JITTED[key]


_LEARNERS = {}


def learner(reward: base.Reward):
  """reward.init_learner(key 0), cached per config (each call compiles its own init)."""
  key = (reward.name, reward.config)
  if key not in _LEARNERS:
    _LEARNERS[key] = reward.init_learner(jax.random.key(0))
  return _LEARNERS[key]


def image(seed: int) -> np.ndarray:
  return np.random.default_rng(seed).integers(0, 256, (H, H, 3), dtype=np.uint8)


def views(rgbs, poses=None, actions=None) -> base.Transition:
  """A [B] batch of transitions of views (depth 2 m everywhere) and poses / actions."""
  b = len(rgbs)
  poses = np.zeros((b, 3)) if poses is None else np.asarray(poses)
  actions = np.zeros(b) if actions is None else np.asarray(actions)
  return base.Transition(rgb=jnp.asarray(np.stack(rgbs), jnp.uint8),
                         depth=jnp.full((b, H, H), 2.0, jnp.float32),
                         pose=jnp.asarray(poses, jnp.float32),
                         action=jnp.asarray(actions, jnp.int32))


_gt_window = jax.jit(anticipation.gt_window, static_argnums=(3, 4))
_acc_m2 = jax.jit(lambda pred, gt: metrics.map_quality(pred, gt)["acc_m2"])


def keys(b: int):
  return jax.random.split(jax.random.key(1), b)


# ------------------------------------------------------------------------------------------
# Registry and validation.


def test_registry_names_configs_and_errors():
  assert rewards.NAMES == ("coverage", "anticipation", "curiosity", "impact_grid",
                           "impact_dme", "novelty")
  with pytest.raises(ValueError, match="unknown reward 'ice'.*coverage.*novelty"):
    rewards.make_reward("ice")
  r = rewards.make_reward("impact_grid", {"distance": "mean_abs", "encoder": {"input_size": 16}})
  assert r.name == "impact_grid" and r.config.distance == "mean_abs"
  assert r.config.encoder.input_size == 16 and r.config.encoder.channels == 32
  assert rewards.make_reward("coverage").config == rewards.config_class("coverage")()
  with pytest.raises(ValueError, match="unknown config keys \\['scale'\\]"):
    rewards.make_reward("coverage", {"scale": 2.0})
  with pytest.raises(ValueError, match="distance"):
    rewards.make_reward("impact_dme", {"distance": "l1"})
  with pytest.raises(ValueError, match="must be None, a CoverageConfig"):
    rewards.make_reward("coverage", 3)
  with pytest.raises(ValueError, match="window"):
    rewards.make_reward("anticipation", {"window": 10_000})
  with pytest.raises(ValueError, match="needs Transition fields \\['explored', 'occupancy'\\]"):
    r = rewards.make_reward("coverage")
    r.step((), r.init((), None, base.Transition(explored=jnp.zeros((4, 4), bool),
                                                 occupancy=jnp.ones((4, 4), jnp.uint8))),
           base.Transition())


# ------------------------------------------------------------------------------------------
# Coverage.


def test_coverage_hand_computed():
  occ = np.ones((6, 6), np.uint8)
  occ[0] = 0          # row 0 is outside the apartment: never counted
  occ[3, 3] = 2       # an obstacle cell counts as seen area too
  e0 = np.zeros((2, 6, 6), bool)
  e0[0, 0, 0] = e0[0, 1, 1] = e0[0, 1, 2] = True            # env 0: 2 inside cells
  e1 = e0.copy()
  e1[0, 0, 1] = e1[0, 2, 2] = e1[0, 3, 3] = e1[0, 4, 4] = True   # +3 inside, +1 outside
  e1[1] = True                                             # env 1: all 30 inside cells
  seq = [e0, e1, e1]
  want_cells = [[3, 30], [0, 0]]
  for unit, per_cell in (("m2", 0.0025), ("cells", 1.0)):
    r = rewards.make_reward("coverage", {"unit": unit})
    init, step = batched(r)
    tr = lambda e: base.Transition(explored=jnp.asarray(e),
                                   occupancy=jnp.asarray(np.stack([occ, occ])))
    state = init((), keys(2), tr(seq[0]))
    np.testing.assert_array_equal(state.seen_cells, [2, 0])
    for e, want in zip(seq[1:], want_cells):
      rew, state, m = step((), state, tr(e))
      np.testing.assert_allclose(rew, np.array(want) * per_cell, rtol=1e-6)
    np.testing.assert_allclose(m["coverage/area_seen_m2"], [5 * 0.0025, 30 * 0.0025],
                               rtol=1e-6)
    assert step._cache_size() == 1


# ------------------------------------------------------------------------------------------
# Anticipation.


def test_gt_window_equals_the_full_gt_map():
  rng = np.random.default_rng(0)
  occ = jnp.asarray(rng.integers(0, 3, (40, 40)), jnp.uint8)
  cfg = registration.GlobalMapConfig(size=41)
  w = 9
  starts = [(0, 0), (32, 32), (5, 17), (-3, 50)]  # corners, middle, and clipped
  for seed, start in enumerate(starts):
    pose = jnp.asarray([1.0 + 0.1 * seed, 0.9, 0.7 * seed - 1.0], jnp.float32)
    full = jax.jit(registration.gt_occupancy_to_global, static_argnums=2)(occ, pose, cfg)
    got = _gt_window(occ, pose, jnp.asarray(start), w, cfg)
    r, c = np.clip(start, 0, 41 - w)
    np.testing.assert_array_equal(got, full[r:r + w, c:c + w])


def _aligned_scene():
  """11 x 11 scene whose grid IS the global map (start at the centre cell's centre, yaw 0)."""
  occ = np.ones((11, 11), np.uint8)
  occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = 0     # outside ring
  occ[5, 5] = occ[5, 6] = 2                                # obstacles
  start_pose = np.array([5 * 0.05 + 0.025, 5 * 0.05 + 0.025, 0.0], np.float32)
  return occ, start_pose


def test_anticipation_hand_computed():
  occ, start_pose = _aligned_scene()
  gcfg = registration.GlobalMapConfig(size=11, storage="float32")
  r = rewards.make_reward("anticipation", {"global_map": gcfg, "window": 5})
  np.testing.assert_array_equal(
      _gt_window(jnp.asarray(occ), jnp.asarray(start_pose), jnp.array([3, 3]), 5, gcfg),
      occ[3:8, 3:8])
  m0 = np.zeros((11, 11, 2), np.float32)
  m1 = m0.copy()
  m1[4, 4] = (0.0, 1.0)    # known free on GT free: +1
  m1[5, 5] = (1.0, 1.0)    # known obstacle on GT obstacle: +1
  m1[5, 6] = (0.0, 1.0)    # free on an obstacle: wrong
  m1[6, 6] = (0.0, 0.4)    # not known: nothing
  m1[7, 7] = (0.8, 1.0)    # obstacle on free: wrong            -> step 1: +2 cells
  m2 = m1.copy()
  m2[1, 1] = (0.0, 1.0)    # +1
  m2[0, 0] = (0.0, 1.0)    # outside the apartment: nothing
  m2[0, 2] = (1.0, 1.0)    # outside: nothing
  m2[4, 4] = (0.9, 1.0)    # was right, now wrong: -1
  m2[3, 3] = (0.0, 1.0)    # +1                                 -> step 2: +1 cell
  m3 = m2.copy()
  m3[5, 6] = (1.0, 1.0)    # now right: +1
  m3[7, 7] = (0.8, 0.0)    # wrong -> unknown: nothing          -> step 3: +1 cell
  maps, starts = [m0, m1, m2, m3], [(3, 3), (0, 0), (3, 3)]
  # Env 1 replays env 0's steps backwards in time (the rewards change sign).
  want = [[2, -1], [1, -1], [1, -2]]
  order = [[0, 1, 2, 3], [3, 2, 1, 0]]
  init, step = batched(r)
  both = lambda x: jnp.asarray(np.stack([x, x]))
  first = base.Transition(occupancy=both(occ), start_pose_world=both(start_pose))
  state = init((), keys(2), first)
  for t in range(3):
    back_start = starts[2 - t]
    tr = base.Transition(
        occupancy=both(occ), start_pose_world=both(start_pose),
        map_prev=jnp.asarray(np.stack([maps[order[0][t]], maps[order[1][t]]])),
        map=jnp.asarray(np.stack([maps[order[0][t + 1]], maps[order[1][t + 1]]])),
        window_start=jnp.asarray([starts[t], back_start], jnp.int32))
    rew, state, m = step((), state, tr)
    np.testing.assert_allclose(rew, np.array(want[t]) * 0.0025, rtol=1e-6, atol=1e-9)
  np.testing.assert_allclose(state.acc_gain_m2, [4 * 0.0025, -4 * 0.0025], rtol=1e-6)
  full = [float(_acc_m2(jnp.asarray(x), jnp.asarray(occ))) for x in maps]
  assert full[3] - full[0] == pytest.approx(4 * 0.0025)
  assert step._cache_size() == 1


@pytest.mark.parametrize("storage", ["uint8", "obst4_expl4"])
def test_anticipation_incremental_equals_full_map_difference(storage):
  rng = np.random.default_rng(1)
  b, m, g = 6, 31, 30
  lcfg = LocalMapConfig(size=5)
  gcfg = registration.GlobalMapConfig(size=m, storage=storage)
  w = registration.window_size(lcfg)
  r = rewards.make_reward("anticipation", {"global_map": gcfg, "window": w})
  occ = jnp.asarray(rng.integers(0, 3, (b, g, g)), jnp.uint8)
  start_pose = jnp.asarray(np.c_[rng.uniform(0.5, 1.0, (b, 2)), rng.uniform(-3, 3, b)],
                           jnp.float32)
  # A random, partly explored map, one random local map registered at a random pose (some
  # near the map's edge, where the window is clipped).
  seen = rng.uniform(0, 1, (b, m, m)) > 0.8      # the rest never written: (0, 0)
  p_prev = jnp.asarray(np.stack([rng.uniform(0, 1, (b, m, m)) * seen, seen], -1), jnp.float32)
  local = jnp.asarray(rng.uniform(0, 1, (b, 5, 5, 2)) > 0.3, jnp.float32)
  pose = jnp.asarray(np.c_[rng.uniform(-0.75, 0.75, (b, 2)), rng.uniform(-3, 3, b)],
                     jnp.float32)

  @jax.jit
  @jax.vmap
  def setup(p_prev, local, pose, occ, start_pose):
    map_prev = registration.encode_map(p_prev, storage)
    new_map = registration.register_local_map(map_prev, local, pose, lcfg, gcfg)
    gt = registration.gt_occupancy_to_global(occ, start_pose, gcfg)
    full = (metrics.map_quality(new_map, gt)["acc_m2"]
            - metrics.map_quality(map_prev, gt)["acc_m2"])
    tr = base.Transition(occupancy=occ, start_pose_world=start_pose, map_prev=map_prev,
                         map=new_map, window_start=registration.window_start(pose, lcfg, gcfg))
    return tr, full

  tr, full = setup(p_prev, local, pose, occ, start_pose)
  init, step = batched(r)
  rew, _, _ = step((), init((), keys(b), tr), tr)
  assert np.sum(np.abs(np.asarray(full)) > 0.01) >= b // 2   # the maps did change
  np.testing.assert_array_equal(np.round(np.asarray(rew) / 0.0025),
                                np.round(np.asarray(full) / 0.0025))
  np.testing.assert_allclose(rew, full, atol=1e-4)


# ------------------------------------------------------------------------------------------
# Curiosity.


def _curiosity_models(r: base.Reward, params):
  graphdef = nnx.graphdef(nnx.eval_shape(
      lambda: curiosity.CuriosityModels(r.config, rngs=nnx.Rngs(0))))
  return nnx.merge(graphdef, params)


def test_curiosity_reward_is_the_forward_error():
  r = rewards.make_reward("curiosity", CONFIGS["curiosity"])
  params, _ = learner(r)
  init, step = batched(r)
  state = init(params, keys(2), views([image(0), image(1)]))
  tr = views([image(2), image(1)], actions=[0, 2])
  rew, state2, m = step(params, state, tr)
  enc = r.config.encoder

  @jax.jit
  def forward_error(params, a, b, act):   # by hand from the models: ||f(phi(a), act) - phi(b)||²
    models = _curiosity_models(r, params)
    x = lambda im: encoders.preprocess(im, jnp.full((H, H), 2.0), enc)
    pred = models.forward(models.encoder(x(a)), act)
    return jnp.sum((pred - models.encoder(x(b))) ** 2)

  for i, (a, b, act) in enumerate([(image(0), image(2), 0), (image(1), image(1), 2)]):
    err = float(forward_error(params, jnp.asarray(a), jnp.asarray(b), jnp.int32(act)))
    assert float(rew[i]) == pytest.approx(0.01 / 2 * err, rel=1e-4)
    assert float(m["curiosity/forward_error"][i]) == pytest.approx(err, rel=1e-4)
  # The code's variant: 0.5 * mean over the D features instead of eta / 2 * sum.
  r_mean = rewards.make_reward("curiosity", {**CONFIGS["curiosity"], "reduction": "mean",
                                             "eta": 1.0})
  _, step_mean = batched(r_mean)
  rew_mean, _, _ = step_mean(params, state, tr)
  d = enc.feature_size
  np.testing.assert_allclose(rew_mean, np.asarray(rew) / 0.01 / d, rtol=1e-4)
  np.testing.assert_array_equal(state2.prev_x[0], encoders.preprocess(
      jnp.asarray(image(2)), jnp.full((H, H), 2.0), enc))


def test_curiosity_update_lowers_the_forward_loss():
  r = rewards.make_reward("curiosity", CONFIGS["curiosity"])
  params, opt_state = learner(r)
  rng = np.random.default_rng(3)
  t, b, s = 4, 4, ENC["input_size"]
  frames = jnp.asarray(rng.integers(0, 256, (t + 1, b, s, s, 4)), jnp.uint8)
  actions = jnp.asarray(rng.integers(0, 3, (t, b)), jnp.int32)
  valid = np.ones((t, b), bool)
  valid[2, 1] = False                          # a pair across an episode reset
  batch = curiosity.make_batch(frames, actions, jnp.asarray(valid))
  assert batch.x.shape == (t * b, s, s, 4) and float(batch.mask.sum()) == t * b - 1
  np.testing.assert_array_equal(batch.next_x[b], frames[2, 0])
  update = jax.jit(r.update)
  losses = []
  for _ in range(8):
    params, opt_state, m = update(params, opt_state, batch)
    losses.append(float(m["curiosity/forward_loss"]))
  assert update._cache_size() == 1
  assert np.all(np.isfinite(losses)) and np.all(np.diff(losses) < 0), losses
  assert losses[-1] < 0.8 * losses[0], losses
  # No-op actions (no inverse label) and an all-zero mask: finite, nothing learnt from NaN.
  edge = batch.replace(action=jnp.full_like(batch.action, 7), mask=jnp.zeros_like(batch.mask))
  params, opt_state, m = update(params, opt_state, edge)
  assert update._cache_size() == 1
  assert all(np.isfinite(float(v)) for v in m.values())
  assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))
  with pytest.raises(ValueError, match="CuriosityBatch"):
    r.update(params, opt_state, {"x": frames})


# ------------------------------------------------------------------------------------------
# Visit counts: impact (grid) and novelty.

# Poses (x, y) after each step; the start is (0, 0). 25 cm cells (row, col) =
# (floor(y / .25 + .5), floor(x / .25 + .5)): (0,0) (0,1) (0,0) (0,-1) (0,1) -> N = 2 1 3 1 2.
# 50 cm cells: (0,0) (0,1) (0,0) (0,0) (0,1) -> N = 2 1 3 4 2.
POSES = [(0.10, 0.0), (0.30, 0.0), (0.05, 0.12), (-0.20, 0.0), (0.37, -0.1)]
N_GRID = [2, 1, 3, 1, 2]
N_NOVELTY = [2, 1, 3, 4, 2]


def test_impact_grid_counts_and_formula():
  a, b = image(10), image(11)
  seq = [a, a, b, a, b, b]        # impact 0, d, d, d, 0 (d = |phi(a) - phi(b)|)
  for distance, power in (("l2", 0.5), ("mean_abs", 1.0)):
    r = rewards.make_reward("impact_grid", {"encoder": ENC, "distance": distance,
                                            "count_power": power})
    params, _ = learner(r)
    graphdef = nnx.graphdef(nnx.eval_shape(
        lambda: encoders.Encoder(r.config.encoder, rngs=nnx.Rngs(0))))
    phi = jax.jit(lambda im: nnx.merge(graphdef, params)(
        encoders.preprocess(im, jnp.full((H, H), 2.0), r.config.encoder)))
    d = float(encoders.feature_distance(phi(jnp.asarray(a)), phi(jnp.asarray(b)), distance))
    assert d > 0
    want_impact = [0.0, d, d, d, 0.0]
    init, step = batched(r)
    # Env 1 walks the same poses with the same views: both envs must agree.
    state = init(params, keys(2), views([seq[0]] * 2))
    for t in range(5):
      rew, state, m = step(params, state, views([seq[t + 1]] * 2, [POSES[t] + (0.0,)] * 2))
      np.testing.assert_array_equal(m["impact_grid/visit_count"], [N_GRID[t]] * 2)
      np.testing.assert_allclose(m["impact_grid/impact"], [want_impact[t]] * 2, rtol=1e-5,
                                 atol=1e-7)
      np.testing.assert_allclose(rew, [want_impact[t] / N_GRID[t] ** power] * 2, rtol=1e-5,
                                 atol=1e-7)
    assert step._cache_size() == 1


def test_feature_distance_by_hand():
  a, b = jnp.array([1.0, 2.0, 0.0]), jnp.array([4.0, -2.0, 0.0])   # diff (3, -4, 0)
  assert float(encoders.feature_distance(a, b, "l2")) == pytest.approx(5.0)
  assert float(encoders.feature_distance(a, b, "mean_abs")) == pytest.approx(7.0 / 3.0)
  assert float(encoders.feature_distance(a, a, "l2")) == 0.0
  g = jax.grad(lambda x: encoders.feature_distance(x, a, "l2"))(a)
  assert np.all(np.isfinite(g))


def test_novelty_counts():
  r = rewards.make_reward("novelty")
  init, step = batched(r)
  state = init((), keys(2), views([image(0)] * 2))
  for t in range(5):
    # Env 0 walks POSES; env 1 stays on its start cell: N = t + 2.
    rew, state, m = step((), state, views([image(0)] * 2, [POSES[t] + (0.0,), (0.0, 0.0, 0.0)]))
    np.testing.assert_array_equal(m["novelty/visit_count"], [N_NOVELTY[t], t + 2])
    np.testing.assert_allclose(rew, 1.0 / np.sqrt([N_NOVELTY[t], t + 2]), rtol=1e-6)
  assert step._cache_size() == 1


def test_visit_memory_ring_and_nonfinite_poses():
  mem = counts.empty(3)
  cell = counts.cell_of(jnp.array([0.3, -0.3]), 0.25)
  np.testing.assert_array_equal(cell, [-1, 1])
  for _ in range(5):
    mem, n = counts.visit(mem, jnp.array([0.3, -0.3]), 0.25)
  assert int(n) == 3                     # the ring keeps the last 3 visits only
  mem, n = counts.visit(mem, jnp.array([jnp.nan, 0.0]), 0.25)
  assert int(n) == 1
  mem, n = counts.visit(mem, jnp.array([jnp.inf, 1.0]), 0.25)
  assert int(n) == 2                     # every non-finite pose shares the reserved cell
  assert int(counts.visits(mem, counts.cell_of(jnp.array([0.3, -0.3]), 0.25))) == 1


# ------------------------------------------------------------------------------------------
# Impact (DME).


def test_pseudo_count_formula_by_hand():
  ln2, ln125 = math.log(2.0), math.log(1.25)
  # c = 0.1, n = 4: z = 0.05 * PG. PG = 20 ln 2 -> e^z - 1 = 1 -> N = 1, scale 1;
  # PG = 20 ln 1.25 -> e^z - 1 = 0.25 -> N = 4, scale 1/2; PG <= 0 -> N = inf, scale 0.
  pg = jnp.array([20 * ln2, 20 * ln125, 0.0, -3.0, 1e6, jnp.nan, jnp.inf], jnp.float32)
  n = jnp.array([4, 4, 4, 4, 4, 4, 4])
  np.testing.assert_allclose(impact_dme.pseudo_count(pg, n)[:2], [1.0, 4.0], rtol=1e-5)
  assert np.all(np.isinf(impact_dme.pseudo_count(pg, n)[2:4]))
  assert float(impact_dme.pseudo_count(pg, n)[4]) == 0.0
  scale = impact_dme.count_scale(pg, n)
  np.testing.assert_allclose(scale, [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0], rtol=1e-5)
  # n = 1 (and n = 0, clipped to 1): z = 0.1 PG; PG = 10 ln 1.25 -> N = 4.
  np.testing.assert_allclose(impact_dme.pseudo_count(10 * ln125, jnp.array([1, 0])), [4, 4],
                             rtol=1e-5)


def test_impact_dme_repeated_view_gains_pseudo_count():
  # With lr 1e-2 the test sees the pseudo-count's whole story in few steps: Adam's momentum
  # first makes the gain of a repeated view grow, then it falls as the model learns the view.
  r = rewards.make_reward("impact_dme", CONFIGS["impact_dme"])
  params, _ = learner(r)
  init, step = batched(r)
  x, y = image(20), image(21)
  state = init(params, keys(2), views([x, y]))
  pgs, counts_ = [], []
  for t in range(48):
    rew, state, m = step(params, state, views([x, y]))
    # Same view as the step before: no impact, so reward 0 whatever the count.
    np.testing.assert_array_equal(rew, [0.0, 0.0])
    pgs.append(np.asarray(m["impact_dme/prediction_gain"]))
    counts_.append(np.asarray(m["impact_dme/pseudo_count"]))
  pgs, counts_ = np.stack(pgs), np.stack(counts_)
  assert np.all(pgs[0] > 0) and np.all(pgs[-8:].mean(0) < pgs.max(0)), pgs
  np.testing.assert_array_equal(state.step, [48, 48])
  # Swapped views: each model meets a view it has never seen.
  rew, state, m = step(params, state, views([y, x]))
  assert np.all(np.asarray(m["impact_dme/prediction_gain"]) > 5 * pgs[-8:].mean(0))
  assert np.all(np.asarray(m["impact_dme/pseudo_count"]) < counts_[-8:].mean(0))
  np.testing.assert_allclose(rew, m["impact_dme/impact"] * m["impact_dme/count_scale"],
                             rtol=1e-6)
  assert np.all(np.asarray(rew) > 0)
  # Each env trained its own density model on its own views.
  den = jax.tree.leaves(state.density)
  assert any(not np.allclose(leaf[0], leaf[1]) for leaf in den)
  # reset keeps the density model, restarts the episode counter.
  state = jax.jit(jax.vmap(r.reset, in_axes=(None, 0, 0)))(params, state, views([x, y]))
  np.testing.assert_array_equal(state.step, [0, 0])
  np.testing.assert_array_equal(state.model_steps, [49, 49])
  assert step._cache_size() == 1


def test_pixelcnn_is_causal():
  cfg = pixelcnn.PixelCNNConfig(image_size=5, num_buckets=4, hidden=16, causal_kernel=3,
                                gated_blocks=2, hidden_kernel=3, out_hidden=16)
  graphdef, shapes = nnx.split(nnx.eval_shape(
      lambda: pixelcnn.GatedPixelCNN(cfg, rngs=nnx.Rngs(0))))
  # nnx's default init (LeCun-normal kernels, zero biases) drawn with numpy: no init program
  # to compile.
  rng = np.random.default_rng(0)
  params = jax.tree.map(
      lambda a: jnp.asarray(rng.normal(0, 1 / math.sqrt(math.prod(a.shape[:-1])), a.shape)
                            if a.ndim >= 2 else np.zeros(a.shape), a.dtype), shapes)
  x = jax.random.uniform(jax.random.key(0), (1, 5, 5, 1))
  # d logits(pixel) / d input: forward mode, 25 tangents (one per input pixel).
  jac = jax.jit(jax.jacfwd(lambda z: nnx.merge(graphdef, params).logits(z)[0].sum(-1)))(x)
  jac = jac[..., 0, :, :, 0]                                  # [5, 5 (output), 5, 5 (input)]
  jac = np.abs(np.asarray(jac)).reshape(25, 25)            # [output pixel, input pixel]
  order = np.arange(25)
  future = order[None, :] >= order[:, None]                 # input at or after the output
  assert np.all(jac[future] == 0.0)
  # It does see the past: the left neighbour and the pixel above (rows < i, any column).
  assert jac[12, 11] > 0 and jac[12, 7] > 0 and jac[12, 9] > 0


def test_impact_dme_state_bytes_per_env():
  r = rewards.make_reward("impact_dme")
  params = jax.eval_shape(r.init_learner, jax.random.key(0))[0]
  first = base.Transition(rgb=jax.ShapeDtypeStruct((128, 128, 3), jnp.uint8),
                          depth=jax.ShapeDtypeStruct((128, 128), jnp.float32))
  state = jax.eval_shape(r.init, params, jax.random.key(0), first)
  n_params = sum(math.prod(x.shape) for x in jax.tree.leaves(state.density))
  assert n_params == 9_696
  assert base.tree_bytes(state) == 118_412          # impact_dme's docstring


# ------------------------------------------------------------------------------------------
# Edge cases: nothing is NaN.


def test_edge_cases_give_finite_rewards():
  black = np.zeros((H, H, 3), np.uint8)
  white = np.full((H, H, 3), 255, np.uint8)
  tr = views([black, white], [(jnp.nan, 0.0, 0.0), (1e12, -1e12, 0.0)], actions=[7, -1])
  tr = tr.replace(depth=jnp.asarray(np.stack([np.full((H, H), np.nan),
                                              np.full((H, H), np.inf)]), jnp.float32))
  for name in ("curiosity", "impact_grid", "impact_dme", "novelty"):
    r = rewards.make_reward(name, CONFIGS[name])
    params, _ = learner(r)
    init, step = batched(r)
    state = init(params, keys(2), tr)
    for _ in range(2):                      # identical frames, then again
      rew, state, m = step(params, state, tr)
      assert np.all(np.isfinite(rew)), name
      assert all(np.all(np.isfinite(v)) for v in m.values()), (name, m)
    assert step._cache_size() == 1, name
  # Coverage / anticipation with nothing seen, a NaN start pose and a window off the map
  # (the hand tests' shapes and configs: their compiled programs are reused).
  gcfg = registration.GlobalMapConfig(size=11, storage="float32")
  ra = rewards.make_reward("anticipation", {"global_map": gcfg, "window": 5})
  tr = base.Transition(occupancy=jnp.ones((2, 11, 11), jnp.uint8),
                       start_pose_world=jnp.full((2, 3), jnp.nan, jnp.float32),
                       map_prev=jnp.zeros((2, 11, 11, 2), jnp.float32),
                       map=jnp.ones((2, 11, 11, 2), jnp.float32),
                       window_start=jnp.array([[-4, 40], [3, 3]], jnp.int32))
  rc = rewards.make_reward("coverage")
  tc = base.Transition(occupancy=jnp.ones((2, 6, 6), jnp.uint8),
                       explored=jnp.zeros((2, 6, 6), bool))
  for r, t in ((ra, tr), (rc, tc)):
    init, step = batched(r)
    rew, _, m = step((), init((), keys(2), t), t)
    np.testing.assert_array_equal(rew, [0.0, 0.0])
    assert all(np.all(np.isfinite(v)) for v in m.values())
