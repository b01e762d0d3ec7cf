"""The JAX ray caster against MuJoCo's own C ray cast (mj_ray) on the same geometry."""
import jax
import mujoco
import numpy as np
import pytest

from jaxplore.scenes import types
from jaxplore.sim import mjcf
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.render import render
from toy_scene import toy_scene


def _mj_ray_frame(model, data, pose, camera):
  """z-depth and (category, instance) per pixel by mj_ray with the camera's ray directions."""
  x_n, y_n = camera.normalised_coords()
  c, s = np.cos(pose[2]), np.sin(pose[2])
  fwd, left = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
  eye = np.array([pose[0], pose[1], camera.height])
  depth = np.zeros((camera.rows, camera.width)); names = np.empty((camera.rows, camera.width), object)
  geomid = np.zeros(1, np.int32)
  for r in range(camera.rows):
    for k in range(camera.width):
      vec = fwd - x_n[k] * left - y_n[r] * np.array([0, 0, 1.0])
      depth[r, k] = mujoco.mj_ray(model, data, eye, vec, None, 1, -1, geomid)
      names[r, k] = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geomid[0])
  return depth, names


def _labels(scene, names):
  cat = np.zeros(names.shape, np.int32); inst = np.zeros(names.shape, np.int32)
  for idx, name in np.ndenumerate(names):
    if name.startswith("box"):
      i = int(name[3:]); cat[idx], inst[idx] = scene.box_category[i], scene.box_instance[i]
    elif name.startswith("cyl"):
      i = int(name[3:]); cat[idx], inst[idx] = scene.cyl_category[i], scene.cyl_instance[i]
    elif name == "floor":
      cat[idx] = types.CATEGORY_FLOOR
    elif name == "ceiling":
      cat[idx] = types.CATEGORY_CEILING
  return cat, inst


@pytest.mark.parametrize("pose", [(2.0, 2.0, 0.3), (4.2, 3.3, -2.4), (1.4, 1.3, 1.2)])
def test_matches_mj_ray(pose):
  scene = toy_scene()
  camera = CameraConfig(width=24, rows=18, hfov_deg=90.0, max_depth=50.0, min_depth=0.0)
  model = mujoco.MjModel.from_xml_string(mjcf.apartment_xml(scene, collision_geoms=False))
  data = mujoco.MjData(model); mujoco.mj_forward(model, data)
  pose = np.array(pose, np.float32)
  ours = jax.jit(render, static_argnums=2)(scene, pose, camera)
  depth, names = _mj_ray_frame(model, data, pose, camera)
  cat, inst = _labels(scene, names)
  np.testing.assert_allclose(np.asarray(ours["depth"]), depth, atol=1e-3, rtol=1e-4)
  # Ids may differ only where two surfaces meet within the depth tolerance (an edge pixel).
  agree = (np.asarray(ours["category"]) == cat) & (np.asarray(ours["instance"]) == inst)
  assert agree.mean() > 0.99, agree.mean()


def test_random_rays_generated_scene():
  """Random poses in a generated apartment, every pixel of a coarse camera."""
  from jaxplore.scenes import generate
  scene = generate.generate_scene("small", "val", 0)
  camera = CameraConfig(width=16, rows=12, hfov_deg=90.0, max_depth=50.0, min_depth=0.0)
  model = mujoco.MjModel.from_xml_string(mjcf.apartment_xml(scene, collision_geoms=False))
  data = mujoco.MjData(model); mujoco.mj_forward(model, data)
  rng = np.random.default_rng(0)
  fn = jax.jit(render, static_argnums=2)
  for pose in scene.start_pose[rng.choice(len(scene.start_pose), 4, replace=False)]:
    pose = np.array([pose[0], pose[1], rng.uniform(-np.pi, np.pi)], np.float32)
    ours = fn(scene, pose, camera)
    depth, names = _mj_ray_frame(model, data, pose, camera)
    cat, inst = _labels(scene, names)
    np.testing.assert_allclose(np.asarray(ours["depth"]), depth, atol=2e-3, rtol=1e-4)
    agree = (np.asarray(ours["category"]) == cat) & (np.asarray(ours["instance"]) == inst)
    assert agree.mean() > 0.98


def test_depth_range_rule():
  scene = toy_scene()
  camera = CameraConfig(width=32, rows=32, min_depth=0.1, max_depth=2.0)
  out = render(scene, np.array([2.0, 2.0, 0.0], np.float32), camera)
  d = np.asarray(out["depth"])
  assert ((d == 0) | ((d >= 0.1) & (d <= 2.0))).all() and (d == 0).any() and (d > 0).any()
  assert out["rgb"].dtype == np.uint8 and out["rgb"].shape == (32, 32, 3)


def test_box_culling_is_exact_within_budget():
  """Culling to the boxes some ray can hit changes nothing while they fit the budget."""
  from jaxplore.scenes import generate
  from jaxplore.sim.render import _box_intervals, _ray_directions, _visible_boxes
  import dataclasses
  import jax.numpy as jnp
  scene = jax.tree.map(jnp.asarray, generate.generate_scene("small", "val", 3))
  exact_cam = CameraConfig(width=48, rows=48)
  culled_cam = dataclasses.replace(exact_cam, box_budget=128)
  exact = jax.jit(render, static_argnums=2)
  for pose in np.asarray(scene.start_pose)[:6]:
    a, b = exact(scene, pose, exact_cam), exact(scene, pose, culled_cam)
    eye = jnp.array([pose[0], pose[1], exact_cam.height])
    horizontal, slope = _ray_directions(jnp.asarray(pose), exact_cam)
    _, _, h_in, h_out, _, _, v_in, v_out = _box_intervals(scene, eye, horizontal, slope)
    hittable = int((jnp.any((h_in <= h_out) & (h_out > 0), 0)
                    & jnp.any((v_in <= v_out) & (v_out > 0), 0)).sum())
    assert hittable <= 128, hittable  # the budget holds in this apartment, so culling is exact
    # Equal but where two coincident surfaces tie (a wall and a frame flush with it): the slot
    # order differs after culling, so the tie may break the other way, a few ulp apart
    # (6e-7 m at 0.38 m measured on small/val/3).
    np.testing.assert_allclose(np.asarray(a["depth"]), np.asarray(b["depth"]), rtol=1e-5)
    for k in ("category", "instance"):
      same = (np.asarray(a[k]) == np.asarray(b[k])).reshape(48 * 48, -1).all(-1)
      assert same.mean() > 0.995, (k, same.mean())
    # Colour may also differ where two boxes of one category coincide (overlapping wall runs
    # at a junction, each with its own paint jitter): a tie, same category and depth.
    other = (np.asarray(a["rgb"]) != np.asarray(b["rgb"])).any(-1)
    tie = (np.asarray(a["category"]) == np.asarray(b["category"])) & np.isclose(
        np.asarray(a["depth"]), np.asarray(b["depth"]), rtol=1e-5)
    assert np.all(tie[other]) and other.mean() < 0.02, other.mean()
