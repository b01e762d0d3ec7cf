"""Registration into the global map, fusion rule, storage, and ground-truth maps."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore import geometry
from jaxplore.mapping import projection, registration as reg

LOCAL = projection.LocalMapConfig(size=5)       # a = 2
G32 = reg.GlobalMapConfig(size=21, storage="float32")   # c = 10
C = G32.centre


def _register(local, pose, gcfg=G32, lcfg=LOCAL, global_map=None):
  if global_map is None:
    global_map = reg.init_global_map(gcfg)
  f = jax.jit(reg.register_local_map, static_argnums=(3, 4))
  return np.asarray(f(global_map, jnp.asarray(local), jnp.asarray(pose, jnp.float32), lcfg,
                      gcfg))


def test_known_cell_lands_where_computed_by_hand():
  local = np.zeros((5, 5, 2), np.float32)
  local[0, 2] = 1.0      # 2 cells ahead
  local[2, 0] = [0.0, 1.0]  # 2 cells left, explored free
  x, y = 0.10, 0.05      # agent on global cell (row c + 1, col c + 2)
  cases = {
      0.0: ((C + 1, C + 4), (C + 3, C + 2)),          # ahead = +x, left = +y
      math.pi / 2: ((C + 3, C + 2), (C + 1, C + 0)),  # ahead = +y, left = -x
      math.pi: ((C + 1, C + 0), (C - 1, C + 2)),      # ahead = -x, left = -y
      -math.pi / 2: ((C - 1, C + 2), (C + 1, C + 4)),
  }
  for yaw, (ahead, left) in cases.items():
    m = _register(local, [x, y, yaw])
    expected = np.zeros_like(m)
    expected[ahead] = [1.0, 1.0]
    expected[left] = [0.0, 1.0]
    np.testing.assert_array_equal(m, expected, err_msg=f"yaw={yaw}")


def test_rotation_by_90_degrees_is_exact():
  lcfg = projection.LocalMapConfig(size=11)
  gcfg = reg.GlobalMapConfig(size=41, storage="float32")
  a, c = lcfg.centre, gcfg.centre
  rng = np.random.default_rng(0)
  local = np.stack([rng.random((11, 11)), np.ones((11, 11))], -1).astype(np.float32)
  for k in range(4):
    yaw = k * math.pi / 2
    m = _register(local, [0.0, 0.0, yaw], gcfg, lcfg)
    cos, sin = round(math.cos(yaw)), round(math.sin(yaw))
    expected = np.zeros_like(m)
    for r in range(11):
      for col in range(11):
        f, l = a - r, a - col               # cells ahead / to the left
        X, Y = cos * f - sin * l, sin * f + cos * l
        expected[c + Y, c + X] = local[r, col]
    np.testing.assert_array_equal(m, expected, err_msg=f"k={k}")
  # The yaw = pi/2 case is a plain vertical flip of the local map.
  m = _register(local, [0.0, 0.0, math.pi / 2], gcfg, lcfg)
  np.testing.assert_array_equal(m[c - a:c + a + 1, c - a:c + a + 1], local[::-1])


def test_global_to_local_inverts_registration():
  # The pose estimator's "global" reference: the map seen from a pose gives back the local map
  # registered there, exactly at whole-cell positions and multiples of 90 degrees.
  lcfg = projection.LocalMapConfig(size=11)
  gcfg = reg.GlobalMapConfig(size=41, storage="float32")
  rng = np.random.default_rng(1)
  local = np.stack([rng.random((11, 11)), np.ones((11, 11))], -1).astype(np.float32)
  crop = jax.jit(reg.global_to_local, static_argnums=(2, 3))
  for pose in ([0.0, 0.0, 0.0], [0.15, -0.1, math.pi / 2], [-0.05, 0.2, -math.pi]):
    m = _register(local, pose, gcfg, lcfg)
    back = crop(jnp.asarray(m), jnp.asarray(pose, jnp.float32), lcfg, gcfg)
    np.testing.assert_array_equal(np.asarray(back), local, err_msg=f"pose={pose}")
  # Off the grid it is a bilinear resampling: same mass up to the border, no shift of it.
  pose = [0.013, 0.021, 0.3]
  m = _register(local, pose, gcfg, lcfg)
  back = np.asarray(crop(jnp.asarray(m), jnp.asarray(pose, jnp.float32), lcfg, gcfg))
  np.testing.assert_allclose(back[3:8, 3:8, 1], 1.0, atol=1e-6)
  # uint8 storage decodes to probabilities.
  g8 = reg.GlobalMapConfig(size=41)
  m8 = reg.encode_map(jnp.asarray(_register(local, [0.0, 0.0, 0.0], gcfg, lcfg)), "uint8")
  back = crop(m8, jnp.zeros(3), lcfg, g8)
  np.testing.assert_allclose(np.asarray(back), local, atol=0.5 / 255 + 1e-6)


def test_half_cell_translation_blends_bilinearly():
  local = np.zeros((5, 5, 2), np.float32)
  local[..., 1] = 1.0
  local[1, 2, 0] = 1.0   # one obstacle 1 cell ahead
  m = _register(local, [0.025, 0.0, 0.0])   # half a cell along +x
  # The obstacle centre is at x = 0.075 m: halfway between global columns c+1 and c+2.
  np.testing.assert_allclose(m[C, C + 1, 0], 0.5, atol=1e-6)
  np.testing.assert_allclose(m[C, C + 2, 0], 0.5, atol=1e-6)
  assert m[C, C + 3, 0] == 0.0 and m[C + 1, C + 1, 0] == 0.0


def test_window_only_update_and_nan_pose():
  gcfg = reg.GlobalMapConfig(size=41)   # uint8 storage
  lcfg = projection.LocalMapConfig(size=11)
  rng = np.random.default_rng(1)
  g0 = jnp.asarray(rng.integers(0, 256, (41, 41, 2), dtype=np.uint8))
  local = np.ones((11, 11, 2), np.float32)
  pose = jnp.array([0.3, -0.2, 0.7])
  g1 = _register(local, pose, gcfg, lcfg, g0)
  w = reg.window_size(lcfg)
  r0, c0 = np.asarray(reg.window_start(pose, lcfg, gcfg))
  outside = np.ones((41, 41), bool)
  outside[r0:r0 + w, c0:c0 + w] = False
  np.testing.assert_array_equal(g1[outside], np.asarray(g0)[outside])
  assert (g1[~outside] != np.asarray(g0)[~outside]).any()
  g2 = _register(local, [np.nan, 0.0, 0.0], gcfg, lcfg, g0)
  np.testing.assert_array_equal(g2, np.asarray(g0))


def test_window_clipped_at_the_map_edge():
  local = np.zeros((5, 5, 2), np.float32)
  local[0, 2] = 1.0
  m = _register(local, [0.35, 0.0, 0.0])   # agent at column c + 7; cell ahead at c + 9
  expected = np.zeros_like(m)
  expected[C, C + 9] = 1.0
  np.testing.assert_array_equal(m, expected)
  m = _register(local, [0.45, 0.0, 0.0])   # the cell ahead (c + 11) is off the map: dropped
  assert m.sum() == 0


def test_fusion_rule_and_uint8_storage():
  gcfg = reg.GlobalMapConfig(size=21)
  stored = jnp.array([[0.4, 1.0], [0.4, 1.0], [0.0, 0.0], [0.3, 0.2], [0.0, 1.0],
                      [0.2, 0.7]])
  new = jnp.array([[1.0, 1.0], [0.3, 0.5], [0.8, 0.9], [1.0, 0.6], [1.0, 0.0],
                   [0.0, 0.0]])
  out = np.asarray(reg.fuse(stored, new, gcfg))
  np.testing.assert_allclose(out[0], [0.9 * 0.4 + 0.1, 1.0], atol=1e-6)   # moving average
  np.testing.assert_allclose(out[1], [0.4, 1.0])                         # no evidence: kept
  np.testing.assert_allclose(out[2], [0.8, 0.9])                         # unfilled: copied
  np.testing.assert_allclose(out[3], [0.9 * 0.3 + 0.1, 0.9 * 0.2 + 0.06], atol=1e-6)
  # "Not free, not explored" (outside the apartment) is evidence: explored goes DOWN.
  np.testing.assert_allclose(out[4], [0.1, 0.9], atol=1e-6)
  np.testing.assert_allclose(out[5], [0.2, 0.7])                         # (0, 0): no info
  enc = reg.encode_map(jnp.array([0.0, 0.5, 1.0, 2.0, np.nan]), "uint8")
  np.testing.assert_array_equal(enc, [0, 128, 255, 255, 0])
  assert reg.global_map_bytes(reg.GlobalMapConfig(size=961)) == 961 * 961 * 2
  assert reg.global_map_bytes(reg.GlobalMapConfig(size=2001, storage="bfloat16")) == \
      2001 * 2001 * 4
  assert reg.window_size(projection.LocalMapConfig()) == 147


def _views(storage, first, then, n, gsize=21):
  """Registers `first` then `then` n times on one cell (local 5 x 5, agent at the centre);
  returns the decoded cell (obstacle, explored) after each view of `then`."""
  lcfg = projection.LocalMapConfig(size=5)
  gcfg = reg.GlobalMapConfig(size=gsize, storage=storage)
  f = jax.jit(reg.register_local_map, static_argnums=(3, 4))
  pose = jnp.zeros(3)
  local = np.zeros((5, 5, 2), np.float32)
  local[1, 2] = first                     # one cell ahead: global (c, c + 1)
  m = f(reg.init_global_map(gcfg), jnp.asarray(local), pose, lcfg, gcfg)
  local[1, 2] = then
  out = []
  for _ in range(n):
    m = f(m, jnp.asarray(local), pose, lcfg, gcfg)
    out.append(np.asarray(reg.decode_map(m))[gcfg.centre, gcfg.centre + 1])
  return np.array(out), m


def test_cell_seen_free_then_occupied_ends_occupied():
  # Moving average from (0, 1): obstacle after n occupied views = 1 - 0.9^n > 0.5 at n = 7.
  for storage in ("float32", "uint8", "obst2_expl6", "obst4_expl4", "obst3_expl1"):
    out, _ = _views(storage, [0.0, 1.0], [1.0, 1.0], 20)
    occupied = (out[:, 0] > 0.5) & (out[:, 1] > 0.5)
    first = int(np.argmax(occupied)) + 1
    assert occupied[-1] and occupied[first - 1:].all(), (storage, out)
    if storage in ("float32", "uint8"):
      assert first == 7, (storage, out[:, 0])
      # uint8 rounds each view's blend: errors of half a level add up over the views.
      np.testing.assert_allclose(out[:, 0], 1 - 0.9 ** np.arange(1, 21),
                                 atol=1e-6 if storage == "float32" else 6 * 0.5 / 255)
    else:
      # Coarse levels: a level a view towards the views' value while 2 or more levels
      # away, so never slower than the float average, ending one level below 1.0.
      n = 2 ** reg.PACKED_LAYOUTS[storage][0] - 1
      assert first <= 7, (storage, out[:, 0])
      np.testing.assert_allclose(out[-1, 0], (n - 1) / n, atol=1e-6, err_msg=storage)
  # And back: a cell seen occupied, then free 12 times, ends free (obstacle < 0.5).
  for storage in ("float32", "uint8", "obst2_expl6", "obst4_expl4", "obst3_expl1"):
    out, _ = _views(storage, [1.0, 1.0], [0.0, 1.0], 12)
    assert out[-1, 0] < 0.5 and out[-1, 1] == 1.0, (storage, out)


def test_quantised_fusion_steps_towards_far_views_only():
  g4 = reg.GlobalMapConfig(size=21, storage="obst4_expl4")
  stored = jnp.array([[7 / 15, 1.0]] * 4)
  # Views at levels 7, 8, 9 and 0 of the obstacle channel (explored 1).
  new = jnp.array([[7 / 15, 1.0], [8 / 15, 1.0], [9 / 15, 1.0], [0.0, 1.0]])
  out = np.asarray(reg.fuse_stored(stored, new, g4)) * 15
  # Blends 7 -> 7.0, 7.1, 7.2 round to 7: a 1-level difference is noise and does not move
  # the cell; 2 levels away it steps one level; level 0 is a blend of 6.3 -> 6.
  np.testing.assert_allclose(out[:, 0], [7, 7, 8, 6], atol=1e-5)
  np.testing.assert_allclose(out[:, 1], 15, atol=1e-5)
  # 1-bit channels step on any difference (the "expl1" oracle can be corrected).
  g1 = reg.GlobalMapConfig(size=21, storage="expl1")
  out = np.asarray(reg.fuse_stored(jnp.array([[0.0, 1.0]]), jnp.array([[0.9, 0.0]]), g1))
  np.testing.assert_allclose(out, [[0.0, 0.0]])


def test_explored_belief_falls_when_views_contradict_it():
  # A cell believed explored-free, then seen as "outside the apartment" (1, 0), loses its
  # explored belief: 0.9^n < 0.5 at n = 7 with float storage; it is never free again.
  for storage in ("float32", "uint8", "obst2_expl6", "obst4_expl4"):
    out, _ = _views(storage, [0.0, 1.0], [1.0, 0.0], 12)
    known = out[:, 1] > 0.5
    gone = int(np.argmin(known))            # first view after which it is unknown
    assert gone > 0 and not known[gone:].any(), (storage, out)
    if storage == "float32":
      np.testing.assert_allclose(out[:, 1], 0.9 ** np.arange(1, 13), atol=1e-6)
      assert gone == 6                        # 0.9^7 = 0.478
  # A cell no local map covers is untouched: views that say nothing ((0, 0)) change nothing,
  # bit for bit, in every storage.
  for storage in ("float32", "uint8", "obst2_expl6", "obst4_expl4", "obst3_expl1", "expl1"):
    _, m0 = _views(storage, [0.3, 0.8], [0.0, 0.0], 1)
    _, m1 = _views(storage, [0.3, 0.8], [0.0, 0.0], 5)
    for a, b in zip(jax.tree.leaves(m0), jax.tree.leaves(m1)):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _rand_probs(rng, shape, storage):
  """Random probabilities on the storage's levels (so encoding them is exact)."""
  ob, eb = reg.PACKED_LAYOUTS[storage]
  q = np.stack([rng.integers(0, 2 ** ob, shape), rng.integers(0, 2 ** eb, shape)], -1)
  return (q / np.maximum([2 ** ob - 1, 2 ** eb - 1], 1)).astype(np.float32)


