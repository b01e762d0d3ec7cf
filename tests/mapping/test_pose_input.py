"""`NavMapConfig.pose_input`: what the pose estimator of `navigator_maps.map_step` sees.

With "projection" the pose estimator sees only the depth projection (and a global map of
projections, `MapState.pose_map`), whatever the mapper returns; with "local" (default) it
sees the mapper's maps, as before the setting existed, and no pose map is kept.
"""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore import geometry
from jaxplore.mapping import navigator_maps as nm, pose as pose_lib
from jaxplore.mapping.projection import LocalMapConfig, project_depth
from jaxplore.mapping.registration import (GlobalMapConfig, global_to_local,
                                           register_local_map)

from jaxplore.scenes import generate
from jaxplore.sim import env as env_lib
from jaxplore.nav import scripted

STEPS = 8
# Small maps: 3 m local window, 15 m global map (the robot moves < 2 m in STEPS steps).
LOCAL = LocalMapConfig(size=61)
GLOBAL = GlobalMapConfig(size=301)


def _scan_match_fn(local_cfg):
  """The parameter-free scan-matching PoseFn, as `explore.load_mapping('scan-match')`."""
  sm_cfg = pose_lib.ScanMatchConfig()
  return lambda _, ref, local, delta: pose_lib.scan_match_delta(ref, local, delta, sm_cfg,
                                                                local_cfg)


def _constant_map(_, rgb, depth):
  """A 'mapper' whose maps have nothing to do with the view: obstacle 0.5, explored 0.9."""
  return jnp.stack([jnp.full((LOCAL.size, LOCAL.size), 0.5),
                    jnp.full((LOCAL.size, LOCAL.size), 0.9)], -1)


def _soft_map(_, rgb, depth):
  """A soft 'mapper' that still follows the view: the projection squeezed into [0.2, 0.8]."""
  return 0.2 + 0.6 * project_depth(depth, env_lib.EnvConfig().camera, LOCAL)


@pytest.fixture(scope="module")
def episode():
  """Observations {'rgb' [T+1, ...], 'depth' [T+1, H, W]} and odometry [T+1, 3] of a noisy
  scripted rollout in a small validation apartment (noise on, so the scan matcher has
  something to correct)."""
  scene = jax.tree.map(jnp.asarray, generate.generate_scene("small", "val", 0))
  env = env_lib.LocoBotEnv(env_lib.EnvConfig())

  @jax.jit
  def run(key):
    st = env.reset(key, scene)

    def body(c, k):
      st, ps = c
      action, ps = scripted.act(ps, st.obs["depth"], k, env.config.camera)
      st = env.step(st, action)
      return (st, ps), (st.obs["rgb"], st.obs["depth"], st.odometry)

    _, (rgb, depth, odo) = jax.lax.scan(body, (st, scripted.init()),
                                        jax.random.split(key, STEPS))
    cat = lambda a, b: jnp.concatenate([a[None], b])
    return dict(rgb=cat(st.obs["rgb"], rgb), depth=cat(st.obs["depth"], depth)), \
        cat(st.odometry, odo)

  obs, odo = run(jax.random.PRNGKey(0))
  return obs, odo, env.config.camera


def _run(step, init, obs, odo):
  """Scans `step` (state, obs, odometry) -> state over the episode: (poses [T+1, 3], final
  state). Jitted with the initial state donated, as explore's chunks."""
  @functools.partial(jax.jit, donate_argnums=0)
  def run(ms, obs, odo):
    def body(ms, x):
      ms = step(ms, dict(rgb=x[0], depth=x[1]), x[2])
      return ms, ms.pose
    return jax.lax.scan(body, ms, (obs["rgb"], obs["depth"], odo))

  ms, poses = run(init, obs, odo)
  return poses, ms


def _old_map_step(state, obs, odometry, params, *, cfg, map_fn, pose_fn):
  """map_step as it was before `pose_input` (the reference for pose_input='local')."""
  odometry = jnp.asarray(odometry, jnp.float32)
  local = nm.local_map(obs, params, cfg=cfg, map_fn=map_fn)
  sensor_delta = geometry.relative(state.prev_odometry, odometry)
  if cfg.pose_reference == "global":
    reference = global_to_local(state.global_map, state.pose, cfg.local, cfg.global_)
  else:
    reference = state.prev_local
  delta = pose_fn(params["pose"], reference, local, sensor_delta)
  delta = jnp.where(state.step > 0, delta, 0.0).astype(jnp.float32)
  pose = geometry.compose(state.pose, delta)
  global_map = register_local_map(state.global_map, local, pose, cfg.local, cfg.global_)
  return nm.MapState(global_map=global_map, pose=pose, prev_local=local,
                     prev_odometry=odometry, step=state.step + 1)


