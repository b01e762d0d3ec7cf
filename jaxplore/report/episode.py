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
