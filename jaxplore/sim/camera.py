"""The RGB-D camera model shared by the renderer, the mapper and the MuJoCo peers.

A pinhole camera on the robot at `height` metres, pitch 0 (optical axis horizontal along the
robot's heading), square pixels. Pixel (row r, column c) has normalised coordinates
  x_n = (c + 0.5 - W/2) / f   (positive to the right of the image),
  y_n = (r + 0.5 - H/2) / f   (positive downwards),   f = (W/2) / tan(hfov/2).
Its ray, in the world, is  P(t) = eye + t * (forward - x_n * left - y_n * up)  with t >= 0; the
forward component of that direction is 1, so the ray parameter t *is* the z-depth (distance
along the optical axis), the quantity MuJoCo's and Habitat's depth images hold.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxplore.sim import checks


@dataclasses.dataclass(frozen=True)
class CameraConfig:
  """RGB-D sensor settings (the LoCoBot-like defaults of the paper's navigator).

  Attributes:
    height: camera height above the floor, metres.
    width, rows: image size in pixels (W, H).
    hfov_deg: horizontal field of view, degrees.
    min_depth, max_depth: valid depth range, metres; readings outside are 0 ("no return").
    box_budget: 0 renders every box slot (exact); K > 0 culls per frame to the K nearest boxes
      that some pixel ray can hit (render._visible_boxes): exact while at most K qualify,
      a 2-4x smaller per-pixel loop on apartments with hundreds of slots. K may not exceed
      the scene's box slots (render refuses it, naming both).
  Every number must be finite (NaN and inf are refused, naming the field).
  """
  height: float = 0.88
  width: int = 128
  rows: int = 128
  hfov_deg: float = 90.0
  min_depth: float = 0.1
  max_depth: float = 10.0
  box_budget: int = 0

  def __post_init__(self):
    # Before the range tests: NaN fails them with a misleading message, inf passes some.
    checks.finite_numbers(self, "camera")
    if not 0.05 <= self.height <= 2.5:
      raise ValueError(f"camera.height={self.height} m must lie in [0.05, 2.5] (below the ceiling)")
    if self.width < 1 or self.rows < 1 or self.width > 2048 or self.rows > 2048:
      raise ValueError(f"camera size {self.rows}x{self.width} must be within 1..2048 pixels")
    if not 10.0 <= self.hfov_deg <= 170.0:
      raise ValueError(f"camera.hfov_deg={self.hfov_deg} must lie in [10, 170] degrees")
    if self.box_budget < 0:
      raise ValueError(f"camera.box_budget={self.box_budget} must be >= 0 (0 = no culling)")
    if not 0.0 <= self.min_depth < self.max_depth:
      raise ValueError(
          f"camera depth range [{self.min_depth}, {self.max_depth}] m must satisfy 0 <= min < max")

  @property
  def focal(self) -> float:
    """Focal length in pixels (fx = fy)."""
    return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

  @property
  def vfov_deg(self) -> float:
    return math.degrees(2 * math.atan((self.rows / 2) / self.focal))

  def normalised_coords(self) -> tuple[np.ndarray, np.ndarray]:
    """Returns (x_n [W], y_n [H]) float32: per column and per row normalised coordinates."""
    x_n = (np.arange(self.width) + 0.5 - self.width / 2) / self.focal
    y_n = (np.arange(self.rows) + 0.5 - self.rows / 2) / self.focal
    return x_n.astype(np.float32), y_n.astype(np.float32)
