"""The anticipation target and region on hand-made rooms (Occupancy Anticipation's mask)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import binary_dilation

from jaxplore.mapping import mapper, projection, registration as reg

CAM = projection.CameraConfig(rows=8, width=8)          # hfov 90 degrees


def _wedge(L, reach_cells):
  a = L // 2
  w = np.zeros((L, L), bool)
  for r in range(L):
    f = a - r                                            # cells ahead
    if 0 <= f <= reach_cells:
      w[r, a - f:a + f + 1] = True                       # |left| <= forward
  return w


def test_region_is_the_fov_wedge_without_returns():
  no_return = jnp.zeros((8, 8), jnp.float32)
  cfg = projection.LocalMapConfig(size=11, target_dilation=0)
  region = np.asarray(projection.anticipation_region(no_return, CAM, cfg))
  np.testing.assert_array_equal(region, _wedge(11, 5))
  assert region.sum() == 36                              # 1 + 3 + ... + 11
  short = projection.LocalMapConfig(size=11, target_dilation=0, target_range=0.1)
  np.testing.assert_array_equal(projection.anticipation_region(no_return, CAM, short),
                                _wedge(11, 2))
  # Dilation by one cell, clipped to rows 0..a (not behind the agent).
  cfg1 = projection.LocalMapConfig(size=11, target_dilation=1)
  expected = binary_dilation(_wedge(11, 5), np.ones((3, 3), bool))
  expected[6:] = False
  np.testing.assert_array_equal(projection.anticipation_region(no_return, CAM, cfg1),
                                expected)


def _room():
  """A 2.5 m x 2 m room (walls one cell thick) in a 3.5 m square grid of 5 cm cells."""
  occ = np.zeros((70, 70), np.uint8)
  occ[10:51, 0:40] = 2            # walls: y in [0.50, 2.55), x in [0, 2.0)
  occ[11:50, 1:39] = 1            # floor
  return occ


def test_target_behind_a_wall_and_behind_the_agent():
  occ = jnp.asarray(_room())
  cfg = projection.LocalMapConfig(size=41, target_dilation=1)    # a = 20, reach 1.0 m
  a = cfg.centre
  # Agent at the centre of GT cell (row 30, col 30), facing +x: the east wall (column 39,
  # x in [1.95, 2.0)) is 9 cells ahead; its face is 0.425 m from the agent (a depth of
  # 0.43 m hits it; projected, 0.43 / 0.05 = 8.6 cells rounds to row a - 9).
  pose = jnp.array([30.5 * 0.05, 30.5 * 0.05, 0.0])
  depth = jnp.full((8, 8), 0.43, jnp.float32)
  target, mask = reg.anticipation_target(occ, pose, depth, CAM, cfg)
  target, mask = np.asarray(target), np.asarray(mask)
  proj = np.asarray(projection.project_depth(depth, CAM, cfg))
  assert proj[a - 9, :, 0].sum() >= 8 and proj[..., 1].sum() == proj[a - 9, :, 1].sum()
  # The mask is the region: wedge + projection, dilated by 1, rows 0..a.
  region = binary_dilation(_wedge(41, 20) | (proj[..., 1] > 0.5), np.ones((3, 3), bool))
  region[a + 1:] = False
  np.testing.assert_array_equal(mask, region)
  # Behind the agent: no target at all.
  assert mask[a + 1:].sum() == 0 and target[a + 1:].sum() == 0
  cols = slice(a - 10, a + 11)                           # |left| <= 0.5 m
  # Behind the wall (rows 0..a-10: forward 0.5 .. 1.0 m, outside the room), inside R: the
  # target is "not free, not explored" - a local map that calls it free is wrong there.
  np.testing.assert_array_equal(mask[:a - 9, cols], 1.0)
  np.testing.assert_array_equal(target[:a - 9, cols, 0], 1.0)
  np.testing.assert_array_equal(target[:a - 9, cols, 1], 0.0)
  np.testing.assert_array_equal(target[a - 9, cols], 1.0)    # the wall: (1, 1)
  # The floor between agent and wall inside the wedge: free and explored.
  for r in range(a - 8, a + 1):
    half = a - r
    np.testing.assert_array_equal(target[r, a - half:a + half + 1], [[0.0, 1.0]] * (2 * half + 1))
  # Outside R the target is (0, 0).
  assert target[mask == 0].sum() == 0

  # The loss ignores cells outside R and penalises free space called behind the wall.
  L = 41
  good = jnp.asarray(np.where(target > 0.5, 8.0, -8.0))[None]
  hallucinating = good.at[0, :a - 9, :, 1].set(8.0).at[0, :a - 9, :, 0].set(-8.0)
  t, m = jnp.asarray(target)[None], jnp.asarray(mask)[None]
  loss_good, _ = mapper.mapper_loss(good, t, m)
  loss_bad, _ = mapper.mapper_loss(hallucinating, t, m)
  assert float(loss_bad) > 10 * float(loss_good)
  noise = jax.random.normal(jax.random.key(0), (1, L, L, 2)) * 5
  behind = good.at[0, a + 1:].set(noise[0, a + 1:])
  np.testing.assert_allclose(mapper.mapper_loss(behind, t, m)[0], loss_good, rtol=1e-6)

  # Turned by 90 degrees (facing +y, the north wall at row 50 is 20 cells ahead): the cells
  # beyond the reach are out of R, the wall row is in.
  target, mask = reg.anticipation_target(occ, pose.at[2].set(math.pi / 2),
                                         jnp.zeros((8, 8)), CAM, cfg)
  assert np.asarray(target)[0, a, 1] == 1.0 and np.asarray(target)[0, a, 0] == 1.0
  codes = np.asarray(reg.target_codes(target, mask))
  assert codes[0, a] == reg.OCC_OBSTACLE and codes[a, a] == reg.OCC_FREE
  assert codes[a + 1, a] == reg.OCC_OUTSIDE
