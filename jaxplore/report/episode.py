"""The episode report: `report.html`, a page for a person, plus the pictures it shows and the
episode's MP4 (host side: matplotlib, PIL, ffmpeg).

The page reads top-down: a short summary (what was explored, how well it was mapped, what was
said) with the headline numbers; the pictures (the video beside the map of where each caption
was said, every caption with its view, the predicted and true maps, the floor plan, the
explored area over time, sample RGB / depth / semantic frames); the full metric table last.
`episode.json` next to it holds every value.
"""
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


def goal_runs(goal_cells: np.ndarray, goal_every: int) -> list[dict]:
  """The global goals of a planner agent's episode, in the order they were chosen.

  Args:
    goal_cells: [T, 2] int (row, col) the global goal in use after each step (`eval.
      navigator.record_step`'s 'goal'); a window's goal is chosen before its first step.
    goal_every: env steps per window (`NavigatorConfig.goal_every`).

  Returns:
    One dict per run of consecutive windows with the same goal (the frontier rule keeps its
    goal until it is reached, blocked or timed out): 'number' (1..), 'step' (env steps taken
    when it was chosen: the run's first window start), 'windows' (how many it lasted),
    'cell' [row, col].
  """
  g = np.asarray(goal_cells).reshape(-1, 2)
  runs: list[dict] = []
  for t in range(0, len(g), goal_every):
    cell = [int(g[t, 0]), int(g[t, 1])]
    if runs and runs[-1]["cell"] == cell:
      runs[-1]["windows"] += 1
      continue
    runs.append(dict(number=len(runs) + 1, step=t, windows=1, cell=cell))
  return runs