def test_packed_storage_round_trips():
  rng = np.random.default_rng(3)
  for storage, k in (("obst2_expl6", 1), ("obst4_expl4", 1), ("obst3_expl1", 2), ("expl1", 8)):
    round_trip = jax.jit(lambda p: (lambda q: (q, reg.decode_map(q)))(
        reg.encode_map(p, storage)))
    for m in (21, 961):
      p = _rand_probs(rng, (m, m), storage)
      packed, back = round_trip(jnp.asarray(p))
      assert isinstance(packed, reg.PackedMap) and packed.data.dtype == jnp.uint8
      assert packed.data.shape == (m, -(-m // k)) == reg.map_shape(
          reg.GlobalMapConfig(size=m, storage=storage))
      np.testing.assert_allclose(np.asarray(back), p, atol=1e-6)
    # Windows: read and write at random (clipped) starts, against numpy slicing.
    m, w = 41, 13
    p = _rand_probs(rng, (m, m), storage)
    packed = reg.encode_map(jnp.asarray(p), storage)
    read = jax.jit(reg.read_window, static_argnums=2)
    write = jax.jit(reg.write_window, static_argnums=3)
    for r0, c0 in [(0, 0), (m - w, m - w), (5, 7), (28, 27), (3, 28), (11, 1)]:
      start = jnp.array([r0, c0], jnp.int32)
      np.testing.assert_allclose(np.asarray(read(packed, start, w)),
                                 p[r0:r0 + w, c0:c0 + w], atol=1e-6)
      v = _rand_probs(rng, (w, w), storage)
      out = reg.decode_map(write(packed, start, jnp.asarray(v), storage))
      expected = p.copy()
      expected[r0:r0 + w, c0:c0 + w] = v
      np.testing.assert_allclose(np.asarray(out), expected, atol=1e-6)
  # Channel indexing a packed map fails loudly (the rest of the code must decode).
  packed = reg.init_global_map(reg.GlobalMapConfig(size=21, storage="obst4_expl4"))
  with pytest.raises(TypeError):
    packed[..., 1]


def test_bitmaps_round_trip_and_window_ops():
  rng = np.random.default_rng(4)
  round_trip = jax.jit(lambda b: (lambda q: (q, reg.bitmap_decode(q)))(reg.bitmap_encode(b)))
  for m in (5, 961):
    b = rng.random((m, m)) < 0.3
    bm, back = round_trip(jnp.asarray(b))
    assert bm.data.shape == (m, -(-m // 8)) and bm.data.dtype == jnp.uint8
    np.testing.assert_array_equal(np.asarray(back), b)
  m, w = 41, 13
  b = rng.random((m, m)) < 0.5
  bm = reg.bitmap_encode(jnp.asarray(b))
  for r0, c0 in [(0, 0), (m - w, m - w), (9, 3), (20, 25)]:
    start = jnp.array([r0, c0], jnp.int32)
    np.testing.assert_array_equal(np.asarray(reg.bitmap_read_window(bm, start, w)),
                                  b[r0:r0 + w, c0:c0 + w])
    v = rng.random((w, w)) < 0.5
    expected = b.copy()
    expected[r0:r0 + w, c0:c0 + w] = v
    np.testing.assert_array_equal(
        np.asarray(reg.bitmap_decode(reg.bitmap_write_window(bm, start, jnp.asarray(v)))),
        expected)
  set_ = jax.jit(reg.bitmap_set)
  bm2 = set_(bm, jnp.int32(7), jnp.int32(13), True)
  bm2 = set_(bm2, jnp.int32(8), jnp.int32(13), False)
  bm2 = set_(bm2, jnp.int32(-1), jnp.int32(3), True)      # off the map: nothing
  expected = b.copy()
  expected[7, 13], expected[8, 13] = True, False
  np.testing.assert_array_equal(np.asarray(reg.bitmap_decode(bm2)), expected)


def test_packed_registration_matches_float_registration():
  # One view into an empty map copies the warped local map: the packed maps hold exactly
  # its values rounded to their levels; global_to_local reads them back.
  lcfg = projection.LocalMapConfig(size=11)
  rng = np.random.default_rng(5)
  local = rng.random((11, 11, 2)).astype(np.float32)
  pose = jnp.array([0.13, -0.07, 0.4])
  ref = _register(local, pose, reg.GlobalMapConfig(size=41, storage="float32"), lcfg)
  crop = jax.jit(reg.global_to_local, static_argnums=(2, 3))
  for storage, (ob, eb) in reg.PACKED_LAYOUTS.items():
    gcfg = reg.GlobalMapConfig(size=41, storage=storage)
    m = jax.jit(reg.register_local_map, static_argnums=(3, 4))(
        reg.init_global_map(gcfg), jnp.asarray(local), pose, lcfg, gcfg)
    n = np.array([2 ** ob - 1, 2 ** eb - 1], np.float32)
    written = ref.max(-1) > 0.5
    expected = np.where(written[..., None], np.round(ref * n) / np.maximum(n, 1), 0.0)
    np.testing.assert_allclose(np.asarray(reg.decode_map(m)), expected, atol=1e-6,
                               err_msg=storage)
    back = crop(m, pose, lcfg, gcfg)
    assert back.shape == (11, 11, 2)
  assert reg.global_map_bytes(reg.GlobalMapConfig(size=961, storage="obst4_expl4")) == 923_521
  # A map of another storage than the config's is refused (fusion rounds to its levels).
  wrong = reg.GlobalMapConfig(size=41, storage="obst3_expl1")
  g4 = reg.GlobalMapConfig(size=41, storage="obst4_expl4")
  with pytest.raises(ValueError, match="storage 'obst4_expl4'"):
    reg.register_local_map(reg.init_global_map(g4), jnp.asarray(local), pose, lcfg, wrong)
  with pytest.raises(ValueError, match="storage 'uint8'"):
    reg.register_local_map(reg.init_global_map(reg.GlobalMapConfig(size=41)),
                           jnp.asarray(local), pose, lcfg, reg.GlobalMapConfig(size=41,
                                                                               storage="float32"))


def test_map_state_bytes():
  b = reg.map_state_bytes(961)
  assert b == {"global": 923_521, "pose": 961 * 481, "oracle": 961 * 121,
               "visited": 961 * 121, "collision": 961 * 121,
               "total": 923_521 + 961 * 481 + 3 * 961 * 121}
  assert b["total"] <= 2_000_000
  big = reg.map_state_bytes(2001)
  assert big["total"] == 2001 * 2001 + 2001 * 1001 + 3 * 2001 * 251
  old = reg.map_state_bytes(961, global_storage="uint8", pose_storage="uint8",
                            oracle_storage="uint8", bitmaps=())
  assert old["total"] == 3 * 961 * 961 * 2
  # pytree_bytes counts a state's arrays, shapes only, and ignores static fields.
  gcfg = reg.GlobalMapConfig(size=961, storage="obst4_expl4")
  tree = {"map": jax.eval_shape(lambda: reg.init_global_map(gcfg)),
          "visited": jax.eval_shape(lambda: reg.bitmap_init(961))}
  assert reg.pytree_bytes(tree) == 923_521 + 961 * 121


def _toy_occupancy():
  occ = np.zeros((20, 20), np.uint8)
  occ[2:18, 2:18] = 1           # inside
  occ[2:18, 2] = 2              # west wall (x in [0.10, 0.15))
  occ[10, 12] = 2               # a pillar at x in [0.60, 0.65), y in [0.50, 0.55)
  return occ


def test_crop_gt_local_map():
  occ = _toy_occupancy()
  cfg = projection.LocalMapConfig(size=11)   # a = 5
  # Agent at the centre of GT cell (10, 8), facing +x: the pillar is 4 cells ahead.
  pose = jnp.array([8.5 * 0.05, 10.5 * 0.05, 0.0])
  gt, mask = reg.crop_gt_local_map(jnp.asarray(occ), pose, cfg)
  gt, mask = np.asarray(gt), np.asarray(mask)
  assert gt[5 - 4, 5, 0] == 1.0
  # Local (r, col) <-> GT (10 + (5 - col), 8 + (5 - r)) for yaw 0.
  for r in range(11):
    for col in range(11):
      code = occ[10 + 5 - col, 8 + 5 - r]
      assert gt[r, col, 0] == (code == 2) and gt[r, col, 1] == (code != 0)
  np.testing.assert_array_equal(mask, gt[..., 1])
  # Facing +y: the pillar is 4 cells to the right, the west wall 6 cells left (off the map).
  gt, _ = reg.crop_gt_local_map(jnp.asarray(occ), pose.at[2].set(math.pi / 2), cfg)
  assert gt[5, 5 + 4, 0] == 1.0 and gt[..., 0].sum() == 1.0


def test_gt_to_global_and_registration_agree():
  occ = jnp.asarray(_toy_occupancy())
  gcfg = reg.GlobalMapConfig(size=41, storage="float32")
  lcfg = projection.LocalMapConfig(size=11)
  start = jnp.array([8.5 * 0.05, 10.5 * 0.05, math.pi / 2])
  gmap = np.asarray(reg.gt_occupancy_to_global(occ, start, gcfg))
  c = gcfg.centre
  # Map +x = world +y (start heading), map +y = world -x.
  for di in range(-5, 6):
    for dj in range(-5, 6):
      assert gmap[c + di, c + dj] == np.asarray(occ)[10 + dj, 8 - di]
  # Registering the GT local map seen from a true pose reproduces the GT global map there.
  world_pose = jnp.array([6.5 * 0.05, 9.5 * 0.05, math.pi])
  gt_local, _ = reg.crop_gt_local_map(occ, world_pose, lcfg)
  map_pose = geometry.world_to_map_pose(world_pose, start)
  m = _register(gt_local, map_pose, gcfg, lcfg)
  seen = m[..., 1] > 0.5
  assert seen.sum() > 50
  np.testing.assert_array_equal(m[..., 0][seen], (gmap == 2)[seen])
  # World offset (-2, -1) cells rotated into the map frame (by -90°) is (-1, +2): the agent
  # sits on global cell (c + 2, c - 1) and sees the 11 x 11 square around it.
  rows, cols = np.meshgrid(np.arange(41), np.arange(41), indexing="ij")
  square = (np.abs(rows - (c + 2)) <= 5) & (np.abs(cols - (c - 1)) <= 5)
  np.testing.assert_array_equal(seen, (gmap != 0) & square)


def test_vmapped_registration_and_bf16_storage():
  lcfg = projection.LocalMapConfig(size=11)
  gcfg = reg.GlobalMapConfig(size=41, storage="bfloat16")
  rng = np.random.default_rng(2)
  local = jnp.asarray(rng.random((3, 11, 11, 2)).astype(np.float32))
  poses = jnp.asarray([[0.0, 0.0, 0.0], [0.2, -0.1, 1.0], [-0.3, 0.3, -2.5]], jnp.float32)
  g0 = jnp.stack([reg.init_global_map(gcfg)] * 3)
  f = jax.jit(jax.vmap(reg.register_local_map, in_axes=(0, 0, 0, None, None)),
              static_argnums=(3, 4))
  g = f(g0, local, poses, lcfg, gcfg)
  assert g.dtype == jnp.bfloat16 and g.shape == (3, 41, 41, 2)
  for i in range(3):
    np.testing.assert_array_equal(
        np.asarray(g[i], np.float32),
        np.asarray(reg.register_local_map(g0[i], local[i], poses[i], lcfg, gcfg), np.float32))
