"""The described-views dataset: rendered robot views with 5 ground-truth reference captions.

    path = generate_views("train", 1000, "data/views-train")        # COCO-format folder
    ds = jaxplore.caption.data.load_caption_folder(path)

Pipeline per chunk (one apartment, `views_per_scene` views):
  1. poses: for each view, `candidates` robot poses in free space with >= 0.3 m clearance in
     the robot's reachable area (one start pose plus random free cells, random yaw);
  2. screening: all candidates rendered at low resolution in one jitted+vmapped call; a view
     keeps its first candidate that sees an object above the area threshold and is not facing
     a wall point-blank, else its candidate that sees the most objects;
  3. the chosen poses rendered at the captioner's resolution (one jitted+vmapped call);
  4. ground truth per view (host numpy): visible instances and fractions, colour of the
     visible parts, size relative to the category, pairwise relations, the robot's room;
  5. `describe.describe` writes 5 captions.

The renderer is run on a copy of the scene whose instance ids are *slot codes* (box slot s ->
s + 1, cylinder slot s -> NB + s + 1), so one render gives each pixel's primitive: its object
instance and its albedo follow by table lookup (the colour is named from the parts actually in
view: a bed seen from above is its white linen, not its wooden frame).

Determinism: view k's poses and captions draw only from
`np.random.default_rng([FAMILY, SPLIT, seed, k])`, and chunk c shows apartment
`(c + scene_offset(seed, n)) % n` of the n = num_scenes(family, split), so a folder is a
function of (family, split, seed, count, size, settings), and its first n views do not depend
on count. Seed s starts at floor(n · frac(s · 0.618...)) (a golden-ratio sequence): seed 0 at
apartment 0, and seeds within three of each other start >= 14 % of the split apart (seeds 0,
1, 2 of a 100-apartment split at 0, 61, 23), so small sets of nearby seeds show different
apartments on any split size (a fixed stride of 101 wraps to 1 on a 100-apartment split).

`generate_many` makes several folders (splits, families) with one pool of worker processes,
so each worker compiles its renders once for all of them.
"""
from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from jaxplore.caption import data, describe
from jaxplore.scenes import catalog, generate, raster, types
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.render import render

_FAMILY = {"small": 0, "large": 1}
_SPLIT = {"train": 0, "val": 1, "test": 2}
_GOLDEN = (5 ** 0.5 - 1) / 2  # seeds' start apartments: the golden-ratio (Weyl) sequence


def scene_offset(seed: int, num_scenes: int) -> int:
  """First apartment of dataset seed `seed` on a split of `num_scenes` apartments.

  floor(num_scenes · frac(seed · (√5 − 1)/2)): 0 for seed 0; the offsets of any seeds
  s < s' <= s + 3 lie >= 0.146 · num_scenes apart (cyclically), so their first chunks show
  different apartments (module docstring).
  """
  return int(num_scenes * ((seed * _GOLDEN) % 1.0)) % num_scenes


@dataclasses.dataclass(frozen=True)
class ViewsConfig:
  """Settings of the described-views generator.

  Attributes:
    size: image side, pixels (the captioner's input resolution).
    views_per_scene: views per apartment (one render chunk).
    candidates: poses tried per view (screened at low resolution).
    screen_size: side of the screening render, pixels.
    clearance: minimum distance from the robot's cell centre to any obstacle, metres.
    min_fraction: an object is *visible* when its pixels cover at least this image fraction.
    min_open_depth: a candidate whose median depth is below this faces a wall, metres.
    next_to: horizontal gap below which two objects are 'next to' each other, metres.
    behind: depth gap above which overlapping objects are 'in front of' / 'behind', metres.
    left_right: image-x centroid gap (fraction of the width) for 'left of' / 'right of'.
    max_objects: object groups a caption set mentions at most.
    captions: reference captions per view.
  """
  size: int = 224
  views_per_scene: int = 8
  candidates: int = 4
  screen_size: int = 32
  clearance: float = 0.3
  min_fraction: float = 0.015
  min_open_depth: float = 0.8
  next_to: float = 0.5
  behind: float = 0.8
  left_right: float = 0.12
  max_objects: int = 3
  captions: int = 5

  def __post_init__(self):
    if not 16 <= self.size <= 1024:
      raise ValueError(f"--size={self.size} must lie in 16..1024 pixels")
    if self.views_per_scene < 1 or self.candidates < 1:
      raise ValueError("views_per_scene and candidates must be >= 1")
    if not 0.0 < self.min_fraction < 1.0:
      raise ValueError(f"min_fraction={self.min_fraction} must lie in (0, 1)")
    if self.captions < 1:
      raise ValueError(f"captions={self.captions} must be >= 1")

  def camera(self, side: int | None = None) -> CameraConfig:
    """The robot's camera (0.88 m, HFOV 90 deg) at side x side pixels."""
    side = side or self.size
    return CameraConfig(width=side, rows=side)


