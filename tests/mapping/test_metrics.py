"""Map metrics on small hand-made maps with hand-computed values."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.mapping import metrics

# GT (3 x 4): 0 outside, 1 free, 2 obstacle.
GT = np.array([[0, 1, 1, 2],
               [0, 1, 2, 2],
               [0, 1, 1, 1]], np.uint8)
# Prediction: obstacle prob, explored prob.
OBS = np.array([[0.9, 0.1, 0.9, 0.9],
                [0.9, 0.2, 0.8, 0.1],
                [0.0, 0.0, 0.0, 0.0]], np.float32)
EXP = np.array([[1.0, 1.0, 1.0, 1.0],
                [1.0, 1.0, 1.0, 1.0],
                [1.0, 0.0, 0.0, 0.0]], np.float32)
PRED = np.stack([OBS, EXP], -1)


def test_map_quality_hand_values():
  q = jax.jit(metrics.map_quality)(jnp.asarray(PRED), jnp.asarray(GT))
  # Column 0 is outside: excluded although predicted obstacle. Inside:
  #   pred_occ = {(0,2), (0,3), (1,2)}, pred_free = {(0,1), (1,1), (1,3)}, row 2 unknown.
  #   gt_occ   = {(0,3), (1,2), (1,3)}, gt_free = {(0,1), (0,2), (1,1), (2,1), (2,2), (2,3)}.
  # occupied: inter {(0,3), (1,2)} = 2, union {(0,2), (0,3), (1,2), (1,3)} = 4 -> 0.5.
  # free: inter {(0,1), (1,1)} = 2, union {(0,1),(0,2),(1,1),(1,3),(2,1),(2,2),(2,3)} = 7.
  np.testing.assert_allclose(q["iou_occupied"], 0.5, rtol=1e-6)
  np.testing.assert_allclose(q["iou_free"], 2 / 7, rtol=1e-6)
  np.testing.assert_allclose(q["iou"], 0.5 * (0.5 + 2 / 7), rtol=1e-6)
  np.testing.assert_allclose(q["acc_m2"], 4 * 0.05 ** 2, rtol=1e-6)


def test_map_quality_uint8_valid_and_batch():
  stored = jnp.asarray(np.round(PRED * 255).astype(np.uint8))
  batch = jnp.stack([stored, stored])
  q = metrics.map_quality(batch, jnp.stack([jnp.asarray(GT)] * 2))
  assert q["iou"].shape == (2,)
  np.testing.assert_allclose(q["iou"], 0.5 * (0.5 + 2 / 7), rtol=1e-6)
  # Restrict to row 0: occ inter 1 / union 2, free inter 1 / union 2.
  valid = np.zeros_like(GT, bool)
  valid[0] = True
  q = metrics.map_quality(jnp.asarray(PRED), jnp.asarray(GT), valid=jnp.asarray(valid))
  np.testing.assert_allclose(q["iou"], 0.5, rtol=1e-6)
  np.testing.assert_allclose(q["acc_m2"], 2 * 0.0025, rtol=1e-6)
  # Both classes empty on both sides: IoU 1 by definition; nothing correct: Acc 0.
  q = metrics.map_quality(jnp.zeros((2, 2, 2)), jnp.zeros((2, 2), jnp.uint8))
  np.testing.assert_allclose(q["iou"], 1.0)
  np.testing.assert_allclose(q["acc_m2"], 0.0)


def test_area_seen():
  # Inside cells: 9; seen inside: rows 0-1 of columns 1-3 = 6 (column 0 is outside).
  s = metrics.area_seen(jnp.asarray(EXP), jnp.asarray(GT), cell_size=0.1)
  np.testing.assert_allclose(s["as_cells"], 6)
  np.testing.assert_allclose(s["as_m2"], 0.06, rtol=1e-6)
  np.testing.assert_allclose(s["as_pct"], 100 * 6 / 9, rtol=1e-6)
  s = metrics.area_seen(jnp.asarray(EXP > 0.5), jnp.zeros_like(jnp.asarray(GT)))
  np.testing.assert_allclose(s["as_pct"], 0.0)


def test_outside_footprint_area_equals_hand_count():
  # Column 0 of GT is outside the apartment. PRED there: (0,0) and (1,0) occupied (obstacle
  # 0.9, explored 1), (2,0) free (obstacle 0, explored 1).
  q = metrics.map_quality(jnp.asarray(PRED), jnp.asarray(GT), cell_size=0.1)
  np.testing.assert_allclose(q["outside_occupied_m2"], 2 * 0.01, rtol=1e-6)
  np.testing.assert_allclose(q["outside_free_m2"], 1 * 0.01, rtol=1e-6)
  # Predicted free: 3 cells inside + 1 outside -> 25 % of it outside.
  np.testing.assert_allclose(q["outside_free_pct"], 25.0, rtol=1e-6)
  # Whole-window IoU: free union {(0,1),(1,1),(1,3),(2,0),(0,2),(2,1),(2,2),(2,3)} = 8,
  # inter 2; occupied union {(0,2),(0,3),(1,2),(0,0),(1,0),(1,3)} = 6, inter 2.
  np.testing.assert_allclose(q["iou_window_free"], 2 / 8, rtol=1e-6)
  np.testing.assert_allclose(q["iou_window_occupied"], 2 / 6, rtol=1e-6)
  np.testing.assert_allclose(q["iou_window"], 0.5 * (2 / 8 + 2 / 6), rtol=1e-6)
  # The OccAnt IoU is unchanged (outside cells count nowhere in it).
  np.testing.assert_allclose(q["iou"], 0.5 * (0.5 + 2 / 7), rtol=1e-6)

  # A larger hand-made map: a 4 x 5 apartment in an 8 x 9 window, everything predicted free
  # and explored: the outside area is the window minus the apartment, 72 - 20 = 52 cells.
  gt = np.zeros((8, 9), np.uint8)
  gt[2:6, 2:7] = 1
  gt[2, 2:7] = 2
  pred = np.zeros((8, 9, 2), np.float32)
  pred[..., 1] = 1.0
  q = metrics.map_quality(jnp.asarray(pred), jnp.asarray(gt))
  np.testing.assert_allclose(q["outside_free_m2"], 52 * 0.0025, rtol=1e-6)
  np.testing.assert_allclose(q["outside_occupied_m2"], 0.0)
  np.testing.assert_allclose(q["outside_free_pct"], 100 * 52 / 72, rtol=1e-6)
  # Free IoU over the apartment: 15 GT free of 20 predicted free; over the window 15 / 72.
  np.testing.assert_allclose(q["iou_free"], 15 / 20, rtol=1e-6)
  np.testing.assert_allclose(q["iou_window_free"], 15 / 72, rtol=1e-6)
  # Predicting nothing outside makes the window IoU equal the OccAnt IoU.
  pred[gt == 0] = 0.0
  q = metrics.map_quality(jnp.asarray(pred), jnp.asarray(gt))
  np.testing.assert_allclose(q["iou_window"], q["iou"], rtol=1e-6)
  assert float(q["outside_free_m2"]) == 0.0 and float(q["outside_free_pct"]) == 0.0


def test_packed_maps_and_acc_bounded_by_as_on_the_seen_area():
  from jaxplore.mapping import registration as reg
  rng = np.random.default_rng(0)
  gt = rng.integers(0, 3, (2, 30, 30)).astype(np.uint8)
  pred = rng.random((2, 30, 30, 2)).astype(np.float32)
  seen = rng.random((2, 30, 30)) < 0.4
  packed = reg.encode_map(jnp.asarray(pred), "obst4_expl4")
  q8 = metrics.map_quality(packed, jnp.asarray(gt))
  qf = metrics.map_quality(reg.decode_map(packed), jnp.asarray(gt))
  for k in q8:
    np.testing.assert_allclose(q8[k], qf[k], rtol=1e-6, err_msg=k)
  # Acc restricted to the seen area never exceeds AS (module docstring); the whole-map Acc
  # of a perfect anticipating mapper (the GT itself) does: it is the apartment's area.
  a = metrics.area_seen(jnp.asarray(seen), jnp.asarray(gt))
  perfect = np.stack([gt == 2, gt != 0], -1).astype(np.float32)
  for p in (pred, perfect):
    q_seen = metrics.map_quality(jnp.asarray(p), jnp.asarray(gt), valid=jnp.asarray(seen))
    assert np.all(np.asarray(q_seen["acc_m2"]) <= np.asarray(a["as_m2"]) * (1 + 1e-6))
  q = metrics.map_quality(jnp.asarray(perfect), jnp.asarray(gt))
  np.testing.assert_allclose(q["acc_m2"], (gt != 0).sum((1, 2)) * 0.0025, rtol=1e-6)
  assert np.all(np.asarray(q["acc_m2"]) > np.asarray(a["as_m2"]))
  # The "expl1" oracle map gives AS through area_seen directly.
  oracle = reg.encode_map(jnp.stack([jnp.zeros(seen.shape), jnp.asarray(seen, jnp.float32)],
                                    -1), "expl1")
  np.testing.assert_allclose(metrics.area_seen(oracle, jnp.asarray(gt))["as_m2"], a["as_m2"])