def plot_goals(path: str, pred: np.ndarray, trajectory: np.ndarray, goals: list[dict],
               local_goal_cells: np.ndarray, cell_size: float, title: str = "",
               plan_paths: np.ndarray | None = None) -> None:
  """A planner agent's goals on its predicted map: the path driven (estimated pose, the frame
  the agent's map and goals live in), each global goal (a numbered star coloured by the step
  it was chosen, a thin line from where it was chosen), and the local goals (small dots,
  same colour scale).

  Args:
    pred: [M, M, 2] float32 predicted (obstacle, explored) probabilities.
    trajectory: [T + 1, 3] map-frame estimated poses (m, rad), the start first.
    goals: `goal_runs`' dicts ('number', 'step', 'cell').
    local_goal_cells: [T, 2] int (row, col) the local goal after each step.
    cell_size: metres per cell (map convention as in `plot_maps`).
    plan_paths: optional [T, P, 2] int (row, col) the planner's path after each step (-1
      past its end, `planner.Plan.path`); the path planned when each goal was chosen is
      drawn (a dotted line in the goal's colour).
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib import colormaps, colors as mcolors
  m = pred.shape[0]
  c = m // 2
  tr = np.asarray(trajectory, np.float64)
  steps = len(tr) - 1
  lg = np.asarray(local_goal_cells).reshape(-1, 2)
  shown = pred[..., 1] > 0.5
  marks = np.zeros_like(shown)
  gc = np.asarray([g["cell"] for g in goals], np.int64).reshape(-1, 2)
  path_cells = np.clip(np.round(tr[:, [1, 0]] / cell_size).astype(np.int64) + c, 0, m - 1)
  for cells in (gc, lg, path_cells):
    marks[np.clip(cells[:, 0], 0, m - 1), np.clip(cells[:, 1], 0, m - 1)] = True
  rs, cs = _map_crop([shown, marks], margin=20)
  r0, r1 = rs.start or 0, rs.stop or m
  c0, c1 = cs.start or 0, cs.stop or m
  extent = ((c0 - c - 0.5) * cell_size, (c1 - c - 0.5) * cell_size,
            (r0 - c - 0.5) * cell_size, (r1 - c - 0.5) * cell_size)
  xy = lambda cells: (np.asarray(cells, np.float64)[:, ::-1] - c) * cell_size
  cmap, norm = colormaps["plasma"], mcolors.Normalize(0, max(steps, 1))
  aspect = (r1 - r0) / max(c1 - c0, 1)
  fig, ax = plt.subplots(figsize=(7.5, max(4.0, 6.5 * aspect) + 0.6), dpi=110)
  ax.imshow(predicted_map_rgb(pred)[rs, cs], origin="lower", extent=extent,
            interpolation="nearest")
  ax.plot(tr[:, 0], tr[:, 1], "-", color="0.1", lw=1.4, alpha=0.85, zorder=2,
          label="path driven (estimated pose)")
  ax.plot(tr[0, 0], tr[0, 1], "k^", ms=8, zorder=6, label="start")
  if len(lg):       # one dot per distinct consecutive local goal (it moves every step)
    keep = np.ones(len(lg), bool)
    keep[1:] = np.any(lg[1:] != lg[:-1], axis=1)
    p = xy(lg[keep])
    ax.scatter(p[:, 0], p[:, 1], s=18, c=np.flatnonzero(keep) + 1, cmap=cmap, norm=norm,
               edgecolors="white", linewidths=0.4, zorder=3, label="local goals")
  if goals and plan_paths is not None:
    paths = np.asarray(plan_paths)
    for i, g in enumerate(goals):
      cells = paths[min(g["step"], len(paths) - 1)]
      cells = cells[np.all(cells >= 0, axis=1)]
      if len(cells) > 1:
        q = xy(cells)
        ax.plot(q[:, 0], q[:, 1], ":", color=cmap(norm(g["step"])), lw=1.6, zorder=3,
                label="path planned to each goal" if i == 0 else None)
  if goals:
    p, t = xy(gc), np.asarray([g["step"] for g in goals])
    at = tr[np.clip(t, 0, steps), :2]
    for (x0, y0), (x1, y1), tt in zip(at, p, t):
      ax.plot([x0, x1], [y0, y1], "--", color=cmap(norm(tt)), lw=0.9, alpha=0.8, zorder=3)
    ax.scatter(at[:, 0], at[:, 1], s=22, c=t, cmap=cmap, norm=norm, marker="o",
               edgecolors="black", linewidths=0.6, zorder=4)
    ax.scatter(p[:, 0], p[:, 1], s=260, c=t, cmap=cmap, norm=norm, marker="*",
               edgecolors="black", linewidths=0.8, zorder=5, label="global goals (number)")
    for g, (x, y) in zip(goals, p):
      ax.annotate(str(g["number"]), (x, y), xytext=(5, 5), textcoords="offset points",
                  fontsize=8, weight="bold", zorder=7,
                  bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="0.3", alpha=0.85))
  sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
  fig.colorbar(sm, ax=ax, fraction=0.04, pad=0.02, label="step chosen")
  ax.set_xlim(extent[0], extent[1]); ax.set_ylim(extent[2], extent[3])
  ax.set_aspect("equal"); ax.set_xlabel("x (m, start heading)"); ax.set_ylabel("y (m)")
  ax.legend(loc="best", fontsize=7, framealpha=0.85)
  ax.set_title(title or "Goals on the predicted map", fontsize=9)
  fig.tight_layout(); fig.savefig(path); plt.close(fig)


def goals_section(out_dir: str, pred: np.ndarray, trajectory: np.ndarray,
                  goal_cells: np.ndarray, local_goal_cells: np.ndarray, goal_every: int,
                  cell_size: float, summary: dict,
                  plan_paths: np.ndarray | None = None) -> str:
  """Writes goals.png and goals.json (`goal_runs`, with each goal's map-frame position and
  where it was chosen) into out_dir; returns the report's HTML section.

  Args as in `goal_runs` and `plot_goals`; summary supplies the agent's name.
  """
  goals = goal_runs(goal_cells, goal_every)
  tr = np.asarray(trajectory, np.float64)
  c = pred.shape[0] // 2
  for g in goals:
    g["xy_m"] = [round((g["cell"][1] - c) * cell_size, 3),
                 round((g["cell"][0] - c) * cell_size, 3)]
    g["chosen_at_xy_m"] = [round(float(v), 3) for v in tr[min(g["step"], len(tr) - 1), :2]]
  with open(os.path.join(out_dir, "goals.json"), "w") as f:
    json.dump(dict(goal_every=goal_every, goals=goals), f, indent=1)
  agent = html.escape(str(summary.get("agent", "agent")))
  plot_goals(os.path.join(out_dir, "goals.png"), pred, tr, goals, local_goal_cells, cell_size,
             title=f"{agent}: {len(goals)} global goals (a decision every {goal_every} steps)",
             plan_paths=plan_paths)
  rows = "".join(f"<tr><td>{g['number']}</td><td>{g['step']}</td><td>{g['windows']}</td>"
                 f"<td>({g['xy_m'][0]:.2f}, {g['xy_m'][1]:.2f})</td></tr>" for g in goals)
  return (f"<h2>Goals on the predicted map</h2><p>Agent: {agent}. Every {goal_every} steps "
          "it chooses a global goal (stars, numbered in order, coloured by the step it was "
          "chosen; the dashed line starts where it was chosen) and the planner a path to it; "
          "the local goals (small dots, same colours) are the points of the planned path, "
          "within the planner's local-goal distance (1.25 m by default), it steered to; the black line is the path driven, at the estimated pose (the frame of "
          'its map and goals).</p><img src="goals.png" alt="global goals, local goals and the '
          'path on the predicted map"><details><summary>Global goals (<a href="goals.json">'
          "goals.json</a>)</summary><table><tr><th>#</th><th>chosen at step</th><th>windows"
          f"</th><th>goal (x, y) m</th></tr>{rows}</table></details>")


def plot_caption_map(path: str, scene: types.Scene, trajectory: np.ndarray,
                     captions: list[dict], title: str = "") -> None:
  """Where each caption was said: the apartment (rooms by type), the path, numbered markers.

  Args:
    scene: one unbatched scene.
    trajectory: [T + 1, 3] true world poses (x m, y m, yaw rad).
    captions: dicts with 'pose' [3] (the robot's pose when it spoke) and 'number' (the
      page's numbering, `number_captions`; default 1.. in order).
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from jaxplore.report import video

  apt = video.apartment_image(scene)
  h, w = apt.rgb.shape[:2]
  extent = (apt.x0, apt.x0 + w * apt.cell, apt.y1 - h * apt.cell, apt.y1)
  aspect = h / max(w, 1)
  fig, ax = plt.subplots(figsize=(6.0, max(3.0, 6.0 * aspect) + 0.4), dpi=110)
  ax.imshow(apt.rgb, extent=extent, interpolation="nearest")
  nr = int(np.asarray(scene.num_rooms))
  for r in range(nr):
    x0, y0, x1, y1 = np.asarray(scene.room_bounds)[r]
    t = int(np.asarray(scene.room_type)[r])
    if t >= 0:
      ax.text((x0 + x1) / 2, y1 - 0.2, catalog.ROOM_TYPES[t], ha="center", va="top",
              fontsize=7, color="0.2", style="italic",
              bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
  tr = np.asarray(trajectory)
  ax.plot(tr[:, 0], tr[:, 1], "-", color="crimson", lw=1.2, alpha=0.8)
  ax.plot(tr[0, 0], tr[0, 1], "o", color="crimson", ms=5)
  if captions:   # one scatter and one quiver call: a talkative speaker has hundreds
    p = np.asarray([c["pose"][:3] for c in captions], np.float64)
    ax.quiver(p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2]), color="0.15", width=0.004,
              scale=1 / 0.45, scale_units="xy", angles="xy", zorder=3)
    ax.scatter(p[:, 0], p[:, 1], s=90, c="#ffc800", edgecolors="black", linewidths=0.8,
               zorder=4)
    for k, c in enumerate(captions):
      ax.text(p[k, 0], p[k, 1], str(c.get("number", k + 1)), ha="center", va="center",
              fontsize=6 if len(captions) < 100 else 4.5, weight="bold", zorder=5)
  ax.set_xlim(extent[0], extent[1]); ax.set_ylim(extent[2], extent[3])
  ax.set_aspect("equal"); ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)")
  ax.set_title(title or "Where each caption was said (numbers as in the list)", fontsize=9)
  fig.tight_layout(); fig.savefig(path); plt.close(fig)


