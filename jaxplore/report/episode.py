"""The episode report: `report.html` with the floor plan and trajectory, explored area over
time and sample RGB / depth / semantic frames, plus the PNGs it shows (host side, matplotlib)."""
from __future__ import annotations

import html
import json
import os

import numpy as np
from PIL import Image

from jaxplore.scenes import catalog, draw, types


def semantic_to_rgb(category: np.ndarray) -> np.ndarray:
  """[H, W] category ids -> [H, W, 3] uint8 with the catalog's semantic palette."""
  colors = (np.asarray(catalog.SEMANTIC_COLORS)[:, :3] * 255).astype(np.uint8)
  return colors[np.clip(category, 0, len(colors) - 1)]


def depth_to_rgb(depth: np.ndarray, max_depth: float) -> np.ndarray:
  """[H, W] metres -> [H, W, 3] uint8 (viridis; no-return pixels black)."""
  from matplotlib import colormaps
  v = np.clip(depth / max_depth, 0, 1)
  rgb = (colormaps["viridis"](v)[..., :3] * 255).astype(np.uint8)
  rgb[depth <= 0] = 0
  return rgb


def frame_strip(rgb, depth, category, max_depth: float, scale: int = 2) -> np.ndarray:
  """RGB | depth | semantic side by side, upscaled by `scale` (nearest)."""
  strip = np.concatenate([rgb, depth_to_rgb(depth, max_depth), semantic_to_rgb(category)], 1)
  return strip.repeat(scale, 0).repeat(scale, 1)


def plot_curve(path: str, steps, values, ylabel: str, title: str, extra: dict | None = None):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(5, 3), dpi=110)
  ax.plot(steps, values, lw=2, label=ylabel)
  for name, series in (extra or {}).items():
    ax.plot(steps, series, lw=1.5, label=name)
  ax.set_xlabel("step"); ax.set_ylabel(ylabel); ax.set_title(title); ax.grid(alpha=0.3)
  if extra:
    ax.legend()
  fig.tight_layout(); fig.savefig(path); plt.close(fig)


# Map colours (RGB uint8): unknown / outside, free, obstacle.
_MAP_COLORS = {"unknown": (235, 235, 235), "free": (250, 250, 250), "obstacle": (40, 40, 40),
               "seen_free": (160, 205, 240)}


def predicted_map_rgb(prob: np.ndarray) -> np.ndarray:
  """[M, M, 2] float (obstacle, explored) probabilities -> [M, M, 3] uint8.

  Classes as in `mapping.metrics`: known = explored > 0.5; obstacle = known and obstacle >
  0.5; free = known and not obstacle; the rest is unknown.
  """
  known = prob[..., 1] > 0.5
  occ = known & (prob[..., 0] > 0.5)
  rgb = np.empty(prob.shape[:2] + (3,), np.uint8)
  rgb[:] = _MAP_COLORS["unknown"]
  rgb[known & ~occ] = _MAP_COLORS["seen_free"]
  rgb[occ] = _MAP_COLORS["obstacle"]
  return rgb


def gt_map_rgb(codes: np.ndarray) -> np.ndarray:
  """[M, M] uint8 GT codes (0 outside, 1 free, 2 obstacle) -> [M, M, 3] uint8."""
  rgb = np.empty(codes.shape + (3,), np.uint8)
  rgb[:] = _MAP_COLORS["unknown"]
  rgb[codes == 1] = _MAP_COLORS["free"]
  rgb[codes == 2] = _MAP_COLORS["obstacle"]
  return rgb


def _map_crop(masks: list[np.ndarray], margin: int = 10) -> tuple[slice, slice]:
  """Rows / columns slices of the bounding box of any True cell, plus a margin (cells)."""
  any_ = np.zeros_like(masks[0], bool)
  for m in masks:
    any_ |= m
  if not any_.any():
    return slice(None), slice(None)
  rows, cols = np.nonzero(any_.any(1))[0], np.nonzero(any_.any(0))[0]
  n = any_.shape[0]
  return (slice(max(rows[0] - margin, 0), min(rows[-1] + margin + 1, n)),
          slice(max(cols[0] - margin, 0), min(cols[-1] + margin + 1, n)))