# ----------------------------------------------------------------------------------------
# Rendering (device).

def slot_coded(scene: types.Scene) -> types.Scene:
  """The scene with each primitive's instance id replaced by its slot code (0 = plane)."""
  nb, nc = scene.box_instance.shape[-1], scene.cyl_instance.shape[-1]
  return scene.replace(box_instance=np.arange(1, nb + 1, dtype=np.int32),
                       cyl_instance=np.arange(nb + 1, nb + nc + 1, dtype=np.int32))


def _frames(scene: types.Scene, poses: jax.Array, camera: CameraConfig):
  """vmapped render of a slot-coded scene: (rgb [V,H,W,3] uint8, depth [V,H,W], code [V,H,W])."""
  out = jax.vmap(render, in_axes=(None, 0, None))(scene, poses, camera)
  return out["rgb"], out["depth"], out["instance"]


# One compiled program per camera: every apartment of a family has the same shapes.
_render_chunk = jax.jit(_frames, static_argnums=2)


def _screen(scene: types.Scene, poses: jax.Array, camera: CameraConfig):
  _, depth, code = _frames(scene, poses, camera)
  return depth, code


_render_screen = jax.jit(_screen, static_argnums=2)


# ----------------------------------------------------------------------------------------
# Poses (host).

def free_cells(scene: types.Scene, clearance: float = 0.3) -> np.ndarray:
  """[K] flat indices of cells a robot pose may stand on.

  A cell qualifies when its centre is >= clearance + one cell from any non-free cell (so a
  pose jittered inside the cell keeps >= clearance), it lies in a room, and it is connected
  to a start pose (the robot's reachable area, not a pocket behind furniture).
  """
  occ = np.asarray(scene.occupancy)
  dist = raster.clearance(occ)
  ok = (dist >= clearance + types.CELL_SIZE) & (np.asarray(scene.room_index) >= 0)
  labels, _ = ndimage.label(ok)
  g = occ.shape[0]
  starts = np.asarray(scene.start_pose)[:, :2] / types.CELL_SIZE
  si = np.clip(starts[:, 1].astype(int), 0, g - 1)
  sj = np.clip(starts[:, 0].astype(int), 0, g - 1)
  keep = np.unique(labels[si, sj])
  keep = keep[keep > 0]
  return np.flatnonzero(np.isin(labels, keep))


def sample_poses(scene: types.Scene, cells: np.ndarray, rng: np.random.Generator,
                 num: int) -> np.ndarray:
  """[num, 3] float32 (x, y, yaw) candidates: a start pose, then random free cells.

  Yaw is uniform in [-pi, pi); positions of free cells are jittered within the cell.
  """
  out = np.zeros((num, 3), np.float32)
  starts = np.asarray(scene.start_pose)
  g = scene.occupancy.shape[-1]
  for n in range(num):
    if n == 0 or len(cells) == 0:
      out[n, :2] = starts[rng.integers(len(starts)), :2]
    else:
      i, j = divmod(int(cells[rng.integers(len(cells))]), g)
      out[n, :2] = (np.array([j, i]) + 0.5 + rng.uniform(-0.5, 0.5, 2)) * types.CELL_SIZE
    out[n, 2] = rng.uniform(-np.pi, np.pi)
  return out


def room_at(scene: types.Scene, pose: np.ndarray) -> str | None:
  """`catalog.ROOM_TYPES` name of the room containing the pose's cell, or None."""
  g = scene.occupancy.shape[-1]
  i = int(np.clip(pose[1] / types.CELL_SIZE, 0, g - 1))
  j = int(np.clip(pose[0] / types.CELL_SIZE, 0, g - 1))
  r = int(np.asarray(scene.room_index)[i, j])
  if r < 0:
    return None
  t = int(np.asarray(scene.room_type)[r])
  return catalog.ROOM_TYPES[t] if t >= 0 else None


# ----------------------------------------------------------------------------------------
# Ground truth of a view (host).

@dataclasses.dataclass(frozen=True)
class InstanceShape:
  """Per-instance geometry from the slot arrays, [NI] arrays (metres, radians)."""
  size: list  # 'small' | 'large' | None per instance id
  center: np.ndarray  # [NI, 2] footprint centre
  half: np.ndarray    # [NI, 2] footprint half-sizes in the object's frame
  yaw: np.ndarray     # [NI]
  bottom: np.ndarray  # [NI] lowest z
  top: np.ndarray     # [NI] highest z