def number_captions(captions: list[dict]) -> list[dict]:
  """Numbers the spoken captions for the page, the map and the video: a run of consecutive
  captions with the same text (a talkative speaker repeating itself while the view barely
  changes) shares one number. Sets each caption's 'number' (1..) in place; returns the first
  caption of each number, with 'steps' (every step of its run)."""
  entries: list[dict] = []
  for c in captions:
    if entries and c["caption"] == entries[-1]["caption"]:
      c["number"] = entries[-1]["number"]
      entries[-1]["steps"].append(c["step"])
      continue
    c["number"] = len(entries) + 1
    entries.append(dict(c, steps=[c["step"]]))
  return entries


def _steps_text(steps: list[int]) -> str:
  if len(steps) == 1:
    return f"step {steps[0]}"
  if steps == list(range(steps[0], steps[-1] + 1)):
    return f"steps {steps[0]}–{steps[-1]} ({len(steps)}×)"
  return f"steps {', '.join(map(str, steps[:4]))}{', …' if len(steps) > 4 else ''} ({len(steps)}×)"


def _fmt(summary: dict, key: str, spec: str = "{}", default: str = "?") -> str:
  v = summary.get(key)
  return default if v is None else spec.format(v)


def summary_html(summary: dict) -> str:
  """The page's opening: three short paragraphs (explored, mapped, said), in words.

  Reads the keys `jaxplore explore` writes (episode.json); missing ones show as '?' and a
  paragraph whose subject is absent (no mapper, no speaker) is left out.
  """
  g = lambda k, spec="{}": html.escape(_fmt(summary, k, spec))
  rooms = summary.get("rooms") or []
  where = html.escape(str(summary.get("scene", "?")))
  room_txt = f" ({html.escape(', '.join(rooms))})" if rooms else ""
  paras = [
      f"<p><b>What was explored.</b> The {html.escape(str(summary.get('agent', 'agent')))} "
      f"took {g('steps')} steps in apartment {where}{room_txt}, "
      f"{g('apartment_area_m2', '{:.1f}')} m². It walked {g('path_length_m', '{:.1f}')} m "
      f"with {g('collisions')} collisions and saw {g('area_seen_m2', '{:.1f}')} m², "
      f"<b>{g('area_seen_percent', '{:.1f}')} %</b> of the apartment.</p>"]
  if "map_iou" in summary:
    paras.append(
        f"<p><b>How well it was mapped.</b> Mapper: {g('mapper')}. The predicted map's IoU "
        f"with the ground truth is <b>{g('map_iou', '{:.3f}')}</b> (free "
        f"{g('map_iou_free', '{:.3f}')}, occupied {g('map_iou_occupied', '{:.3f}')}); "
        f"{g('map_acc_m2', '{:.1f}')} m² are mapped correctly. The pose estimate ended "
        f"{g('pose_final_m', '{:.2f}')} m and {g('pose_final_deg', '{:.1f}')}° off the true "
        f"pose (raw odometry: {g('odometry_final_m', '{:.2f}')} m).</p>")
  if summary.get("speaker"):
    n = summary.get("captions_spoken", 0)
    named = summary.get("landmarks_named") or []
    if n:
      said = (f"It spoke <b>{n}</b> times (Loq {g('Loq_percent', '{:.1f}')} % of the steps), "
              f"naming {html.escape(', '.join(named)) if named else 'no landmark'} "
              f"({len(named)} of the apartment's {g('landmarks_total')} landmarks)"
              f"{_not_present(summary)}. "
              f"Cov {g('Cov', '{:.3f}')} · Div {g('Div', '{:.3f}')} · CLIP-S "
              f"{g('CLIP-S', '{:.3f}')} · <b>ED-S {g('ED-S', '{:.4f}')}</b>.")
    else:
      said = ("It never spoke: every description metric is 0 (eval.episode's values for an "
              "episode without captions).")
    paras.append(f"<p><b>What was said.</b> Speaker <code>{g('speaker')}</code>, captioner "
                 f"{g('captioner')}. {said}</p>")
  return "".join(paras)