def plot_maps(path: str, pred: np.ndarray, gt: np.ndarray, trajectories: dict,
              cell_size: float, title: str = "") -> None:
  """Predicted global map | ground truth, same map frame, with the trajectories over them.

  Args:
    pred: [M, M, 2] float32 predicted (obstacle, explored) probabilities.
    gt: [M, M] uint8 GT codes in the same frame (`registration.gt_occupancy_to_global`).
    trajectories: {'true', 'estimate', 'odometry'} -> [T, 3] map-frame poses (m, rad).
    cell_size: metres per cell. Map convention: cell (i, j) centre at ((j - c), (i - c)) *
      cell_size, c = M // 2, so the images are shown with origin='lower' in metres.
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  m = gt.shape[0]
  c = m // 2
  rs, cs = _map_crop([gt != 0, pred[..., 1] > 0.5])
  r0, r1 = rs.start or 0, rs.stop or m
  c0, c1 = cs.start or 0, cs.stop or m
  extent = ((c0 - c - 0.5) * cell_size, (c1 - c - 0.5) * cell_size,
            (r0 - c - 0.5) * cell_size, (r1 - c - 0.5) * cell_size)
  styles = {"true": ("tab:green", "-"), "estimate": ("tab:red", "--"),
            "odometry": ("tab:orange", ":")}
  fig, axes = plt.subplots(1, 2, figsize=(10, 5), dpi=110)
  for ax, img, name in ((axes[0], predicted_map_rgb(pred), "predicted global map"),
                        (axes[1], gt_map_rgb(gt), "ground truth (map frame)")):
    ax.imshow(img[rs, cs], origin="lower", extent=extent, interpolation="nearest")
    for k, traj in trajectories.items():
      col, ls = styles.get(k, ("tab:blue", "-"))
      ax.plot(traj[:, 0], traj[:, 1], color=col, ls=ls, lw=1.5, label=k)
    ax.plot([0], [0], "k^", ms=6)
    ax.set_title(name); ax.set_xlabel("x (m, start heading)"); ax.set_ylabel("y (m)")
  axes[0].legend(loc="best", fontsize=8)
  if title:
    fig.suptitle(title)
  fig.tight_layout(); fig.savefig(path); plt.close(fig)


def plot_trajectories(path: str, trajectories: dict, title: str = "") -> None:
  """One figure: the true, estimated and raw-odometry trajectories ([T, 3] map frame, m)."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  styles = {"true": ("tab:green", "-"), "estimate": ("tab:red", "--"),
            "odometry": ("tab:orange", ":")}
  fig, ax = plt.subplots(figsize=(5.5, 5), dpi=110)
  for k, traj in trajectories.items():
    col, ls = styles.get(k, ("tab:blue", "-"))
    ax.plot(traj[:, 0], traj[:, 1], color=col, ls=ls, lw=1.8, label=k)
    ax.plot(traj[-1, 0], traj[-1, 1], "o", color=col, ms=4)
  ax.plot([0], [0], "k^", ms=7, label="start (map centre)")
  ax.set_aspect("equal", adjustable="datalim"); ax.grid(alpha=0.3)
  ax.set_xlabel("x (m, start heading)"); ax.set_ylabel("y (m)"); ax.legend(fontsize=8)
  ax.set_title(title or "Trajectories in the map frame")
  fig.tight_layout(); fig.savefig(path); plt.close(fig)


def mapping_section(out_dir: str, pred: np.ndarray, gt: np.ndarray, trajectories: dict,
                    cell_size: float, summary: dict) -> str:
  """Writes maps.png and trajectories.png into out_dir; returns the report's HTML section.

  Args as in `plot_maps`; summary supplies the metrics quoted in the captions (map_iou,
  map_acc_m2, map_as_m2, pose_final_m, odometry_final_m, when present).
  """
  g = lambda k, fmt="{}": fmt.format(summary[k]) if k in summary else "?"
  plot_maps(os.path.join(out_dir, "maps.png"), pred, gt, trajectories, cell_size,
            title=f"IoU {g('map_iou')}, Acc {g('map_acc_m2')} m², AS {g('map_as_m2')} m²")
  plot_trajectories(os.path.join(out_dir, "trajectories.png"), trajectories,
                    title=f"final error: estimate {g('pose_final_m')} m, odometry "
                          f"{g('odometry_final_m')} m")
  mapper = html.escape(str(summary.get("mapper", "")))
  return (f"<h2>Global map (predicted | ground truth)</h2><p>mapper: {mapper}. Light blue: "
          f"predicted free; dark: obstacle; grey: unknown / outside.</p>"
          f'<img src="maps.png"><h2>Trajectory: true, estimated, raw odometry</h2>'
          f'<img src="trajectories.png">')


def write_report(out_dir: str, scene: types.Scene, summary: dict, trajectory: np.ndarray,
                 area_curve: np.ndarray, frames: list[dict], max_depth: float,
                 extra_sections: list[str] | None = None) -> str:
  """Writes report.html, episode.json and images into out_dir; returns the report's path.

  Args:
    summary: the episode's metrics (JSON-serialisable) -> episode.json.
    trajectory: [T, 3] true poses (x, y, yaw).
    area_curve: [T] area seen, m², per step.
    frames: dicts with step, rgb [H,W,3] uint8, depth [H,W] m, category [H,W] int, caption?
  """
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, "episode.json"), "w") as f:
    json.dump(summary, f, indent=2)
  draw.draw_floorplan(scene, os.path.join(out_dir, "floorplan.png"),
                      title=summary.get("scene", ""), trajectory=np.asarray(trajectory)[:, :2])
  plot_curve(os.path.join(out_dir, "area.png"), np.arange(1, len(area_curve) + 1), area_curve,
             "area seen (m²)", "Explored area over time")
  cells = []
  for i, fr in enumerate(frames):
    name = f"frame_{i:03d}.png"
    Image.fromarray(frame_strip(fr["rgb"], fr["depth"], fr["category"], max_depth)).save(
        os.path.join(out_dir, name))
    caption = html.escape(fr.get("caption", ""))
    cells.append(f'<figure><img src="{name}"><figcaption>step {fr["step"]}'
                 f'{": " + caption if caption else ""}</figcaption></figure>')
  rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                 for k, v in summary.items() if not isinstance(v, (list, dict)))
  page = f"""<!doctype html><html><head><meta charset="utf-8"><title>jaxplore episode</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1100px}} img{{max-width:100%}}
figure{{display:inline-block;margin:.5em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.2em .6em;text-align:left}}</style></head><body>
<h1>jaxplore episode: {html.escape(str(summary.get("scene", "")))}</h1>
<table>{rows}</table>
<h2>Floor plan and trajectory</h2><img src="floorplan.png">
<h2>Explored area</h2><img src="area.png">
{"".join(extra_sections or [])}
<h2>Frames (RGB | depth | semantic)</h2>{"".join(cells)}
</body></html>"""
  path = os.path.join(out_dir, "report.html")
  with open(path, "w") as f:
    f.write(page)
  return path
