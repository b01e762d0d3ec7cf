"""Pose algebra (Eq. 1), the pose estimator's warp and composition, pose errors."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore import geometry
from jaxplore.mapping import pose, projection, registration


def test_compose_relative_inverse():
  k1, k2 = jax.random.split(jax.random.key(0))
  a = jax.random.uniform(k1, (16, 3), minval=-3.0, maxval=3.0)
  b = jax.random.uniform(k2, (16, 3), minval=-3.0, maxval=3.0)
  d = geometry.relative(a, b)
  np.testing.assert_allclose(geometry.compose(a, d)[:, :2], b[:, :2], atol=1e-5)
  np.testing.assert_allclose(geometry.wrap_angle(geometry.compose(a, d)[:, 2] - b[:, 2]), 0.0,
                             atol=1e-5)


def test_eq1_hand_sequence():
  # Forward 1 m, turn left 90°, forward 1 m, turn left 90°, forward 0.5 m, turn right 45°.
  q = math.pi / 2
  deltas = jnp.array([[1, 0, 0], [0, 0, q], [1, 0, 0], [0, 0, q], [0.5, 0, 0],
                      [0, 0, -q / 2]], jnp.float32)
  poses = np.asarray(pose.integrate(deltas))
  expected = np.array([[1, 0, 0], [1, 0, q], [1, 1, q], [1, 1, -math.pi], [0.5, 1, -math.pi],
                       [0.5, 1, 3 * math.pi / 4]], np.float32)
  np.testing.assert_allclose(poses[:, :2], expected[:, :2], atol=1e-6)
  np.testing.assert_allclose(geometry.wrap_angle(poses[:, 2] - expected[:, 2]), 0, atol=1e-6)
  # A sideways-in-the-agent-frame delta moves along the rotated axis.
  p = geometry.compose(jnp.array([2.0, 3.0, q]), jnp.array([0.25, 0.1, 0.0]))
  np.testing.assert_allclose(p, [2.0 - 0.1, 3.25, q], atol=1e-6)


def test_world_map_pose_frame():
  start = jnp.array([4.0, 2.0, math.pi / 2])
  np.testing.assert_allclose(geometry.world_to_map_pose(start, start), [0, 0, 0], atol=1e-6)
  # 1 m along +y (the start heading) is 1 m "forward" = map +x.
  p = geometry.world_to_map_pose(jnp.array([4.0, 3.0, math.pi / 2]), start)
  np.testing.assert_allclose(p, [1, 0, 0], atol=1e-6)
  np.testing.assert_allclose(geometry.map_to_world_pose(p, start), [4, 3, math.pi / 2],
                             atol=1e-6)


def test_warp_prev_local_into_new_frame():
  cfg = projection.LocalMapConfig(size=11)   # a = 5
  prev = np.zeros((11, 11, 2), np.float32)
  prev[5 - 4, 5] = 1.0                        # 4 cells (0.2 m) ahead at t-1
  # Moving forward 2 cells: it is 2 cells ahead now.
  w = np.asarray(registration.warp_local_to_frame(prev, jnp.array([0.1, 0.0, 0.0]), cfg))
  expected = np.zeros_like(prev)
  expected[5 - 2, 5] = 1.0
  np.testing.assert_array_equal(w, expected)
  # Turning 90° left in place: what was ahead is now on the right (column a + 4), exactly.
  w = np.asarray(registration.warp_local_to_frame(prev, jnp.array([0.0, 0.0, math.pi / 2]),
                                                  cfg))
  expected = np.zeros_like(prev)
  expected[5, 5 + 4] = 1.0
  np.testing.assert_array_equal(w, expected)


def _apply(cfg):
  graphdef, params = pose.init_pose_estimator(jax.random.key(0), cfg)
  run = jax.jit(lambda params, prev, cur, sensor: nnx.merge(graphdef, params)(prev, cur,
                                                                              sensor))
  return run, params


def test_untrained_cnn_only_estimator_returns_sensor_delta_and_composes():
  cfg = pose.PoseConfig(width=0.125, hidden=16, local=projection.LocalMapConfig(size=11),
                        scan_match=None)
  run, params = _apply(cfg)
  key = jax.random.key(1)
  prev = jax.random.uniform(key, (3, 11, 11, 2))
  cur = jax.random.uniform(jax.random.fold_in(key, 1), (3, 11, 11, 2))
  sensor = jnp.array([[0.25, 0.0, 0.0], [0.0, 0.0, 0.17], [0.0, 0.0, -0.17]])
  delta = run(params, prev, cur, sensor)
  np.testing.assert_allclose(delta, sensor, atol=1e-7)
  single = run(params, prev[0], cur[0], sensor[0])
  assert single.shape == (3,)
  poses = pose.integrate(delta)
  np.testing.assert_allclose(poses[-1], [0.25, 0.0, 0.0], atol=1e-6)


def test_featureless_pair_returns_sensor_delta():
  # Nothing to match (no obstacle, or nothing explored in common): the posterior is the
  # prior, whose mean on the symmetric grid is 0, so the estimate is the sensor delta.
  local = projection.LocalMapConfig(size=21)
  sensor = jnp.array([[0.25, 0.01, 0.0], [0.0, 0.0, 0.17], [0.02, -0.01, -0.17]])
  empty = jnp.zeros((3, 21, 21, 2))
  explored_free = empty.at[..., 1].set(1.0)
  walls = empty.at[:, 4:6, :, :].set(1.0)
  for search in ("joint", "separable"):
    run, params = _apply(pose.PoseConfig(width=0.125, hidden=16, local=local,
                                         scan_match=pose.ScanMatchConfig(search=search)))
    # Nothing at all; all free; walls in l_{t-1} only; walls in l_t only.
    for prev, cur in ((empty, empty), (explored_free, explored_free), (walls, empty),
                      (empty, walls)):
      np.testing.assert_allclose(run(params, prev, cur, sensor), sensor, atol=1e-7,
                                 err_msg=search)


def _random_obstacle_map(size: int) -> jax.Array:
  """[size, size, 2]: ~8 % random obstacle cells, everything explored."""
  obstacle = (np.random.default_rng(0).random((size, size)) < 0.08).astype(np.float32)
  return jnp.asarray(np.stack([obstacle, np.ones_like(obstacle)], -1))


def test_scan_matching_recovers_a_known_residual():
  # A random-ish obstacle map and the same map seen after the sensor delta plus a residual
  # of 1.3 cells (at 30 degrees) and 0.7 degrees, off the hypothesis grid: the untrained
  # estimator (scan matching, zero learned correction) finds the true delta within 0.2
  # cells and 0.25 degrees; the sensor delta is 1.3 cells / 0.7 degrees off. The grid is
  # widened to +-1.5 cells and the prior weakened, since the defaults are tuned to the
  # sensor's 0.2-cell noise.
  size, cell = 41, 0.05
  local = projection.LocalMapConfig(size=size)
  prev = _random_obstacle_map(size)
  sensor = jnp.array([0.25, 0.0, 0.0])
  residual = jnp.array([1.3 * cell * math.cos(math.pi / 6), 1.3 * cell * math.sin(math.pi / 6),
                        math.radians(0.7)])
  true = sensor + residual
  cur = registration.warp_local_to_frame(prev, true, local)
  units = jnp.array([cell, cell, math.radians(1.0)])   # cells, cells, degrees
  for search in ("joint", "separable"):
    sm = pose.ScanMatchConfig(search=search, shift_range_cells=1.5, prior_xy_m=0.1,
                              prior_yaw_deg=5.0)
    assert sm.num_features == (13 * 169 if search == "joint" else 2 * 13 + 169)
    run, params = _apply(pose.PoseConfig(width=0.125, hidden=16, local=local, scan_match=sm))
    err = np.abs(np.asarray((run(params, prev, cur, sensor) - true) / units))
    assert err[0] < 0.2 and err[1] < 0.2 and err[2] < 0.25, (search, err)
    # The parameter-free entry point agrees with the untrained module.
    direct = pose.scan_match_delta(prev, cur, sensor, sm, local)
    np.testing.assert_allclose(direct, run(params, prev, cur, sensor), atol=1e-6)


def test_obstacle_blur_matches_scipy_and_keeps_the_residual():
  # The blur is scipy's Gaussian filter (zero outside the map, radius ceil(2.5 sigma)) on
  # the obstacle channel; matching blurred maps still recovers the residual of the test
  # above, and a featureless pair still gives the sensor delta.
  from scipy import ndimage
  x = np.random.default_rng(3).random((2, 17, 17)).astype(np.float32)
  for sigma in (0.5, 0.7, 1.5):
    want = np.stack([ndimage.gaussian_filter(m, sigma, mode="constant",
                                             radius=math.ceil(2.5 * sigma)) for m in x])
    np.testing.assert_allclose(pose._gaussian_blur(jnp.asarray(x), sigma), want, atol=1e-6)
  np.testing.assert_array_equal(pose._gaussian_blur(jnp.asarray(x), 0.0), x)

  size, cell = 41, 0.05
  local = projection.LocalMapConfig(size=size)
  prev = _random_obstacle_map(size)
  sensor = jnp.array([0.25, 0.0, 0.0])
  true = sensor + jnp.array([0.04, -0.03, math.radians(0.6)])
  cur = registration.warp_local_to_frame(prev, true, local)
  sm = pose.ScanMatchConfig(shift_range_cells=1.5, prior_xy_m=0.1, prior_yaw_deg=5.0,
                            smooth_cells=0.7)
  err = np.abs(np.asarray((pose.scan_match_delta(prev, cur, sensor, sm, local) - true)
                          / jnp.array([cell, cell, math.radians(1.0)])))
  assert err[0] < 0.25 and err[1] < 0.25 and err[2] < 0.25, err
  empty = jnp.zeros((size, size, 2)).at[..., 1].set(1.0)
  np.testing.assert_allclose(pose.scan_match_delta(empty, empty, sensor, sm, local), sensor,
                             atol=1e-7)
  with pytest.raises(ValueError, match="smooth_cells"):
    pose.ScanMatchConfig(smooth_cells=-1.0)


def test_scan_match_is_differentiable_in_the_temperature():
  local = projection.LocalMapConfig(size=21)
  rng = np.random.default_rng(2)
  obstacle = (rng.random((21, 21)) < 0.1).astype(np.float32)
  prev = jnp.asarray(np.stack([obstacle, np.ones_like(obstacle)], -1))
  sensor = jnp.array([0.1, 0.0, 0.05])
  cur = registration.warp_local_to_frame(prev, sensor + jnp.array([0.01, -0.005, 0.004]),
                                         local)
  f = lambda t: pose.scan_match(prev, cur, sensor, pose.ScanMatchConfig(), local, t)[0][2]
  g = jax.grad(f)(0.5)
  assert np.isfinite(g) and g != 0.0


def test_pose_loss_and_errors():
  pred = jnp.array([[0.05, 0.0, math.radians(2.0)], [0.0, 0.1, 0.0]])
  true = jnp.zeros((2, 3))
  # Row 0: 1 cell + 2 degrees = 3; row 1: 2 cells = 2.
  np.testing.assert_allclose(pose.pose_loss(pred, true), 2.5, rtol=1e-5)
  np.testing.assert_allclose(pose.pose_loss(pred, true, valid=jnp.array([0.0, 1.0])), 2.0,
                             rtol=1e-5)
  np.testing.assert_allclose(pose.translation_error(jnp.array([3.0, 4.0, 0.0]),
                                                    jnp.zeros(3)), 5.0)
  np.testing.assert_allclose(
      pose.rotation_error(jnp.array([0, 0, math.radians(170)]),
                          jnp.array([0, 0, math.radians(-170)])), 20.0, rtol=1e-4)
