"""The MJX LoCoBot env: motion, collisions, determinism, compile-once, errors."""
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.scenes import generate, types
from jaxplore.sim import env as env_module
from jaxplore.sim import ground_truth
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig
from jaxplore.sim.render import render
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
    assert bool(s.collided)   # sliding: the motion along the heading falls far short
  assert float(s.pose[0]) - x0 > 0.3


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
  for bad in (-1, 3, 99, -(2**31), 2**31 - 1):
    n = step(s, bad)
    np.testing.assert_array_equal(np.asarray(n.pose), np.asarray(s.pose))   # not one ulp
    assert bool(n.invalid_action) and not bool(n.collided) and int(n.step) == 1
    assert float(n.path_length) == 0.0
  assert not bool(step(s, 0).invalid_action)


@pytest.mark.parametrize("action, row", [
    (0, 0), (1, 1), (2, 2), (np.int8(2), 2), (np.uint8(1), 1), (np.int64(0), 0),
    (-1, 3), (3, 3), (np.uint8(255), 3), (np.int64(2**33), 3), (np.int64(2**32), 3),
    (2**70, 3), (jnp.int32(7), 3), (np.array(1), 1)])
def test_action_rule_concrete(action, row):
  """Outside jit the value is judged before any cast: 2**33 and 2**32 do not wrap to 0."""
  got_row, valid = env_module.action_row(action)
  assert int(got_row) == row and bool(valid) == (row < 3)


@pytest.mark.parametrize("action", [1.7, 1.0, np.float32(0.0), float("nan"), np.nan, True,
                                    np.bool_(False), np.array(2.0), jnp.float32(1.0), 1 + 0j])
def test_non_integer_action_refused_outside_jit(action):
  with pytest.raises(TypeError, match="action must be an integer"):
    env_module.action_row(action, "LocoBotEnv.step")


def test_non_integer_action_is_a_flagged_noop_inside_jit():
  env = LocoBotEnv(QUIET)
  motion = jax.jit(env._commanded_motion)
  key = jax.random.PRNGKey(0)
  for action in (jnp.float32(1.0), jnp.float32(0.0), jnp.float32(jnp.nan), jnp.bool_(True),
                 jnp.float16(2.0)):
    delta, valid = motion(action, key)
    assert not bool(valid) and np.all(np.asarray(delta) == 0.0), action.dtype
  for action, ok in ((jnp.int32(1), True), (jnp.int32(-4), False), (jnp.uint8(2), True),
                     (jnp.int16(3), False)):
    assert bool(motion(action, key)[1]) == ok
  with jax.enable_x64(True):  # traced int64 compared in its own dtype: 2**33 is not 0
    row, valid = jax.jit(env_module.action_row)(np.int64(2**33))
    assert int(row) == 3 and not bool(valid)


def test_action_shape_checked(quiet_env):
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())
  for bad in (np.zeros(2, np.int32), jnp.zeros((1,), jnp.int32), [0]):
    with pytest.raises(ValueError, match=r"action must have shape \(\), got \((2|1),\)"):
      env.step(s, bad)
  with pytest.raises(ValueError, match="Batched / jax.vmap"):
    jax.jit(env.step)(s, jnp.zeros(4, jnp.int32))    # static shapes: refused in jit too
  with pytest.raises(TypeError, match="action must be an integer"):
    env.step(s, 1.7)


def _at(s, pose):
  pose = jnp.asarray(pose, jnp.float32)
  return s.replace(pose=pose, odometry=pose, data=s.data.replace(qpos=pose))


def test_collided_means_the_motion_was_blocked(quiet_env):
  """Against the wall y = 4.0 (bumper 1 mm from it): a no-op and a turn are not collisions,
  driving into the wall is, driving along it is not."""
  env, reset, step = quiet_env
  s = reset(jax.random.PRNGKey(0), toy_scene())
  facing = _at(s, (2.6, 4.0 - 0.18 - 0.001, math.pi / 2))
  for noop in (5, -1):
    n = step(facing, noop)
    assert not bool(n.collided) and bool(n.invalid_action) and int(n.collisions) == 0
  n = step(facing, 0)
  assert bool(n.collided) and int(n.collisions) == 1
  assert float(n.pose[1]) + 0.18 < 4.0 + 0.01            # blocked, at most 1 cm in
  for turn in (1, 2):
    n = step(facing, turn)
    assert not bool(n.collided)
    assert abs(abs(math.degrees(float(n.pose[2] - facing.pose[2]))) - 10.0) < 0.05
  along = _at(s, (2.2, 4.0 - 0.18 - 0.001, 0.0))         # touching, heading along the wall
  n = step(along, 0)
  assert not bool(n.collided) and float(n.pose[0]) - 2.2 > 0.24


