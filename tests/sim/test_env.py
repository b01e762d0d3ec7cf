"""The MJX LoCoBot env: motion, collisions, determinism, compile-once, errors."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.scenes import generate, types
from jaxplore.sim import ground_truth
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig
from jaxplore.sim.wrappers import AutoReset, Batched, EpisodeLimit
from toy_scene import toy_scene

SMALL_CAM = CameraConfig(width=16, rows=16)
QUIET = EnvConfig(camera=SMALL_CAM, noise=NoiseConfig(scale=0.0))


@pytest.fixture(scope="module")
def quiet_env():
  env = LocoBotEnv(QUIET)
  return env, jax.jit(env.reset), jax.jit(env.step)


def test_forward_and_turn_in_free_space(quiet_env):
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())  # start (2, 2, 0), 2.6 m free ahead
  s1 = step(s, 0)
  # Forward moves 0.25 m +- 2 mm, stays on its heading, no collision.
  assert abs(float(s1.pose[0] - s.pose[0]) - 0.25) < 2e-3
  assert abs(float(s1.pose[1] - s.pose[1])) < 1e-3 and abs(float(s1.pose[2])) < 1e-3
  assert not bool(s1.collided)
  s2 = step(s1, 1)
  assert abs(math.degrees(float(s2.pose[2] - s1.pose[2])) - 10.0) < 0.05
  assert float(jnp.linalg.norm(s2.pose[:2] - s1.pose[:2])) < 2e-3
  s3 = step(s2, 2)
  assert abs(math.degrees(float(s3.pose[2] - s2.pose[2])) + 10.0) < 0.05


def test_wall_stops_and_slides(quiet_env):
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())
  # Face +y at x = 2.6 (clear of furniture) and drive into the wall at y = 4.0.
  pose = jnp.array([2.6, 3.3, math.pi / 2], jnp.float32)
  s = s.replace(pose=pose, data=s.data.replace(qpos=pose))
  for _ in range(6):
    s = step(s, 0)
  assert bool(s.collided)
  assert float(s.pose[1]) + 0.18 < 4.0 + 0.01          # at most 1 cm into the wall
  assert float(s.pose[1]) + 0.18 > 4.0 - 0.03          # and stopped at it
  # At 60 deg to the wall it slides along it (x keeps growing) instead of sticking.
  for _ in range(3):
    s = step(s, 2)
  x0 = float(s.pose[0])
  for _ in range(3):
    s = step(s, 0)
  assert float(s.pose[0]) - x0 > 0.3


def _min_clearance(scene, xy):
  c, h, yaw = (np.asarray(scene.obstacle_center), np.asarray(scene.obstacle_half),
               np.asarray(scene.obstacle_yaw))
  used = h[:, 0] > 0
  rel = xy[None] - c[used]
  cy, sy = np.cos(yaw[used]), np.sin(yaw[used])
  local = np.stack([cy * rel[:, 0] + sy * rel[:, 1], -sy * rel[:, 0] + cy * rel[:, 1]], -1)
  return np.linalg.norm(np.maximum(np.abs(local) - h[used], 0), axis=-1).min()


def test_random_actions_never_end_inside_geometry():
  """10,240 random actions over 32 apartments (320 each): never inside a wall or an object."""
  env = Batched(LocoBotEnv(EnvConfig(camera=CameraConfig(width=8, rows=8))))
  scenes = generate.generate_batch("small", "train", range(32))
  keys = jax.random.split(jax.random.PRNGKey(3), 32)

  @jax.jit
  def run(keys, scenes):
    s = env.reset(keys, scenes)
    def body(s, k):
      # Biased to forward so robots reach walls and furniture often.
      a = jax.random.choice(k, 3, (32,), p=jnp.array([0.6, 0.2, 0.2]))
      s = env.move(s, a)
      return s, (s.pose, s.data.qvel)
    _, (poses, qvel) = jax.lax.scan(body, s, jax.random.split(keys[0], 320))
    return poses, qvel

  poses, qvel = jax.device_get(run(keys, scenes))
  assert np.isfinite(poses).all() and np.isfinite(qvel).all()
  worst = min(_min_clearance(jax.tree.map(lambda x: x[b], scenes), poses[t, b, :2])
              for b in range(32) for t in range(0, 320, 4))
  assert worst > 0.18 - 0.015, f"bumper {0.18 - worst:.3f} m inside an obstacle"


def test_same_key_same_trajectory_and_noise_matters():
  env = LocoBotEnv(EnvConfig(camera=SMALL_CAM))
  scene = jax.tree.map(jnp.asarray, toy_scene())

  @jax.jit
  def run(key):
    s = env.reset(key, scene)
    s, poses = jax.lax.scan(lambda s, a: (env.step(s, a), (s.pose, s.odometry)), s,
                            jnp.array([0, 0, 1, 0, 2, 0, 0, 1] * 3))
    return poses
  a, b, c = run(jax.random.PRNGKey(5)), run(jax.random.PRNGKey(5)), run(jax.random.PRNGKey(6))
  np.testing.assert_array_equal(a[0], b[0]); np.testing.assert_array_equal(a[1], b[1])
  assert not np.array_equal(a[0], c[0])
  assert not np.allclose(a[0], a[1])  # odometry drifts from the true pose under noise


def test_second_step_does_not_recompile(quiet_env):
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())
  s = step(s, 0)
  other = jax.tree.map(lambda x: x.copy(), toy_scene(room=(1.0, 1.0, 4.5, 3.8)))
  s2 = reset(jax.random.PRNGKey(1), other)  # a different apartment, same shapes
  before = step._cache_size()
  step(s, 1); step(s2, 0); step(s2, 2)
  assert step._cache_size() == before


def test_out_of_range_action_is_a_noop(quiet_env):
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())
  for bad in (-1, 3, 99):
    n = step(s, bad)
    np.testing.assert_allclose(np.asarray(n.pose), np.asarray(s.pose), atol=1e-5)
    assert bool(n.invalid_action) and int(n.step) == 1
  assert not bool(step(s, 0).invalid_action)


@pytest.mark.parametrize("kwargs, name", [
    (dict(robot_radius=2.0), "robot_radius"), (dict(substeps=0), "substeps"),
    (dict(forward_step=-0.1), "forward_step"), (dict(num_contact_slots=0), "num_contact_slots")])
def test_bad_settings_fail_at_construction(kwargs, name):
  with pytest.raises(ValueError, match=name):
    EnvConfig(**kwargs)


def test_bad_camera_and_noise_settings():
  with pytest.raises(ValueError, match="hfov"):
    CameraConfig(hfov_deg=200)
  with pytest.raises(ValueError, match="depth range"):
    CameraConfig(min_depth=5.0, max_depth=1.0)
  with pytest.raises(ValueError, match="noise.sensor_xy"):
    NoiseConfig(sensor_xy=-1.0)
  with pytest.raises(TypeError, match="EnvConfig"):
    LocoBotEnv({"substeps": 4})


def test_episode_limit_and_auto_reset():
  env = Batched(AutoReset(EpisodeLimit(LocoBotEnv(QUIET), episode_length=3)))
  scenes = jax.tree.map(lambda x: np.stack([x, x]), toy_scene())
  s = env.reset(jax.random.split(jax.random.PRNGKey(0), 2), scenes)
  assert not bool(s.done.any()) and int(s.info["episodes"][0]) == 0
  step = jax.jit(env.step)
  for t in range(3):
    s = step(s, jnp.zeros(2, jnp.int32))
    assert bool(s.done.all()) == (t == 2) and bool(s.truncation.all()) == (t == 2)
  assert int(s.info["episodes"][0]) == 1
  assert int(s.step[0]) == 0 and int(s.path_length[0]) == 0
  # The fresh episode was observed: its explored map holds only the first frame's cells,
  # and the step that ended the old episode rewards nothing (its last frame is never seen).
  assert 0 < int(s.explored[0].sum())
  assert float(s.reward[0]) == 0.0
  np.testing.assert_allclose(
      np.asarray(s.metrics["area_seen_m2"]),
      np.asarray(jax.vmap(ground_truth.area_seen)(s.explored, s.scene.occupancy)))
  s = step(s, jnp.zeros(2, jnp.int32))
  assert not bool(s.done.any()) and int(s.step[0]) == 1


def test_reward_is_the_area_each_frame_adds():
  env = LocoBotEnv(QUIET)
  scene = toy_scene()
  s = jax.jit(env.reset)(jax.random.PRNGKey(0), scene)
  assert float(s.reward) == 0.0   # no action led to the first frame
  step = jax.jit(env.step)
  total = float(s.metrics["area_seen_m2"])
  for action in (1, 1, 0):
    before = float(ground_truth.area_seen(s.explored, scene.occupancy))
    s = step(s, action)
    after = float(ground_truth.area_seen(s.explored, scene.occupancy))
    assert float(s.reward) == pytest.approx(after - before, abs=1e-6)
    total += float(s.reward)
  assert total == pytest.approx(float(s.metrics["area_seen_m2"]), abs=1e-5)
  assert not bool(s.done) and not bool(s.truncation)   # the bare env never ends episodes


def test_ground_truth_map_matches_geometry():
  for index in range(3):
    scene = generate.generate_scene("small", "val", index)
    occ = np.asarray(scene.occupancy)
    again = ground_truth.rasterise_occupancy(scene)
    # Obstacles agree exactly; free vs outside may differ only on cells the rooms' rectangle
    # edges cut (cell-centre rule on the boundary).
    assert ((occ == types.OCC_OBSTACLE) == (again == types.OCC_OBSTACLE)).mean() > 0.999
    assert (occ == again).mean() > 0.995
    np.testing.assert_allclose(float(scene.free_area),
                               (occ == types.OCC_FREE).sum() * types.CELL_SIZE**2, rtol=1e-6)


def test_explored_area_and_visible_objects():
  env = LocoBotEnv(EnvConfig(noise=NoiseConfig(scale=0.0)))
  scene = toy_scene()
  s = env.reset(jax.random.PRNGKey(0), scene)  # at (2, 2) facing +x
  seen = np.asarray(s.explored)
  # The cells just ahead on the floor are seen, the ones behind the robot are not.
  ahead = (int(2.0 / 0.05), int(3.2 / 0.05))  # floor visible from 0.88 m on
  behind = (int(2.0 / 0.05), int(1.3 / 0.05))
  assert seen[ahead] and not seen[behind]
  area = float(ground_truth.area_seen(s.explored, scene.occupancy))
  assert 0.5 < area < float((np.asarray(scene.occupancy) > 0).sum() * 0.0025)
  frac = np.asarray(s.visible_fraction)
  inst = np.asarray(s.obs["instance"])
  for i in range(1, 4):
    assert frac[i] == pytest.approx((inst == i).mean(), abs=1e-6)
  assert frac[0] == 0.0
