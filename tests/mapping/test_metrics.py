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
