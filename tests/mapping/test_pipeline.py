"""The per-step mapping pipeline (`navigator_maps.map_step`) on GT-consistent inputs.

A short noise-free scripted rollout in a small validation apartment: with true depth and exact
odometry the estimated pose must equal the true one (map frame) and the global map must agree
with the ground-truth occupancy over the area the agent saw.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore import geometry
from jaxplore.mapping import metrics, navigator_maps as nm, registration as reg

from jaxplore.scenes import generate
from jaxplore.sim import env as env_lib
from jaxplore.nav import scripted

STEPS = 40


@pytest.fixture(scope="module")
def rollout():
  """(scene, start pose, true map-frame poses [T+1, 3], final MapState, explored [G, G])."""
  scene = jax.tree.map(jnp.asarray, generate.generate_scene("small", "val", 0))
  env = env_lib.LocoBotEnv(env_lib.EnvConfig(noise=env_lib.NoiseConfig(scale=0.0)))
  cfg = nm.NavMapConfig(camera=env.config.camera)
  step = functools.partial(nm.map_step, cfg=cfg)

  @jax.jit
  def run(key):
    st = env.reset(key, scene)
    ms = step(nm.init_map_state(st.odometry, cfg), st.obs, st.odometry)

    def body(c, k):
      st, ps, ms = c
      action, ps = scripted.act(ps, st.obs["depth"], k, env.config.camera)
      st = env.step(st, action)
      ms = step(ms, st.obs, st.odometry)
      return (st, ps, ms), (st.pose, ms.pose)

    start = st.pose
    (st, _, ms), (poses, est) = jax.lax.scan(body, (st, scripted.init(), ms),
                                             jax.random.split(key, STEPS))
    return start, poses, est, ms, st.explored

  start, poses, est, ms, explored = run(jax.random.PRNGKey(0))
  return scene, start, poses, est, ms, explored, cfg


def test_noise_free_odometry_gives_exact_pose(rollout):
  _, start, poses, est, ms, _, _ = rollout
  true = geometry.world_to_map_pose(poses, start)
  assert float(jnp.max(jnp.linalg.norm(est[:, :2] - true[:, :2], axis=-1))) < 1e-3
  assert float(jnp.max(jnp.abs(geometry.wrap_angle(est[:, 2] - true[:, 2])))) < 1e-4
  assert int(ms.step) == STEPS + 1
  # The robot moved: the test is not passing on a standstill.
  assert float(jnp.linalg.norm(true[-1, :2])) > 0.5


def test_global_map_matches_ground_truth(rollout):
  scene, start, _, _, ms, explored, cfg = rollout
  assert ms.global_map.dtype == jnp.uint8
  gt = reg.gt_occupancy_to_global(scene.occupancy, start, cfg.global_)
  # The env's GT explored grid (true depth, ray-traced) moved into the map frame: where the
  # agent looked. The projection leaves cells it has no floor point for unknown (the floor is
  # out of view within ~0.9 m of the camera, obstacle interiors are hidden), so the map is
  # judged where it claims knowledge inside the seen area, and its coverage separately.
  seen = reg.gt_occupancy_to_global(explored.astype(jnp.uint8), start, cfg.global_) > 0
  known = reg.decode_map(ms.global_map)[..., 1] > 0.5
  q = metrics.map_quality(ms.global_map, gt, cfg.global_.cell_size, valid=seen & known)
  # Generator v2, small/val 0: iou 0.72, free 0.97, occupied 0.47 (scenes 0-3 of small/val:
  # occupied 0.47-0.85, mean 0.68; walls are 1-2 cells thin, so a one-cell slip halves it).
  assert float(q["iou"]) > 0.65, q
  assert float(q["iou_free"]) > 0.9, q
  assert float(q["iou_occupied"]) > 0.4, q
  assert float(jnp.sum(seen & known)) > 0.4 * float(jnp.sum(seen))
  area = metrics.area_seen(ms.global_map[..., 1], gt, cfg.global_.cell_size)
  assert float(area["as_m2"]) > 5.0
  # Nothing mapped outside the apartment (sign/axis slips would put it there).
  assert float(jnp.mean((gt[known] != 0).astype(jnp.float32))) > 0.97


def test_vmap_matches_single_agent():
  """Two agents under vmap equal two single calls (the neural path under vmap is covered by
  tests/test_explore_mapping.py's bench run)."""
  cfg = nm.NavMapConfig()
  depth = jax.random.uniform(jax.random.key(1), (2, 128, 128), minval=0.5, maxval=4.0)
  obs = dict(rgb=jnp.zeros((2, 128, 128, 3), jnp.uint8), depth=depth)
  odo0 = jnp.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
  odo1 = geometry.compose(odo0, jnp.array([[0.25, 0.0, 0.0], [0.0, 0.0, 0.17]]))
  single = jax.jit(functools.partial(nm.map_step, cfg=cfg))
  step = jax.jit(jax.vmap(functools.partial(nm.map_step, cfg=cfg)))
  ms = jax.vmap(nm.init_map_state, in_axes=(0, None))(odo0, cfg)
  ms = step(step(ms, obs, odo0), obs, odo1)
  np.testing.assert_allclose(ms.pose, [[0.25, 0.0, 0.0], [0.0, 0.0, 0.17]], atol=1e-5)
  for b in range(2):
    ob = jax.tree.map(lambda x: x[b], obs)
    m1 = nm.init_map_state(odo0[b], cfg)
    m1 = single(single(m1, ob, odo0[b]), ob, odo1[b])
    np.testing.assert_allclose(m1.pose, ms.pose[b], atol=1e-5)
    np.testing.assert_array_equal(m1.global_map, ms.global_map[b])


def test_pose_estimator_reference_is_the_configured_map():
  """pose_reference='previous' hands the pose estimator l_{t-1}; 'global' the global map seen
  from omega_{t-1} (`registration.global_to_local`), which already holds l_{t-1}."""
  depth = jax.random.uniform(jax.random.key(2), (128, 128), minval=0.5, maxval=4.0)
  obs = dict(rgb=jnp.zeros((128, 128, 3), jnp.uint8), depth=depth)
  odo0 = jnp.zeros(3)
  odo1 = jnp.array([0.25, 0.0, 0.0])
  # A pose "estimator" that reports the mass of its reference in the forward motion.
  pose_fn = lambda _, ref, local, delta: delta.at[0].add(1e-6 * jnp.sum(ref))
  for reference in ("previous", "global"):
    cfg = nm.NavMapConfig(pose_reference=reference)
    step = jax.jit(functools.partial(nm.map_step, cfg=cfg, pose_fn=pose_fn))
    ms0 = step(nm.init_map_state(odo0, cfg), obs, odo0, {"pose": None})
    # Something mapped earlier, 10 cells behind: in the global map, not in l_{t-1}.
    c = cfg.global_.centre
    ms0 = ms0.replace(global_map=ms0.global_map.at[c - 2:c + 3, c - 12:c - 10].set(255))
    ms1 = step(ms0, obs, odo1, {"pose": None})
    expected = {"previous": jnp.sum(ms0.prev_local),
                "global": jnp.sum(reg.global_to_local(ms0.global_map, ms0.pose, cfg.local,
                                                      cfg.global_))}
    assert float(expected["global"]) > float(expected["previous"]) + 10
    np.testing.assert_allclose(ms1.pose[0] - 0.25, 1e-6 * float(expected[reference]),
                               rtol=1e-3, err_msg=reference)
  with pytest.raises(ValueError, match="pose_reference"):
    nm.NavMapConfig(pose_reference="map")