@pytest.mark.parametrize("kwargs, name", [
    (dict(robot_radius=2.0), "robot_radius"), (dict(substeps=0), "substeps"),
    (dict(forward_step=-0.1), "forward_step"), (dict(num_contact_slots=0), "num_contact_slots"),
    (dict(mass=math.nan), "EnvConfig.mass=nan must be finite"),
    (dict(drive_gain=math.inf), "EnvConfig.drive_gain=inf must be finite"),
    (dict(max_speed_factor=math.inf), "max_speed_factor"),
    (dict(timestep=-math.inf), "timestep"), (dict(substeps=6.0), "substeps=6.0 must be an int"),
    (dict(turn_gain=0.0), "turn_gain"), (dict(blocked_tolerance_m=0.3), "blocked_tolerance_m")])
def test_bad_settings_fail_at_construction(kwargs, name):
  with pytest.raises(ValueError, match=name):
    EnvConfig(**kwargs)


@pytest.mark.parametrize("make, kwargs, name", [
    (NoiseConfig, dict(scale=math.nan), "noise.scale=nan must be finite"),
    (NoiseConfig, dict(sensor_yaw=math.inf), "noise.sensor_yaw=inf"),
    (NoiseConfig, dict(turn_yaw="1"), "noise.turn_yaw='1' must be a real number"),
    (CameraConfig, dict(max_depth=math.inf), "camera.max_depth=inf must be finite"),
    (CameraConfig, dict(height=math.nan), "camera.height=nan"),
    (CameraConfig, dict(hfov_deg=math.nan), "camera.hfov_deg"),
    (CameraConfig, dict(width=128.5), "camera.width=128.5 must be an int"),
    (CameraConfig, dict(box_budget=True), "camera.box_budget=True must be an int")])
def test_nan_and_inf_refused_in_configs(make, kwargs, name):
  with pytest.raises(ValueError, match=re.escape(name)):
    make(**kwargs)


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
  s = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2), scenes)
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


def test_reward_is_the_area_each_frame_adds(quiet_env):
  env, reset, step = quiet_env     # the module's compiled reset and step (same config)
  scene = toy_scene()
  s = reset(jax.random.PRNGKey(0), scene)
  assert float(s.reward) == 0.0   # no action led to the first frame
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


def test_scene_shapes_checked():
  env = LocoBotEnv(QUIET)
  key = jax.random.PRNGKey(0)
  scene = toy_scene()
  two = jax.tree.map(lambda x: np.stack([x, x]), scene)
  for fn in (env.reset, env.start, jax.jit(env.start)):
    with pytest.raises(ValueError, match=r"leading batch axis of 2 .*Batched / jax.vmap"):
      fn(key, two)
  bad = scene.replace(obstacle_yaw=np.zeros(5, np.float32))
  with pytest.raises(ValueError, match=re.escape(
      "scene.obstacle_yaw must have shape [NO] with NO=12 (from obstacle_center) "
      "(one apartment), got (5,)")):
    env.start(key, bad)
  with pytest.raises(ValueError, match=re.escape("scene.occupancy must have shape [G, G]")):
    env.start(key, scene.replace(occupancy=np.zeros((128, 64), np.uint8)))
  with pytest.raises(TypeError, match="must be a jaxplore.scenes.types.Scene"):
    env.start(key, {"occupancy": np.zeros((4, 4))})


def test_render_checks_pose_and_budget_and_blanks_nan_poses():
  scene = toy_scene()
  cam = CameraConfig(width=8, rows=8)
  fn = jax.jit(render, static_argnums=2)
  for pose, got in ((np.zeros(2, np.float32), r"\(2,\)"), (np.zeros((4, 3), np.float32),
                                                          r"\(4, 3\); for a batch use")):
    for call in (render, fn):
      with pytest.raises(ValueError, match=r"render: pose must have shape \(3,\), got " + got):
        call(scene, pose, cam)
  with pytest.raises(ValueError, match="camera.box_budget=17 exceeds the scene's 16 box slots"):
    render(scene, np.array([2.0, 2.0, 0.0], np.float32), CameraConfig(width=8, rows=8,
                                                                      box_budget=17))
  ok = fn(scene, np.array([2.0, 2.0, 0.0], np.float32), cam)
  assert np.asarray(ok["category"]).min() > 0 and np.asarray(ok["rgb"]).max() > 0
  for bad in ((np.nan, 2.0, 0.0), (2.0, 2.0, np.inf), (np.nan,) * 3):
    out = fn(scene, np.array(bad, np.float32), cam)
    for k in ("rgb", "depth", "category", "instance"):   # the void frame, by rule
      assert not np.asarray(out[k]).any(), (bad, k)


@pytest.mark.parametrize("index", [True, False, np.bool_(True), 1.0, "1"])
def test_scene_index_must_be_an_int(index):
  with pytest.raises(TypeError, match="scene index must be an int"):
    generate.generate_scene("small", "train", index)
  with pytest.raises(TypeError, match="scene index must be an int"):
    generate.generate_batch("small", "train", [0, index])