def _not_present(summary: dict) -> str:
  extra = summary.get("landmarks_named_not_present") or []
  return (f", and {len(extra)} the apartment does not have ({html.escape(', '.join(extra))})"
          if extra else "")


def _cards(summary: dict) -> str:
  items = [("area seen", _fmt(summary, "area_seen_percent", "{:.1f} %")),
           ("map IoU", _fmt(summary, "map_iou", "{:.3f}", "–")),
           ("captions", _fmt(summary, "captions_spoken", "{}", "–")),
           ("ED-S", _fmt(summary, "ED-S", "{:.4f}", "–"))]
  return '<div class="cards">' + "".join(
      f'<div class="card"><div class="v">{html.escape(v)}</div><div class="k">{k}</div></div>'
      for k, v in items) + "</div>"


def write_report(out_dir: str, scene: types.Scene, summary: dict, trajectory: np.ndarray,
                 area_curve: np.ndarray, frames: list[dict], max_depth: float,
                 extra_sections: list[str] | None = None, captions: list[dict] | None = None,
                 views: np.ndarray | None = None, fps: int = 10) -> str:
  """Writes report.html, episode.json, the pictures and episode.mp4; returns the page's path.

  Args:
    out_dir: the report folder.
    scene: the apartment (unbatched).
    summary: the episode's metrics (JSON-serialisable) -> episode.json and the page.
    trajectory: [T + 1, 3] true poses (x, y, yaw), the start first.
    area_curve: [T] area seen, m², per step.
    frames: sample frames, dicts with step, rgb [H, W, 3] uint8, depth [H, W] m,
      category [H, W] int (RGB | depth | semantic strips).
    extra_sections: HTML placed with the pictures (e.g. `mapping_section`).
    captions: the spoken captions in order: dicts with step, caption, pose [3], rgb
      [H, W, 3] uint8 (the view), and optionally nouns, clip_s.
    views: uint8 [T + 1, H, W, 3] the view at every pose of `trajectory`, for the MP4; None
      writes no video.
    fps: video frames (steps) per second.
  """
  os.makedirs(out_dir, exist_ok=True)
  captions = [dict(c) for c in captions or []]
  entries = number_captions(captions)
  with open(os.path.join(out_dir, "episode.json"), "w") as f:
    json.dump(summary, f, indent=2)
  traj = np.asarray(trajectory)
  draw.draw_floorplan(scene, os.path.join(out_dir, "floorplan.png"),
                      title=summary.get("scene", ""), trajectory=traj[:, :2])
  plot_curve(os.path.join(out_dir, "area.png"), np.arange(1, len(area_curve) + 1), area_curve,
             "area seen (m²)", "Explored area over time")
  plot_caption_map(os.path.join(out_dir, "captions_map.png"), scene, traj, entries)
  video_html = ""
  if views is not None:
    from jaxplore.report import video
    video.write_video(os.path.join(out_dir, "episode.mp4"), video.apartment_image(scene), traj,
                      views, captions, fps=fps)
    video_html = ('<figure><video src="episode.mp4" controls muted loop playsinline '
                  'preload="metadata" width="512"></video><figcaption>The episode at '
                  f"{fps} steps/s: view, map and the caption being spoken "
                  '(<a href="episode.mp4">episode.mp4</a>)</figcaption></figure>')
  said = []
  big = len(entries) <= 24       # a long list gets thumbnails at the view's own size
  for c in entries:
    k = c["number"] - 1
    name = f"caption_{k + 1:03d}.png"
    rgb = np.asarray(c["rgb"])
    Image.fromarray(rgb.repeat(2, 0).repeat(2, 1) if big and rgb.shape[0] < 200 else rgb
                    ).save(os.path.join(out_dir, name))
    extra = []
    if c.get("nouns"):
      extra.append("names " + ", ".join(c["nouns"]))
    if c.get("clip_s") is not None:
      extra.append(f"CLIP-S {c['clip_s']:.2f}")
    said.append(f'<figure class="cap{"" if big else " small"}"><img src="{name}" '
                f'alt="view at step {c["step"]}"><figcaption><b>{k + 1}.</b> '
                f'{_steps_text(c["steps"])}: {html.escape(c["caption"])}<br><small>'
                f'{html.escape(" · ".join(extra))}</small></figcaption></figure>')
  cells = []
  for i, fr in enumerate(frames):
    name = f"frame_{i:03d}.png"
    Image.fromarray(frame_strip(fr["rgb"], fr["depth"], fr["category"], max_depth)).save(
        os.path.join(out_dir, name))
    caption = html.escape(fr.get("caption", ""))
    cells.append(f'<figure><img src="{name}" alt="frame at step {fr["step"]}"><figcaption>'
                 f'step {fr["step"]}{": " + caption if caption else ""}</figcaption></figure>')
  rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                 for k, v in summary.items() if not isinstance(v, (list, dict)))
  said_html = ("".join(said) if said else "<p>The speaker chose no view in this episode.</p>")
  page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>jaxplore episode {html.escape(str(summary.get("scene", "")))}</title>
