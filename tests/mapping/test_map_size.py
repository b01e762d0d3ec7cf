"""Every apartment of every split fits its family's global map from every start pose.

Generating all 2 x 1,200 apartments takes about 6 minutes (0.03 s small, 0.25 s large), so
the per-apartment reach (`registration.footprint_reach`: the largest |x| or |y| of an
apartment cell corner in a start pose's map frame, maximised over the 32 start poses) is
cached in fixtures/map_reach.json, rebuilt by running this file:

    python tests/mapping/test_map_size.py

The test checks the cache against freshly generated apartments of every split (so a
generator change that alters apartments without bumping splits.GENERATOR_VERSION fails
here), and every cached reach against the family's map (`registration.global_map_config`).
"""
from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest

from jaxplore.mapping import registration as reg
from jaxplore.scenes import generate, splits

CACHE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures", "map_reach.json")
SPLITS = ("train", "val", "test")


def scene_reach(family: str, split: str, index: int) -> float:
  """Max over the scene's start poses of its footprint reach, metres, rounded UP to 1 mm."""
  scene = generate.generate_scene(family, split, index)
  r = reg.footprint_reach(scene.occupancy, scene.start_pose)
  return math.ceil(float(r.max()) * 1000.0) / 1000.0


def build_cache(path: str = CACHE) -> dict:
  out = {"generator_version": splits.GENERATOR_VERSION, "rounding": "ceil to 1 mm",
         "reach_m": {}}
  for family in ("small", "large"):
    out["reach_m"][family] = {}
    for split in SPLITS:
      n = generate.num_scenes(family, split)
      out["reach_m"][family][split] = [scene_reach(family, split, i) for i in range(n)]
      print(family, split, max(out["reach_m"][family][split]), flush=True)
  with open(path, "w") as f:
    json.dump(out, f)
  return out


def _cache() -> dict:
  with open(CACHE) as f:
    return json.load(f)


def test_footprint_reach_hand_values():
  occ = np.zeros((10, 10), np.uint8)
  occ[2:5, 3:8] = 1           # x in [0.15, 0.40), y in [0.10, 0.25) at 5 cm cells
  occ[3, 9] = 2               # a separate cell: x in [0.45, 0.50), y in [0.15, 0.20)
  poses = np.array([[0.20, 0.15, 0.0],            # facing +x
                    [0.20, 0.15, math.pi / 2],    # facing +y: map x = world y
                    [0.0, 0.0, math.pi / 4]])
  r = reg.footprint_reach(occ, poses)
  # Row 3 spans x in [0.15, 0.50) (first/last cell span, an upper bound across the gap).
  np.testing.assert_allclose(r[0], 0.30, atol=1e-9)     # x = 0.50 is 0.30 m ahead
  np.testing.assert_allclose(r[1], 0.30, atol=1e-9)     # same distance, now to the right
  # From the origin at 45 degrees: corner (0.50, 0.20) -> map x = (0.5 + 0.2) / sqrt 2.
  np.testing.assert_allclose(r[2], 0.70 / math.sqrt(2), atol=1e-9)
  assert reg.footprint_reach(np.zeros((4, 4), np.uint8), poses).tolist() == [0, 0, 0]


def test_family_map_sizes():
  assert reg.global_map_config("small").size == 961
  assert reg.global_map_config("large").size == 2001
  cfg = reg.global_map_config("large", storage="obst4_expl4")
  assert cfg.size == 2001 and cfg.storage == "obst4_expl4"
  assert reg.global_map_config("small", size=101).size == 101
  np.testing.assert_allclose(reg.global_map_config("small").half_extent, 24.025)
  with pytest.raises(ValueError, match="unknown scene family 'medium'"):
    reg.global_map_config("medium")


def test_every_apartment_fits_its_family_map_from_every_start():
  cache = _cache()
  assert cache["generator_version"] == splits.GENERATOR_VERSION, (
      "scene generator changed version: rebuild with python tests/mapping/test_map_size.py")
  for family in ("small", "large"):
    half = reg.global_map_config(family).half_extent
    for split in SPLITS:
      reach = np.asarray(cache["reach_m"][family][split])
      assert len(reach) == generate.num_scenes(family, split)
      assert reach.max() <= half, (family, split, int(reach.argmax()), reach.max(), half)
      # The cache is what the generator makes today: 4 apartments a split, spread out.
      n = len(reach)
      for i in sorted({0, n // 3, (2 * n) // 3, n - 1}):
        assert scene_reach(family, split, i) == reach[i], (
            f"{family}/{split}/{i} changed: rebuild fixtures/map_reach.json "
            "(python tests/mapping/test_map_size.py)")
  # Why large needs 2001: at M = 961 some of its apartments fall off the map.
  large = np.concatenate([cache["reach_m"]["large"][s] for s in SPLITS])
  assert large.max() > reg.global_map_config("small").half_extent


if __name__ == "__main__":
  build_cache(sys.argv[1] if len(sys.argv) > 1 else CACHE)
