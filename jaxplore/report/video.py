"""The episode as a video: the robot's view, the map with its path and the caption being
spoken (host side: numpy + PIL drawing, H.264 by the ffmpeg that `imageio-ffmpeg` ships).

    apt = apartment_image(scene)                      # top-down raster, rooms coloured
    write_video("episode.mp4", apt, poses, views, captions, steps=T)

Every frame is drawn with PIL on a copy of one pre-rendered map raster (no matplotlib per
frame), so 300 steps take about a second to draw and another to encode on a CPU.
"""
from __future__ import annotations

import textwrap
from typing import NamedTuple, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from jaxplore.scenes import catalog, types

# Colours (RGB uint8).
OUTSIDE = (255, 255, 255)
OBSTACLE = (60, 60, 60)
DOORWAY = (225, 225, 225)
PATH = (200, 30, 60)
MARKER = (255, 200, 0)
SPEAKING_STEPS = 12   # steps a new caption stays highlighted in the video's caption bar


class ApartmentImage(NamedTuple):
  """A top-down raster of one apartment, cropped to its walls plus a margin.

  rgb: uint8 [h, w, 3], row 0 at the TOP (largest y): shown as is, y points up.
  x0, y1: world metres of the raster's left and top edges; cell: metres per pixel.
  """
  rgb: np.ndarray
  x0: float
  y1: float
  cell: float

  def to_pixels(self, xy: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """float [..., 2] world metres -> float [..., 2] (column, row) pixels of the raster
    resized by `scale`."""
    xy = np.asarray(xy, np.float64)
    col = (xy[..., 0] - self.x0) / self.cell * scale
    row = (self.y1 - xy[..., 1]) / self.cell * scale
    return np.stack([col, row], -1)


def apartment_image(scene: types.Scene, margin: int = 8) -> ApartmentImage:
  """The apartment's rooms (catalog.ROOM_COLORS by type), obstacles (walls and furniture
  footprints, dark), doorways (light grey) on white, from one unbatched scene's grids."""
  occ = np.asarray(scene.occupancy)
  room_index = np.asarray(scene.room_index).astype(np.int64)
  room_type = np.asarray(scene.room_type)
  rgb = np.empty(occ.shape + (3,), np.uint8)
  rgb[:] = OUTSIDE
  inside = occ != types.OCC_OUTSIDE
  rgb[inside] = DOORWAY
  colors = (np.asarray(catalog.ROOM_COLORS) * 255).astype(np.uint8)
  in_room = inside & (room_index >= 0)
  types_of = room_type[np.clip(room_index, 0, len(room_type) - 1)]
  rgb[in_room] = colors[np.clip(types_of[in_room], 0, len(colors) - 1)]
  rgb[occ == types.OCC_OBSTACLE] = OBSTACLE
  rows, cols = np.nonzero(inside)
  if len(rows) == 0:
    raise ValueError("scene: its occupancy grid has no cell inside the apartment")
  g = occ.shape[0]
  r0, r1 = max(rows.min() - margin, 0), min(rows.max() + margin + 1, g)
  c0, c1 = max(cols.min() - margin, 0), min(cols.max() + margin + 1, g)
  crop = rgb[r0:r1, c0:c1][::-1]           # row 0 = largest y (top of the picture)
  return ApartmentImage(np.ascontiguousarray(crop), c0 * types.CELL_SIZE,
                        r1 * types.CELL_SIZE, types.CELL_SIZE)


def _font(size: int):
  try:
    return ImageFont.load_default(size=size)
  except TypeError:   # Pillow without FreeType sizes
    return ImageFont.load_default()


def _fit(apt: ApartmentImage, box: tuple[int, int]) -> tuple[Image.Image, float, tuple]:
  """The raster scaled to fit box (w, h), centred on white: (image, scale, (dx, dy))."""
  h, w = apt.rgb.shape[:2]
  scale = min(box[0] / w, box[1] / h)
  img = Image.fromarray(apt.rgb).resize((max(1, round(w * scale)), max(1, round(h * scale))),
                                        Image.NEAREST)
  canvas = Image.new("RGB", box, OUTSIDE)
  off = ((box[0] - img.width) // 2, (box[1] - img.height) // 2)
  canvas.paste(img, off)
  return canvas, scale, off


def draw_map(apt: ApartmentImage, poses: np.ndarray, spoken: Sequence[tuple[int, np.ndarray]],
             box: tuple[int, int] = (256, 256), base=None) -> Image.Image:
  """The map panel: the path so far, numbered caption markers and the robot.

  Args:
    apt: `apartment_image`.
    poses: float [t, 3] world poses so far (x m, y m, yaw rad); the last is the robot's.
    spoken: (number, pose [3]) of each caption said so far.
    box: panel size (w, h) pixels. base: `_fit(apt, box)`, to reuse across frames.
  """
  canvas, scale, (dx, dy) = base if base is not None else _fit(apt, box)
  img = canvas.copy()
  d = ImageDraw.Draw(img)
  px = apt.to_pixels(np.asarray(poses)[:, :2], scale) + (dx, dy)
  if len(px) > 1:
    d.line([tuple(p) for p in px], fill=PATH, width=2)
  font = _font(10)
  for num, pose in spoken:
    c, r = apt.to_pixels(np.asarray(pose)[:2], scale) + (dx, dy)
    d.ellipse([c - 6, r - 6, c + 6, r + 6], fill=MARKER, outline=(0, 0, 0))
    d.text((c, r), str(num), fill=(0, 0, 0), font=font, anchor="mm")
  if len(px):
    c, r = px[-1]
    yaw = float(np.asarray(poses)[-1, 2])
    d.ellipse([c - 5, r - 5, c + 5, r + 5], fill=PATH, outline=(255, 255, 255))
    d.line([(c, r), (c + 12 * np.cos(yaw), r - 12 * np.sin(yaw))], fill=PATH, width=3)
  return img


def compose_frame(view: np.ndarray, map_panel: Image.Image, header: str, caption: str,
                  speaking: bool, bar: int = 56) -> np.ndarray:
  """One video frame: view | map over a caption bar. Returns uint8 [H, W, 3] (even sides).

  Args:
    view: uint8 [h, w, 3] the robot's RGB view (scaled to the map panel's height).
    header: text on the view's top edge (step, area seen).
    caption: the caption to show ('' for none); speaking: it was just said (highlighted).
  """
  ph = map_panel.height
  v = Image.fromarray(np.asarray(view)).resize((ph, ph), Image.NEAREST)
  w = v.width + map_panel.width
  frame = Image.new("RGB", (w + w % 2, ph + bar + (ph + bar) % 2), (20, 20, 20))
  frame.paste(v, (0, 0))
  frame.paste(map_panel, (v.width, 0))
  d = ImageDraw.Draw(frame)
  small = _font(12)
  d.rectangle([0, 0, v.width, 16], fill=(0, 0, 0))
  d.text((4, 2), header, fill=(255, 255, 255), font=small)
  color = MARKER if speaking else (170, 170, 170)
  lines = textwrap.wrap(caption, width=max(20, w // 8))[:2] if caption else ["(silent)"]
  for k, line in enumerate(lines):
    d.text((8, ph + 6 + 22 * k), line, fill=color, font=_font(16))
  return np.asarray(frame)


def write_video(path: str, apt: ApartmentImage, poses: np.ndarray, views: np.ndarray,
                captions: Sequence[dict], fps: int = 10, panel: int = 256) -> str:
  """Writes the episode's MP4 (H.264, yuv420p: plays in browsers); returns `path`.

  Args:
    apt: `apartment_image` of the apartment.
    poses: float [T + 1, 3] true poses, start first (world m, rad).
    views: uint8 [T + 1, h, w, 3] the view at each of those poses.
    captions: dicts with 'step' (1..T; the view index) and 'caption', in speaking order;
      'number' (`report.episode.number_captions`; default 1.. in order) marks them on the map
      as in the report.
    fps: frames (steps) per second.
  """
  import imageio_ffmpeg

  poses, views = np.asarray(poses), np.asarray(views)
  if len(views) == 0:
    raise ValueError("views: expected at least one frame, got none")
  if len(poses) != len(views):
    raise ValueError(f"poses / views: expected one pose per view, got {len(poses)} and "
                     f"{len(views)}")
  by_step = {int(c["step"]): (c.get("number", k + 1), c) for k, c in enumerate(captions)}
  base = _fit(apt, (panel, panel))
  writer, spoken, last = None, [], None
  for t in range(len(views)):
    if t in by_step:
      num, c = by_step[t]
      if not spoken or spoken[-1][0] != num:   # a repeated caption keeps its first marker
        spoken.append((num, poses[t]))
      last = (t, num, c["caption"])
    m = draw_map(apt, poses[:t + 1], spoken, base=base)
    text, speaking = "", False
    if last is not None:
      speaking = t - last[0] < SPEAKING_STEPS
      text = f"{last[1]}. step {last[0]}: {last[2]}"
    frame = compose_frame(views[t], m, f"step {t}/{len(views) - 1}", text, speaking)
    if writer is None:   # streamed: no T frames in memory
      writer = imageio_ffmpeg.write_frames(path, (frame.shape[1], frame.shape[0]), fps=fps,
                                           codec="libx264", pix_fmt_out="yuv420p",
                                           macro_block_size=2,
                                           output_params=["-movflags", "+faststart",
                                                          "-preset", "veryfast"])
      writer.send(None)
    writer.send(np.ascontiguousarray(frame))
  if writer is not None:
    writer.close()
  return path
