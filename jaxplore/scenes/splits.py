"""The dataset: how many apartments each (family, split) holds, and their seeds.

A scene is named by (family, split, index). Its numpy seed is an injective integer code of
the three (plus a generator version), fed to `np.random.SeedSequence`, which hashes it into
the generator state. Distinct names give distinct seeds by construction, so no two scenes of
different splits can ever share a random stream.
"""
from __future__ import annotations

import numpy as np

from jaxplore.scenes import types

GENERATOR_VERSION = 2  # bump when generation changes so old seeds are not silently reused

SPLIT_SIZES: dict[str, dict[str, int]] = {
    "small": {"train": 1000, "val": 100, "test": 100},
    "large": {"train": 1000, "val": 100, "test": 100},
}
_FAMILY_CODE = {"small": 0, "large": 1}
_SPLIT_CODE = {"train": 0, "val": 1, "test": 2}


def check_index(family: types.Family, split: types.Split, index: int) -> None:
  """Raises ValueError naming the valid choices when (family, split, index) is not a scene."""
  if family not in SPLIT_SIZES:
    raise ValueError(f"unknown scene family {family!r}; choose one of {sorted(SPLIT_SIZES)}")
  if split not in _SPLIT_CODE:
    raise ValueError(f"unknown split {split!r}; choose one of {list(_SPLIT_CODE)}")
  n = SPLIT_SIZES[family][split]
  # A bool is an int to Python (True == 1) but never a scene's name.
  if isinstance(index, (bool, np.bool_)) or not hasattr(index, "__index__"):
    raise TypeError(f"scene index must be an int, got {type(index).__name__} {index!r}")
  if not 0 <= int(index) < n:
    raise ValueError(f"scene index {index} out of range for {family}/{split}: "
                     f"valid indices are 0..{n - 1}")


def scene_seed(family: types.Family, split: types.Split, index: int) -> int:
  """The integer seed of a scene: injective in (version, family, split, index)."""
  check_index(family, split, index)
  return (((GENERATOR_VERSION * 4 + _FAMILY_CODE[family]) * 4 + _SPLIT_CODE[split]) << 32
          | int(index))
