"""The trained mapper and pose estimator, rebuilt from a checkpoint without the training code.

    map_fn, pose_fn, params, sidecar = load_mapping_models("weights/mapper")
    probs = map_fn(params["mapper"], rgb, depth)          # [.., L, L, 2] float32

The sidecar's "mapper" / "pose" entries (`MapperConfig` / `PoseConfig` as JSON) rebuild the
models' graph definitions; the parameter shapes come from `nnx.eval_shape` of the
constructors (nothing is initialised), and the arrays from the checkpoint's `params/` entries
(a training state's optimiser entries and rollout state are not read).
"""
from __future__ import annotations

from typing import Any

from flax import nnx

from jaxplore import checkpoint as ckpt_lib
from jaxplore.mapping import mapper as mapper_lib
from jaxplore.mapping import pose as pose_lib
from jaxplore.mapping import train as train_lib

KIND = "jaxplore.mapper+pose"


def abstract_models(mapper_cfg: mapper_lib.MapperConfig, pose_cfg: pose_lib.PoseConfig
                    ) -> tuple[train_lib.Models, dict[str, Any]]:
  """(graph definitions, {'mapper', 'pose'} nnx.Param states of ShapeDtypeStructs).

  Shapes only: `nnx.eval_shape` of the constructors, so no parameter is drawn.
  """
  m_def, m_params = nnx.split(nnx.eval_shape(
      lambda: mapper_lib.Mapper(mapper_cfg, rngs=nnx.Rngs(0))), nnx.Param)
  p_def, p_params = nnx.split(nnx.eval_shape(
      lambda: pose_lib.PoseEstimator(pose_cfg, rngs=nnx.Rngs(0))), nnx.Param)
  return train_lib.Models(m_def, p_def), {"mapper": m_params, "pose": p_params}


def load_mapping_models(workdir: str, step: int | None = None):
  """Rebuilds the mapper and pose estimator of a `jaxplore train mapper` workdir (or of a
  shipped folder such as weights/mapper) from its sidecar.

  Returns:
    (map_fn, pose_fn, params {'mapper', 'pose'}, sidecar dict); map_fn / pose_fn as in
    `jaxplore.mapping.train.make_apply`.

  Raises:
    FileNotFoundError: no checkpoint in workdir.
    checkpoint.CheckpointMismatchError: the arrays don't fit the sidecar's models.
    checkpoint.StorageError: the checkpoint cannot be read.
  """
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None, create=False)
  try:
    step = ckpt.resolve(step)
    side = ckpt.read_sidecar(step)
    mcfg = ckpt_lib.config_from_json(mapper_lib.MapperConfig, side["mapper"])
    # Checkpoints from before the scan-matching volume (no "scan_match" key, e.g.
    # weights/mapper-cpu-small) hold the CNN-only estimator: rebuild that one.
    pcfg = ckpt_lib.config_from_json(pose_lib.PoseConfig, {"scan_match": None, **side["pose"]})
    models, like = abstract_models(mcfg, pcfg)
    params = ckpt_lib.restore_like(ckpt, step, {"params": like})["params"]
  finally:
    ckpt.close()
  map_fn, pose_fn = train_lib.make_apply(models)
  return map_fn, pose_fn, params, side
