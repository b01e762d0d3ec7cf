"""The agent's mapping pipeline by name: what `--mapper-checkpoint` selects.

    mapping, params, name = select_mapping("auto", camera)   # -> nav.rollout.Mapping

Choices:
  "none"        the geometric projection of the depth, registered at the raw-odometry pose;
  "scan-match"  the same projection with the parameter-free scan-matching pose estimator
                (`pose.scan_match_delta`, default `ScanMatchConfig`) against the global map;
  DIR           a `jaxplore train mapper` workdir (or shipped weights, e.g. weights/mapper):
                its mapper + pose estimator;
  "auto"        weights/mapper/ when it holds a checkpoint, else "scan-match".
"""
from __future__ import annotations

import os
import typing
from typing import Any

import numpy as np

from jaxplore.mapping import navigator_maps
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping.navigator_maps import MapFn, NavMapConfig, PoseFn

DEFAULT_WEIGHTS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "weights", "mapper")


class Pipeline(typing.NamedTuple):
  """A resolved choice: geometry, the model functions (None: geometric), params, a name."""
  cfg: NavMapConfig
  map_fn: MapFn | None
  pose_fn: PoseFn | None
  params: Any
  name: str


def has_checkpoint(workdir: str) -> bool:
  return os.path.isdir(os.path.join(workdir, "checkpoints"))


def select_mapping(choice: str | None, camera, *, pose_input: str = "auto",
                   global_map=None) -> Pipeline:
  """Resolves a `--mapper-checkpoint` choice (module docstring) to a `Pipeline`.

  Args:
    choice: "auto" | "none" | "scan-match" | a checkpoint folder.
    camera: the env's `CameraConfig` (a checkpoint must have been trained for it).
    pose_input: "auto" | "local" | "projection" (`NavMapConfig.pose_input`), used with a
      checkpoint only: the geometric choices' pose estimator sees the projection anyway.
      "auto" picks "projection" for a scan-matching estimator without a CNN head (it needs
      sharp maps), else "local" (what a CNN estimator was trained on).
    global_map: a `registration.GlobalMapConfig` (None: the default).

  Raises:
    ValueError: an unknown pose_input, a folder without checkpoints/, or a checkpoint
      trained for another camera.
  """
  choices = ("auto",) + typing.get_args(navigator_maps.PoseInput)
  if pose_input not in choices:
    raise ValueError(f"pose_input must be one of {choices}; got {pose_input!r}")
  extra = {} if global_map is None else {"global_": global_map}
  if choice == "scan-match" or (choice == "auto" and not has_checkpoint(DEFAULT_WEIGHTS)):
    cfg = NavMapConfig(camera=camera, pose_reference="global", **extra)
    return Pipeline(cfg, None, pose_lib.scan_match_pose_fn(cfg.local), {"pose": None},
                    "geometric projection + scan matching")
  if choice in (None, "", "none"):
    return Pipeline(NavMapConfig(camera=camera, **extra), None, None, None,
                    "geometric projection + raw odometry")
  path = DEFAULT_WEIGHTS if choice == "auto" else choice
  if not has_checkpoint(path):
    raise ValueError(f"--mapper-checkpoint={choice}: no checkpoints/ folder there; pass a "
                     "`jaxplore train mapper` workdir, or 'none' for the geometric mapper")
  from jaxplore.mapping.projection import LocalMapConfig
  from jaxplore import checkpoint
  from jaxplore.mapping.load import load_mapping_models
  map_fn, pose_fn, params, side = load_mapping_models(path)
  if pose_input == "auto":
    scan_only = (side["pose"].get("scan_match") is not None
                 and not side["pose"].get("learn_residual", True))
    pose_input = "projection" if scan_only else "local"
  local = checkpoint.config_from_json(LocalMapConfig, side["mapper"].get("local", {}))
  cam = side["mapper"].get("camera", {})
  for k in ("rows", "width", "hfov_deg", "height"):
    if k in cam and not np.isclose(float(cam[k]), float(getattr(camera, k))):
      raise ValueError(f"--mapper-checkpoint={path}: the mapper was trained for camera "
                       f"{k}={cam[k]}, the env renders {k}={getattr(camera, k)}")
  name = f"checkpoint {path}" + (", pose on the projection" if pose_input == "projection"
                                 else "")
  cfg = NavMapConfig(camera=camera, local=local, pose_input=pose_input, **extra)
  return Pipeline(cfg, map_fn, pose_fn, params, name)
