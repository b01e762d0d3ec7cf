"""`jaxplore scene`: an apartment's floor plan and a few rendered RGB / depth / semantic views."""
from __future__ import annotations

import os

import jax
import numpy as np
from PIL import Image

from jaxplore.report.episode import frame_strip
from jaxplore.scenes import draw, generate
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.render import render


def write_scene_views(family: str, split: str, index: int, out: str, views: int = 4,
                      camera: CameraConfig = CameraConfig()) -> list[str]:
  """Writes out/floorplan.png and out/view_<k>.png (RGB | depth | semantic); returns paths."""
  if views < 0:
    raise ValueError(f"--views={views} must be >= 0")
  scene = generate.generate_scene(family, split, index)
  os.makedirs(out, exist_ok=True)
  paths = [os.path.join(out, "floorplan.png")]
  draw.draw_floorplan(scene, paths[0], title=f"{family}/{split}/{index}")
  fn = jax.jit(render, static_argnums=2)
  starts = np.asarray(scene.start_pose)
  for k in range(views):
    pose = starts[k % len(starts)]
    frame = jax.device_get(fn(scene, pose, camera))
    path = os.path.join(out, f"view_{k}.png")
    Image.fromarray(frame_strip(frame["rgb"], frame["depth"], frame["category"],
                                camera.max_depth)).save(path)
    paths.append(path)
  return paths
