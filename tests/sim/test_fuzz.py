"""The simulator under fuzzing (issue 17): random actions, out-of-range ones included, from
poses next to obstacles in many apartments of both families; EVERY step's footprint checked
with numpy against the exact distance to every obstacle rectangle of its apartment."""
import jax
import numpy as np
import pytest

from jaxplore.sim import fuzz
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig

CONFIG = EnvConfig(camera=CameraConfig(width=8, rows=8))  # physics only: the camera is unused
BUDGET = 0.01  # m: no reachable state has the footprint more than 1 cm inside an obstacle


def _footprint_penetration(xy, scene, radius):
  """[T] metres the disc (radius, centre xy [T, 2]) reaches inside the nearest obstacle
  rectangle (negative: clear of all), numpy float64; written apart from the code under test."""
  used = np.asarray(scene.obstacle_half)[:, 0] > 0
  c = np.asarray(scene.obstacle_center, np.float64)[used]
  h = np.asarray(scene.obstacle_half, np.float64)[used]
  yaw = np.asarray(scene.obstacle_yaw, np.float64)[used]
  rel = np.asarray(xy, np.float64)[:, None, :] - c[None]                  # [T, NO, 2]
  # The rectangle's frame: rotate the offset by -yaw.
  lx = np.cos(yaw) * rel[..., 0] + np.sin(yaw) * rel[..., 1]
  ly = -np.sin(yaw) * rel[..., 0] + np.cos(yaw) * rel[..., 1]
  gap_x, gap_y = np.abs(lx) - h[:, 0], np.abs(ly) - h[:, 1]
  outside = np.sqrt(np.maximum(gap_x, 0) ** 2 + np.maximum(gap_y, 0) ** 2)
  depth = np.minimum(np.maximum(gap_x, gap_y), 0)      # inside: minus the distance to the edge
  return radius - (outside + depth).min(axis=1)


def test_reference_distance_by_hand():
  """A 1 x 0.5 m box at (2, 3) turned 90 deg: hand-computed footprint penetrations."""
  class S:
    obstacle_center = np.array([[2.0, 3.0], [-1000.0, -1000.0]])
    obstacle_half = np.array([[0.5, 0.25], [0.0, 0.0]])
    obstacle_yaw = np.array([np.pi / 2, 0.0])
  xy = np.array([[2.0, 3.7], [2.45, 3.0], [2.0, 3.0], [2.6, 3.8]])
  # 0.2 m above the top edge (y = 3.5); 0.2 m right of the side (x = 2.25); centre: 0.25 m
  # deep; off the corner (2.25, 3.5) by (0.35, 0.3).
  expect = 0.18 - np.array([0.2, 0.2, -0.25, np.hypot(0.35, 0.3)])
  np.testing.assert_allclose(_footprint_penetration(xy, S, 0.18), expect, atol=1e-12)


def test_no_step_leaves_the_footprint_1cm_inside_an_obstacle():
  """8 small and 8 large apartments (one compiled program: the small ones re-slotted), one
  robot each, 96 steps: 1,536 env-steps, every one checked."""
  scenes, steps = 8, 96
  cfg = fuzz.FuzzConfig(family="both", scenes=scenes, batch=2 * scenes, steps=steps,
                        chunk=steps, keep_trajectories=True, seed=0)
  report = fuzz.run(cfg, CONFIG)
  names = fuzz.apartments(cfg)
  assert names[0] == "small/train/0" and names[-1] == "large/train/7"
  traj = report["trajectories"]
  poses, actions = traj["pose"], traj["action"]                         # [T, B, 3], [T, B]
  batch = poses.shape[1]
  assert report["env_steps"] == steps * batch == 1536
  radius = CONFIG.robot_radius
  pen = np.stack([_footprint_penetration(poses[:, b, :2],
                                         _one(report["scenes_batch"], b), radius)
                  for b in range(batch)], 1)
  worst = np.unravel_index(pen.argmax(), pen.shape)
  assert pen.max() <= BUDGET, (f"step {worst[0]} in {names[worst[1]]}: "
                              f"{pen.max() * 100:.2f} cm in")
  # The device check the long script reports agrees with the reference on every step.
  np.testing.assert_allclose(traj["penetration"], pen, atol=2e-6)
  assert report["worst_penetration_m"] == pytest.approx(pen.max(), abs=2e-6)
  # The fuzz reaches obstacles: a good share of steps end in contact (within 5 mm).
  assert (pen > -0.005).mean() > 0.1, (pen > -0.005).mean()
  # The action rule on every step: invalid actions are flagged, never collide, never move.
  invalid = (actions < 0) | (actions > 2)
  assert 0.1 < invalid.mean() < 0.3
  assert report["flag_wrong"] == 0 and report["noop_collided"] == 0
  assert report["noop_moved_max_m"] == 0.0 and report["all_finite"]
  still = np.all(poses[1:][invalid[1:]] == poses[:-1][invalid[1:]])
  assert still


def _one(scenes, b):
  return jax.tree.map(lambda x: x[b], scenes)
