"""The mapping conventions agree with the simulator's renderer and scene grid.

Renders true depth from start poses of a generated apartment, projects it, and compares with
the ground-truth local map cropped at the same pose: a sign or axis slip anywhere in
camera -> agent frame -> local map -> GT crop would put obstacles on free floor.
"""
import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import binary_dilation

from jaxplore.mapping import projection, registration as reg

from jaxplore.scenes import generate
from jaxplore.sim import render


def test_projected_depth_matches_ground_truth_crop():
  scene = jax.tree.map(jnp.asarray, generate.generate_scene("small", "train", 0))
  cam = projection.CameraConfig()
  lcfg = projection.LocalMapConfig()
  rend = jax.jit(render.render, static_argnums=2)
  proj_fn = jax.jit(projection.project_depth, static_argnums=(1, 2))
  crop_fn = jax.jit(reg.crop_gt_local_map, static_argnums=(2,))
  n_obst = n_obst_ok = n_exp = n_exp_ok = 0
  for k in range(4):
    pose = scene.start_pose[k]
    proj = np.asarray(proj_fn(rend(scene, pose, cam)["depth"], cam, lcfg))
    gt, _ = crop_fn(scene.occupancy, pose, lcfg)
    gt = np.asarray(gt)
    occ, expl = proj[..., 0] > 0.5, proj[..., 1] > 0.5
    near_gt_obstacle = binary_dilation(gt[..., 0] > 0.5, iterations=1)
    n_obst += occ.sum()
    n_obst_ok += (occ & near_gt_obstacle).sum()
    n_exp += expl.sum()
    n_exp_ok += (expl & (gt[..., 1] > 0.5)).sum()
  assert n_obst > 50 and n_exp > 500
  assert n_obst_ok >= 0.98 * n_obst     # projected obstacles sit on (or next to) GT ones
  assert n_exp_ok >= 0.99 * n_exp       # nothing seen lies outside the apartment