def instance_shapes(scene: types.Scene) -> InstanceShape:
  """Footprint, height range and size word of every object instance.

  Size: each of width, depth, height is placed in its category's catalog range (0 = lowest,
  1 = highest); the mean below 0.25 is 'small', above 0.75 'large'.
  """
  ni = scene.instance_category.shape[-1]
  bi, ci = np.asarray(scene.box_instance), np.asarray(scene.cyl_instance)
  bc, bh, by = map(np.asarray, (scene.box_center, scene.box_half, scene.box_yaw))
  cc, cr, chh = map(np.asarray, (scene.cyl_center, scene.cyl_radius, scene.cyl_half_height))
  sizes, center = [None] * ni, np.zeros((ni, 2), np.float32)
  half, yaw = np.zeros((ni, 2), np.float32), np.zeros(ni, np.float32)
  bottom, top = np.zeros(ni, np.float32), np.zeros(ni, np.float32)
  for inst in range(1, int(scene.num_instances) + 1):
    cat = int(scene.instance_category[inst])
    if cat < types.FIRST_OBJECT_CATEGORY:
      continue
    b, c = np.flatnonzero(bi == inst), np.flatnonzero(ci == inst)
    th = float(by[b[0]]) if len(b) else 0.0  # an object's parts share its yaw
    rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])  # world -> local
    lo, hi = [], []
    for centres, ext in ((bc[b, :2], bh[b, :2]), (cc[c, :2], np.stack([cr[c], cr[c]], -1))):
      local = centres @ rot.T
      lo.append(local - ext)
      hi.append(local + ext)
    lo, hi = np.concatenate(lo).min(0), np.concatenate(hi).max(0)
    zs_lo = np.concatenate([bc[b, 2] - bh[b, 2], cc[c, 2] - chh[c]])
    zs_hi = np.concatenate([bc[b, 2] + bh[b, 2], cc[c, 2] + chh[c]])
    center[inst] = rot.T @ ((lo + hi) / 2)
    half[inst], yaw[inst] = (hi - lo) / 2, th
    bottom[inst], top[inst] = zs_lo.min(), zs_hi.max()
    dims = np.array([hi[0] - lo[0], hi[1] - lo[1], top[inst]])
    spec = catalog.object_spec(cat)
    rel = [(v - a) / (z - a) for v, (a, z) in zip(dims, spec.size) if z - a > 1e-6]
    t = float(np.mean(rel)) if rel else 0.5
    sizes[inst] = "small" if t < 0.25 else "large" if t > 0.75 else None
  return InstanceShape(sizes, center, half, yaw, bottom, top)


def _is_on(a: int, b: int, shape: InstanceShape) -> bool:
  """Instance a rests on b: a's bottom at b's top and a's centre over b's footprint."""
  if abs(shape.bottom[a] - shape.top[b]) > 0.05:
    return False
  d = shape.center[a] - shape.center[b]
  c, s = np.cos(shape.yaw[b]), np.sin(shape.yaw[b])
  local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
  return bool((np.abs(local) <= shape.half[b]).all())