def test_projection_input_pose_ignores_the_mapper(episode):
  """pose_input='projection' with a mapper of constant maps gives the same trajectory as the
  geometric mapper + scan matching, for both references: the pose estimator sees only the
  projection (and the projections' global map, or the previous projection)."""
  obs, odo, camera = episode
  pose_fn = _scan_match_fn(LOCAL)
  params = {"mapper": None, "pose": None}
  geo_global = None
  for reference in ("global", "previous"):
    geo = nm.NavMapConfig(camera=camera, local=LOCAL, global_=GLOBAL, pose_reference=reference)
    geo_poses, geo_ms = _run(functools.partial(nm.map_step, params={"pose": None}, cfg=geo,
                                               pose_fn=pose_fn),
                             nm.init_map_state(odo[0], geo), obs, odo)
    cfg = dataclasses.replace(geo, pose_input="projection")
    ms0 = nm.init_map_state(odo[0], cfg)
    assert ms0.pose_map.shape == ms0.global_map.shape
    assert ms0.pose_map.dtype == ms0.global_map.dtype
    poses, ms = _run(functools.partial(nm.map_step, params=params, cfg=cfg,
                                       map_fn=_constant_map, pose_fn=pose_fn),
                     ms0, obs, odo)
    np.testing.assert_allclose(poses, geo_poses, atol=1e-6, err_msg=reference)
    # The pose map is the geometric pipeline's global map, prev_local its last projection;
    # the global map holds the mapper's maps.
    np.testing.assert_array_equal(ms.pose_map, geo_ms.global_map, err_msg=reference)
    np.testing.assert_array_equal(ms.prev_local, geo_ms.prev_local, err_msg=reference)
    assert not np.array_equal(ms.global_map, ms.pose_map)
    # The mapper's constant 0.5 never makes a sure obstacle; the binary projection does.
    assert int(ms.global_map[..., 0].max()) <= 128 and int(ms.pose_map[..., 0].max()) == 255
    assert int(jnp.sum(ms.global_map[..., 1] > 0)) > 0
    if reference == "global":
      geo_global = geo_poses
  # The test is not passing on an idle pose estimator: scan matching moved the estimate off
  # raw odometry (by 4 cm / 1.4 deg at the time of writing), and the same estimator on the
  # constant maps (pose_input='local') does not find that correction.
  odo_poses = geometry.world_to_map_pose(odo, odo[0])
  assert float(jnp.max(jnp.abs(geo_global - odo_poses))) > 1e-2
  local_cfg = nm.NavMapConfig(camera=camera, local=LOCAL, global_=GLOBAL)
  local_poses, _ = _run(functools.partial(nm.map_step, params=params, cfg=local_cfg,
                                          map_fn=_constant_map, pose_fn=pose_fn),
                        nm.init_map_state(odo[0], local_cfg), obs, odo)
  assert float(jnp.max(jnp.abs(local_poses - geo_global))) > 1e-2


def test_local_input_is_unchanged_and_keeps_no_pose_map(episode):
  """pose_input='local' (default): no pose map (None, under vmap too), and exactly the
  results of map_step before the setting existed, for both references."""
  obs, odo, camera = episode
  pose_fn = _scan_match_fn(LOCAL)
  params = {"mapper": None, "pose": None}
  assert nm.NavMapConfig().pose_input == "local"
  for reference in ("global", "previous"):
    cfg = nm.NavMapConfig(camera=camera, local=LOCAL, global_=GLOBAL,
                          pose_reference=reference)
    kw = dict(params=params, cfg=cfg, map_fn=_soft_map, pose_fn=pose_fn)
    poses, ms = _run(functools.partial(nm.map_step, **kw), nm.init_map_state(odo[0], cfg),
                     obs, odo)
    old_poses, old_ms = _run(functools.partial(_old_map_step, **kw),
                             nm.init_map_state(odo[0], cfg), obs, odo)
    assert ms.pose_map is None and old_ms.pose_map is None
    np.testing.assert_array_equal(poses, old_poses, err_msg=reference)
    np.testing.assert_array_equal(ms.global_map, old_ms.global_map, err_msg=reference)
    np.testing.assert_array_equal(ms.prev_local, old_ms.prev_local, err_msg=reference)
  batched = jax.vmap(nm.init_map_state, in_axes=(0, None))(odo[:2], cfg)
  assert batched.pose_map is None and batched.global_map.shape[0] == 2
  assert len(jax.tree.leaves(batched)) == 5


def test_bad_pose_input_raises():
  with pytest.raises(ValueError, match="pose_input"):
    nm.NavMapConfig(pose_input="mapper")
  # A state without a pose map cannot run the projection pipeline.
  cfg = nm.NavMapConfig(local=LOCAL, global_=GLOBAL, pose_input="projection")
  ms = nm.init_map_state(jnp.zeros(3), nm.NavMapConfig(local=LOCAL, global_=GLOBAL))
  obs = dict(rgb=jnp.zeros((128, 128, 3), jnp.uint8), depth=jnp.ones((128, 128)))
  with pytest.raises(ValueError, match="pose_map"):
    nm.map_step(ms, obs, jnp.zeros(3), cfg=cfg)
