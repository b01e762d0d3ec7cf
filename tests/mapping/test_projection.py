"""Projection of hand-made depth images into the egocentric local map."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.mapping import projection

CAM = projection.CameraConfig()          # 128 x 128, hfov 90, camera 0.88 m
LOCAL = projection.LocalMapConfig()      # 101 cells of 5 cm, agent at (50, 50)
A = LOCAL.centre


def test_constant_depth_wall():
  # A wall facing the camera 2 m ahead: every point has forward = 2.0 m -> row a - 40;
  # left = -x_n * 2 with |x_n| <= 63.5/64, i.e. |left| <= 1.984 m -> columns a-40 .. a+40;
  # heights 0.88 - y_n * 2 span the obstacle band, so those cells are obstacles too.
  depth = jnp.full((CAM.rows, CAM.width), 2.0, jnp.float32)
  m = np.asarray(jax.jit(projection.project_depth, static_argnums=(1, 2))(depth, CAM, LOCAL))
  expected = np.zeros((LOCAL.size, LOCAL.size), np.float32)
  expected[A - 40, A - 40:A + 41] = 1.0
  np.testing.assert_array_equal(m[..., 0], expected)
  np.testing.assert_array_equal(m[..., 1], expected)


def test_floor_only_image():
  cam = projection.CameraConfig(rows=16, width=16)   # focal 8 px
  xn, yn = np.meshgrid(*cam.normalised_coords())   # [H, W] each
  with np.errstate(divide="ignore"):
    depth = np.where(yn > 0, cam.height / yn, 0.0).astype(np.float32)
  depth[depth > cam.max_depth] = 0.0   # as the simulator: beyond range = no return
  m = np.asarray(projection.project_depth(jnp.asarray(depth), cam, LOCAL))
  assert m[..., 0].sum() == 0  # the floor is never an obstacle
  # Reference: an explicit per-pixel loop.
  expected = np.zeros((LOCAL.size, LOCAL.size), np.float32)
  for r in range(cam.rows):
    for c in range(cam.width):
      d = depth[r, c]
      if d == 0:
        continue
      fwd, left = d, -xn[r, c] * d
      row = A - int(np.floor(fwd / 0.05 + 0.5))
      col = A - int(np.floor(left / 0.05 + 0.5))
      if 0 <= row < LOCAL.size and 0 <= col < LOCAL.size:
        expected[row, col] = 1.0
  np.testing.assert_array_equal(m[..., 1], expected)
  # Hand value: pixel (15, 8): y_n = 7.5/8, d = 0.88 / 0.9375 = 0.9387 m -> row a - 19;
  # x_n = 0.5/8 (right of centre) -> left = -0.0587 m -> column a + 1 (right of the agent).
  assert m[A - 19, A + 1, 1] == 1.0
  assert m[A + 1:, :, 1].sum() == 0   # nothing behind the agent


def test_invalid_points_are_dropped():
  cam = projection.CameraConfig(rows=4, width=4)
  depth = np.zeros((4, 4), np.float32)
  depth[0, 0] = 0.05        # below min_depth
  depth[0, 1] = 1.0         # row 0: y_n = -0.75 -> height 0.88 + 0.75 = 1.63 m > 1.5
  depth[1, 2] = 1.0         # row 1: y_n = -0.25 -> height 1.13 m: obstacle
  depth[3, 3] = 12.0        # beyond max_depth
  m = np.asarray(projection.project_depth(jnp.asarray(depth), cam, LOCAL))
  assert m[..., 1].sum() == 1 and m[..., 0].sum() == 1
  # depth 1.0 -> row a - 20; x_n = 0.25 -> left = -0.25 m -> column a + 5.
  assert m[A - 20, A + 5, 0] == 1.0 and m[A - 20, A + 5, 1] == 1.0


def test_vmap_matches_single():
  cam = projection.CameraConfig(rows=8, width=8)
  depth = jax.random.uniform(jax.random.key(0), (3, 8, 8), minval=0.0, maxval=4.0)
  batched = jax.vmap(projection.project_depth, in_axes=(0, None, None))(depth, cam, LOCAL)
  for i in range(3):
    np.testing.assert_array_equal(batched[i], projection.project_depth(depth[i], cam, LOCAL))