<style>body{{font-family:sans-serif;margin:2em auto;max-width:1100px;padding:0 1em;
line-height:1.45;color:#222}} img,video{{max-width:100%}} h2{{margin-top:1.6em}}
figure{{display:inline-block;margin:.5em;vertical-align:top}} figure.cap{{width:270px}}
figure.cap.small{{width:140px;font-size:.85em}}
figcaption{{font-size:.9em}} table{{border-collapse:collapse;font-size:.9em}}
td,th{{border:1px solid #ccc;padding:.2em .6em;text-align:left}}
.cards{{display:flex;gap:1em;margin:1em 0}} .card{{border:1px solid #ddd;border-radius:6px;
padding:.5em 1em;min-width:8em}} .card .v{{font-size:1.5em;font-weight:bold}}
.card .k{{color:#666;font-size:.85em}} .row{{display:flex;flex-wrap:wrap;align-items:flex-start}}
</style></head><body>
<h1>jaxplore episode: {html.escape(str(summary.get("scene", "")))}</h1>
{summary_html(summary)}
{_cards(summary)}
<h2>The episode</h2><div class="row">{video_html}
<figure><img src="captions_map.png" alt="map of where each caption was said" width="520">
<figcaption>Where each caption was said; the arrow is the robot's heading.</figcaption></figure>
</div>
<h2>What was said</h2>{said_html}
{"".join(extra_sections or [])}
<h2>Floor plan and trajectory</h2><img src="floorplan.png" alt="floor plan">
<h2>Explored area</h2><img src="area.png" alt="area seen over time">
<h2>Frames (RGB | depth | semantic)</h2>{"".join(cells)}
<h2>All metrics</h2><table>{rows}</table>
</body></html>"""
  path = os.path.join(out_dir, "report.html")
  with open(path, "w") as f:
    f.write(page)
  return path