def view_facts(code: np.ndarray, depth: np.ndarray, pose: np.ndarray, scene: types.Scene,
               shape: InstanceShape, lut_instance: np.ndarray, lut_rgb: np.ndarray,
               cfg: ViewsConfig) -> tuple[describe.ViewFacts, list[dict]]:
  """Ground truth of one rendered view.

  Args:
    code: [H, W] int32 slot codes from the slot-coded render.
    depth: [H, W] float32 z-depth, metres (0 = no return).
    pose: [3] (x, y, yaw).
    lut_instance: [1 + NB + NC] instance id of each slot code; lut_rgb: [.., 3] albedo.

  Returns:
    (facts for `describe`, metadata: one dict per visible instance, most visible first).
  """
  h, w = code.shape
  inst = lut_instance[code]
  frac = np.bincount(inst.ravel(), minlength=lut_instance.max() + 1) / inst.size
  frac[0] = 0.0
  visible = [int(i) for i in np.argsort(-frac, kind="stable") if frac[i] >= cfg.min_fraction]
  cam = cfg.camera(w)
  x_n, _ = cam.normalised_coords()
  cols = np.broadcast_to(np.arange(w)[None], (h, w))
  cos, sin = np.cos(pose[2]), np.sin(pose[2])
  meta, stats = [], {}
  for i in visible:
    m = inst == i
    cat = catalog.CATEGORY_NAMES[int(scene.instance_category[i])]
    codes, counts = np.unique(code[m], return_counts=True)
    names = describe.colour_names(lut_rgb[codes])
    votes: dict[str, int] = {}
    for n, k in zip(names, counts):
      votes[n] = votes.get(n, 0) + int(k)
    colour = max(votes, key=lambda n: (votes[n], -describe.COLOURS.index(n)))
    d = depth[m]
    valid = d > 0
    d_med = float(np.median(d[valid])) if valid.any() else float(cam.max_depth)
    # World xy of the instance's pixels (subsampled), for the 'next to' gap.
    step = max(1, int(valid.sum()) // 256)
    dd, xx = d[valid][::step], x_n[cols[m][valid]][::step]
    pts = np.stack([pose[0] + cos * dd + sin * xx * dd, pose[1] + sin * dd - cos * xx * dd], -1)
    c_cols = cols[m]
    stats[i] = dict(x=float(c_cols.mean()) / w, lo=np.percentile(c_cols, 10) / w,
                    hi=np.percentile(c_cols, 90) / w, depth=d_med, pts=pts)
    meta.append(dict(category=cat, instance=i, fraction=round(float(frac[i]), 5),
                     colour=colour, size=shape.size[i], x=round(stats[i]["x"], 4),
                     depth=round(d_med, 3)))
  # Group instances by category, most visible category first; the group's representative
  # (its largest instance) carries the colour, size and relations.
  groups: dict[str, list[int]] = {}
  for i, mm in zip(visible, meta):
    groups.setdefault(mm["category"], []).append(i)
  order = sorted(groups, key=lambda c: -sum(frac[i] for i in groups[c]))
  objects, reps = [], []
  for c in order:
    rep = groups[c][0]
    mrep = next(mm for mm in meta if mm["instance"] == rep)
    objects.append(describe.ObjectFact(c, len(groups[c]), mrep["colour"], mrep["size"],
                                       float(sum(frac[i] for i in groups[c]))))
    reps.append(rep)
  relations = {}
  for a_idx, a in enumerate(reps):
    for b_idx, b in enumerate(reps):
      if a_idx != b_idx:
        r = _relation(a, b, stats, shape, cfg)
        if r is not None:
          relations[(a_idx, b_idx)] = r
  room = room_at(scene, pose)
  return describe.ViewFacts(room, tuple(objects), relations), meta


def _relation(a: int, b: int, stats: dict, shape: InstanceShape, cfg: ViewsConfig):
  """Where instance a is relative to b, as a `describe.RELATIONS` key, or None."""
  if _is_on(a, b, shape):
    return "on"
  sa, sb = stats[a], stats[b]
  overlap = min(sa["hi"], sb["hi"]) - max(sa["lo"], sb["lo"]) > 0
  if overlap and sb["depth"] - sa["depth"] > cfg.behind:
    return "in front of"
  if overlap and sa["depth"] - sb["depth"] > cfg.behind:
    return "behind"
  gap = np.min(np.linalg.norm(sa["pts"][:, None] - sb["pts"][None], axis=-1))
  if gap < cfg.next_to:
    return "next to"
  if sa["x"] + cfg.left_right < sb["x"]:
    return "left of"
  if sb["x"] + cfg.left_right < sa["x"]:
    return "right of"
  return None


# ----------------------------------------------------------------------------------------
# The dataset.

def view_rng(family: str, split: str, seed: int, index: int) -> np.random.Generator:
  """The generator of view `index`: its poses and captions draw from nothing else."""
  return np.random.default_rng([_FAMILY[family], _SPLIT[split], seed, index])


def _choose(depth: np.ndarray, code: np.ndarray, lut_instance: np.ndarray,
            cfg: ViewsConfig) -> int:
  """Index of the candidate a view keeps, from [M, h, w] screening depth and codes."""
  best, best_n = 0, -1
  for m in range(len(code)):
    inst = lut_instance[code[m]]
    frac = np.bincount(inst.ravel(), minlength=lut_instance.max() + 1) / inst.size
    n = int((frac[1:] >= cfg.min_fraction).sum())
    d = depth[m][depth[m] > 0]
    open_view = d.size > 0 and np.median(d) >= cfg.min_open_depth
    if n >= 1 and open_view:
      return m
    if n + open_view > best_n:
      best, best_n = m, n + open_view
  return best


def generate_views(split: types.Split, count: int, out: str, family: types.Family = "small",
                   size: int = 224, seed: int = 0, config: ViewsConfig | None = None,
                   progress: bool = False, workers: int = 1,
                   shard: tuple[int, int] | None = None) -> str:
  """Writes a described-views COCO-format folder; returns its path.

  Layout: out/images/<id:06d>.png (uint8 RGB, size x size) and out/captions.json with
  "images" [{id, file_name, width, height, scene, pose, room, objects}], "annotations"
  [{id, image_id, caption}] (`config.captions` per image) and "info" (the settings). `scene`
  is 'family/split/index', `pose` [x m, y m, yaw rad], `room` the robot's room type, and
  `objects` the visible instances (fraction >= min_fraction, most visible first) with
  category, instance, fraction, colour, size, x (image centroid / width), depth (median, m).

  Args:
    split: 'train' | 'val' | 'test' apartments.
    count: number of views (images), >= 1.
    out: output folder (created; existing files of the same names are overwritten).
    family: apartment family.
    size: image side in pixels (overrides config.size).
    seed: dataset seed, >= 0.
    config: generator settings (defaults: ViewsConfig()).
    progress: show a tqdm bar.
    workers: > 1 runs that many processes, one shard each (the host half, apartment
      generation and captioning, is the bound once rendering is on a GPU) and merges their
      captions; the folder is identical to a one-process run.
    shard: (i, n): only chunks c with c % n == i, captions to `captions.shard-i.json`
      (what a worker does; `merge_shards` joins them).
  """
  from PIL import Image

  if split not in _SPLIT:
    raise ValueError(f"unknown split {split!r}; choose one of {list(_SPLIT)}")
  if family not in _FAMILY:
    raise ValueError(f"unknown family {family!r}; choose one of {list(_FAMILY)}")
  if count < 1:
    raise ValueError(f"--count={count} must be >= 1")
  if seed < 0:
    raise ValueError(f"--seed={seed} must be >= 0")
  if workers < 1:
    raise ValueError(f"--workers={workers} must be >= 1")
  if workers > 1 and shard is None:
    return _run_workers(split, count, out, family, size, seed, config, workers, progress)
  cfg = dataclasses.replace(config or ViewsConfig(), size=size)
  camera, screen_cam = cfg.camera(), cfg.camera(min(cfg.screen_size, cfg.size))
  num_scenes = generate.num_scenes(family, split)
  v, m = cfg.views_per_scene, cfg.candidates
  os.makedirs(os.path.join(out, "images"), exist_ok=True)
  images, annotations = [], []
  bar = None
  if progress:
    from tqdm import tqdm
    bar = tqdm(total=count, desc=f"views {family}/{split}", unit="view")
  chunks = range((count + v - 1) // v)
  if shard is not None:
    chunks = chunks[shard[0]::shard[1]]
  for chunk in chunks:
    index = (chunk + scene_offset(seed, num_scenes)) % num_scenes
    scene = generate.generate_scene(family, split, index)
    coded = jax.device_put(slot_coded(scene))
    lut_instance = np.concatenate([[0], scene.box_instance, scene.cyl_instance]).astype(np.int64)
    lut_rgb = np.concatenate([np.zeros((1, 3)), scene.box_rgb, scene.cyl_rgb])
    cells = free_cells(scene, cfg.clearance)
    shape = instance_shapes(scene)
    ids = list(range(chunk * v, min(count, (chunk + 1) * v)))
    rngs = [view_rng(family, split, seed, k) for k in ids]
    cand = np.zeros((v, m, 3), np.float32)  # padded to v views: one compiled shape
    for n, rng in enumerate(rngs):
      cand[n] = sample_poses(scene, cells, rng, m)
    s_depth, s_code = jax.device_get(_render_screen(coded, jnp.asarray(cand.reshape(-1, 3)),
                                                    screen_cam))
    s_depth = s_depth.reshape(v, m, *s_depth.shape[1:])
    s_code = s_code.reshape(v, m, *s_code.shape[1:])
    poses = np.stack([cand[n, _choose(s_depth[n], s_code[n], lut_instance, cfg)]
                      for n in range(v)])
    rgb, depth, code = jax.device_get(_render_chunk(coded, jnp.asarray(poses), camera))
    for n, (k, rng) in enumerate(zip(ids, rngs)):
      facts, meta = view_facts(code[n], depth[n], poses[n], scene, shape, lut_instance,
                               lut_rgb, cfg)
      caps = describe.describe(facts, rng, num=cfg.captions, max_objects=cfg.max_objects)
      name = f"{k:06d}.png"
      Image.fromarray(rgb[n]).save(os.path.join(out, "images", name))
      images.append(dict(id=k, file_name=name, width=cfg.size, height=cfg.size,
                         scene=f"{family}/{split}/{index}",
                         pose=[round(float(x), 4) for x in poses[n]], room=facts.room,
                         objects=meta))
      for c in caps:
        annotations.append(dict(id=len(annotations), image_id=k, caption=c))
    if bar is not None:
      bar.update(len(ids))
  if bar is not None:
    bar.close()
  info = dict(generator="jaxplore.caption.views", family=family, split=split, seed=seed,
              count=count, camera=dataclasses.asdict(camera), config=dataclasses.asdict(cfg))
  name = "captions.json" if shard is None else f"captions.shard-{shard[0]}.json"
  with open(os.path.join(out, name), "w") as f:
    json.dump(dict(info=info, images=images, annotations=annotations), f, indent=1)
  return out


def merge_shards(out: str, num_shards: int, missing_ok: bool = False) -> str:
  """Joins `captions.shard-{0..n-1}.json` into `captions.json` (ids sorted, annotation ids
  renumbered in image order, as a one-process run writes them) and removes the shards.

  missing_ok: join the shards that exist (a folder cut short by a deadline,
  `generate_many`); its info records the shards joined. ValueError if none exists.
  """
  images, annotations, info, done = [], [], None, []
  for i in range(num_shards):
    path = os.path.join(out, f"captions.shard-{i}.json")
    if missing_ok and not os.path.isfile(path):
      continue
    done.append(i)
    with open(path) as f:
      part = json.load(f)
    info = part["info"]
    images += part["images"]
    annotations += part["annotations"]
  images.sort(key=lambda im: im["id"])
  order = {im["id"]: n for n, im in enumerate(images)}
  annotations.sort(key=lambda a: (order[a["image_id"]], a["id"]))
  annotations = [dict(a, id=n) for n, a in enumerate(annotations)]
  if info is None:
    raise ValueError(f"{out}: no captions.shard-*.json to merge")
  if len(done) < num_shards:
    info = dict(info, count=len(images), shards=f"{len(done)} of {num_shards}")
  with open(os.path.join(out, "captions.json"), "w") as f:
    json.dump(dict(info=info, images=images, annotations=annotations), f, indent=1)
  for i in done:
    os.remove(os.path.join(out, f"captions.shard-{i}.json"))
  return out


def _generate_shard(kwargs: dict) -> None:
  """One worker's part of `generate_views(workers=N)` (runs in a spawned process)."""
  generate_views(**kwargs)


def _worker_env() -> None:
  # Before the worker's first JAX call: GPU workers must not each pre-allocate most of the
  # device memory.
  os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"


def _run_workers(split, count, out, family, size, seed, config, workers, progress) -> str:
  import concurrent.futures
  import multiprocessing
  # Each worker is its own process (own JAX runtime): the host work is Python, and threads
  # would share one GIL. Spawned, not forked: a fork of a process with a live JAX runtime
  # can deadlock.
  jobs = [dict(split=split, count=count, out=out, family=family, size=size, seed=seed,
               config=config, progress=progress and i == 0, shard=(i, workers))
          for i in range(workers)]
  with concurrent.futures.ProcessPoolExecutor(
      workers, mp_context=multiprocessing.get_context("spawn"),
      initializer=_worker_env) as pool:
    for job, future in zip(jobs, [pool.submit(_generate_shard, j) for j in jobs]):
      try:
        future.result()
      except Exception as err:  # noqa: BLE001 - name the shard, keep the cause
        raise RuntimeError(f"view worker {job['shard'][0]} of {workers} failed: {err}; "
                           "rerun with workers=1 to see the traceback") from err
  return merge_shards(out, workers)


@dataclasses.dataclass(frozen=True)
class FolderSpec:
  """One folder of `generate_many`: the arguments of `generate_views`.

  shards: pieces its chunks are split into (0: one per worker; more, smaller pieces cut a
    deadline finer). required: False lets a deadline cut the folder short.
  """
  split: str
  count: int
  out: str
  family: str = "small"
  size: int = 224
  seed: int = 0
  config: ViewsConfig | None = None
  shards: int = 0
  required: bool = True


def generate_many(specs: list[FolderSpec], workers: int = 1, progress: bool = False,
                  deadline: float | None = None) -> list[str]:
  """Writes several described-views folders; returns their paths.

  With workers > 1 one pool of spawned processes serves every folder (each folder's chunks
  split into `spec.shards` shards, all queued at once, required folders first, the others
  interleaved): a worker compiles its renders once per family and image size, not once per
  folder. Each folder is identical to `generate_views` of its spec with one process.

  deadline: a `time.monotonic()` time after which no shard of a folder with required=False
  starts; those folders join the shards done (`merge_shards(missing_ok=True)`: fewer views,
  the same views as a full run has under those ids). Required folders always complete.
  """
  import time
  if workers < 1:
    raise ValueError(f"--workers={workers} must be >= 1")
  if workers == 1 and deadline is None:
    return [generate_views(f.split, f.count, f.out, family=f.family, size=f.size,
                           seed=f.seed, config=f.config, progress=progress) for f in specs]
  import concurrent.futures
  import multiprocessing

  def jobs_of(spec):
    n = spec.shards or workers
    return [(spec, n, dict(split=spec.split, count=spec.count, out=spec.out,
                           family=spec.family, size=spec.size, seed=spec.seed,
                           config=spec.config, progress=False, shard=(i, n)))
            for i in range(n)]

  import itertools
  first = [j for spec in specs if spec.required for j in jobs_of(spec)]
  rest = [jobs_of(spec) for spec in specs if not spec.required]
  # Round-robin over the optional folders, so a deadline cuts each of them alike.
  jobs = first + [j for group in itertools.zip_longest(*rest) for j in group if j]
  bar = None
  if progress:
    from tqdm import tqdm
    bar = tqdm(total=len(jobs), desc="view shards", unit="shard")
  ctx = multiprocessing.get_context("spawn")
  with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx,
                                              initializer=_worker_env) as pool:
    futures = [(spec, job, pool.submit(_generate_shard, job)) for spec, _, job in jobs]
    for spec, job, future in futures:
      if (deadline is not None and not spec.required and time.monotonic() > deadline
          and future.cancel()):
        continue
      try:
        future.result()
      except concurrent.futures.CancelledError:
        continue
      except Exception as err:  # noqa: BLE001 - name the shard, keep the cause
        raise RuntimeError(f"view worker {job['shard'][0]} of {job['shard'][1]} for "
                           f"{spec.out} failed: {err}; rerun with workers=1 to see the "
                           "traceback") from err
      if bar is not None:
        bar.update(1)
  if bar is not None:
    bar.close()
  return [merge_shards(spec.out, spec.shards or workers, missing_ok=not spec.required)
          for spec in specs]


FAMILIES = tuple(_FAMILY)   # the apartment families; "both" in a data config means all


def family_parts(folder: str, count: int) -> list[tuple[str, str, int]]:
  """(family, sub-folder, views) of a family="both" folder: `count` split evenly (the first
  families get the remainder), each family in `<folder>/parts/<family>`."""
  n = len(FAMILIES)
  return [(f, os.path.join(folder, "parts", f), count // n + (i < count % n))
          for i, f in enumerate(FAMILIES)]


def combine_folders(out: str, parts: list[str]) -> str:
  """Writes `out` as the union of described-views folders (e.g. one per family).

  Images are hard-linked (copied where links fail) as `out/images/<k>-<name>`; image ids
  are renumbered 0.. taking the parts in turn (view 0 of each part, then view 1, ...), so
  any first n views of the union mix the parts evenly (a val.max_images or
  scst.max_images prefix sees both families); annotation ids follow in image order. `info`
  lists the parts' infos. Each image keeps its `scene`, `pose`, `room` and `objects`, so
  grounding and region boxes work on the union as on its parts.
  """
  import itertools
  import shutil
  os.makedirs(os.path.join(out, "images"), exist_ok=True)
  metas = [data.read_captions_json(part) for part in parts]
  refs = []
  for meta in metas:
    by_image: dict = {}
    for a in meta["annotations"]:
      by_image.setdefault(a["image_id"], []).append(a)
    refs.append(by_image)
  order = [x for group in itertools.zip_longest(
      *[[(k, im) for im in meta["images"]] for k, meta in enumerate(metas)]) for x in group
      if x is not None]
  images, annotations = [], []
  for k, im in order:
    part = parts[k]
    name = im["file_name"][len("images/"):] if im["file_name"].startswith(
        "images/") else im["file_name"]
    dst_name = f"{k}-{name}"
    src, dst = os.path.join(part, "images", name), os.path.join(out, "images", dst_name)
    if os.path.lexists(dst):
      os.remove(dst)
    try:
      os.link(src, dst)
    except OSError:
      shutil.copyfile(src, dst)
    new_id = len(images)
    images.append(dict(im, id=new_id, file_name=dst_name))
    for a in refs[k].get(im["id"], []):
      annotations.append(dict(a, id=len(annotations), image_id=new_id))
  infos = [meta.get("info") for meta in metas]
  with open(os.path.join(out, "captions.json"), "w") as f:
    json.dump(dict(info=dict(generator="jaxplore.caption.views.combine_folders", parts=infos),
                   images=images, annotations=annotations), f, indent=1)
  return out


def ensure_views(folder: str, split: str, count: int, family: str, size: int,
                 seed: int, views_per_scene: int | None = None) -> data.CaptionDataset:
  """The described-views folder `folder`, generated first if it has no captions.json.

  Generation is deterministic in (split, count, family, size, seed, views_per_scene), so a
  training job, an evaluation and a fresh machine get the same folder. family="both" makes
  one folder per family (`family_parts`, count split evenly) and their union in `folder`
  (`combine_folders`).

  Args:
    family: 'small', 'large' or 'both'.
    views_per_scene: views per apartment (None: `ViewsConfig`'s 8).

  Raises:
    checkpoint.StorageError: the folder cannot be written (one line naming it and the fix).
    ValueError: the folder's captions.json lists no captioned image.
  """
  from jaxplore import checkpoint

  if family not in FAMILIES + ("both",):
    raise ValueError(f"data.family={family!r}: choose one of {list(FAMILIES) + ['both']}")
  if not os.path.isfile(os.path.join(folder, "captions.json")):
    checkpoint.check_writable(folder)
    config = (None if views_per_scene is None else
              ViewsConfig(size=size, views_per_scene=views_per_scene))
    specs = ([(family, folder, count)] if family != "both" else
             [p for p in family_parts(folder, count) if p[2] > 0])
    try:
      for fam, out, n in specs:
        if os.path.isfile(os.path.join(out, "captions.json")):
          continue
        print(f"generating {n} {fam}/{split} views ({size}x{size}, seed {seed}) in {out}",
              flush=True)
        generate_views(split, n, out, family=fam, size=size, seed=seed, progress=True,
                       config=config)
      if family == "both":
        combine_folders(folder, [out for _, out, _ in specs])
    except OSError as err:
      raise checkpoint.storage_error(err, folder) from None
  ds = data.load_caption_folder(folder)
  if len(ds) == 0:
    raise ValueError(f"{folder}/captions.json has no captioned images")
  return ds


def make_split_folders(root: str, size: int, n_train: int, n_eval: int,
                       train_views_per_scene: int = 16, workers: int = 1,
                       seed: int = 0, seconds: float = 0.0) -> dict[str, str]:
  """The train / val / test folders of a both-families recipe (scripts/gpu_captioner.sh).

  `root/<split>/parts/<family>` per family (`family_parts`; n_train views split evenly,
  `train_views_per_scene` per apartment; n_eval val and n_eval test views per family, 8 per
  apartment) made by one worker pool (`generate_many`), and their unions in `root/<split>`
  (`combine_folders`): the folders a family="both" config reads. Parts already written are
  kept. seconds > 0: a budget after which no further train shard starts (val and test
  always complete; the train folders keep the shards done, 4 per worker, both families
  alike). Returns {split: folder}.
  """
  import time
  deadline = time.monotonic() + seconds if seconds > 0 else None
  specs, unions = [], {}
  for split, count, per in (("train", n_train, train_views_per_scene),
                            ("val", 2 * n_eval, 8), ("test", 2 * n_eval, 8)):
    parts = family_parts(os.path.join(root, split), count)
    unions[split] = [p for _, p, n in parts if n > 0]
    cfg = ViewsConfig(size=size, views_per_scene=per)
    train = split == "train"
    specs += [FolderSpec(split, n, p, fam, size, seed, cfg,
                         shards=4 * workers if train and deadline else 0,
                         required=not (train and deadline))
              for fam, p, n in parts
              if n > 0 and not os.path.isfile(os.path.join(p, "captions.json"))]
  specs.sort(key=lambda f: not f.required)
  generate_many(specs, workers=workers, deadline=deadline)
  return {split: combine_folders(os.path.join(root, split), parts)
          for split, parts in unions.items()}


def main(argv=None) -> None:
  """`python -m jaxplore.caption.views --root DIR ...`: `make_split_folders` (a module run,
  so the spawned workers can re-import it)."""
  import argparse
  p = argparse.ArgumentParser(description=make_split_folders.__doc__.splitlines()[0])
  p.add_argument("--root", required=True)
  p.add_argument("--size", type=int, default=128)
  p.add_argument("--train", type=int, required=True, help="train views (both families)")
  p.add_argument("--eval", type=int, required=True, help="val and test views per family")
  p.add_argument("--train-views-per-scene", type=int, default=16)
  p.add_argument("--workers", type=int, default=1)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--seconds", type=float, default=0.0,
                 help="budget after which no further train shard starts (0: none)")
  a = p.parse_args(argv)
  out = make_split_folders(a.root, a.size, a.train, a.eval, a.train_views_per_scene,
                           a.workers, a.seed, a.seconds)
  print(json.dumps({s: len(data.read_captions_json(f)["images"]) for s, f in out.items()}),
        flush=True)


if __name__ == "__main__":
  main()
