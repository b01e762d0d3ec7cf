"""Orbax checkpoints in `workdir/checkpoints/<step>`, with a JSON sidecar and shape checks.

Layout (one folder per saved step, written atomically by orbax):
    workdir/checkpoints/<step>/state/    the train state as a nested dict of arrays
    workdir/checkpoints/<step>/sidecar/  JSON: the model configs and the run's config
The state is saved as a plain nested dict keyed by parameter path ("params/mapper/dec/head/
kernel"), not as the live pytree, so that a checkpoint can be read back without the classes
that wrote it (`load_mapping_models` rebuilds the models from the sidecar alone) and so that
a model of the wrong shape is refused by name (`CheckpointMismatchError`) before orbax
touches an array.

Resume is automatic: `Checkpointer.latest_step()` is the newest complete step (orbax ignores
half-written temporary folders), `restore(like)` returns it in the structure of `like`.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointMismatchError(ValueError):
  """A checkpoint's arrays do not fit the model it is loaded into."""


# ------------------------------------------------------------------------------------------
# Pytrees <-> nested dicts keyed by path names.


def _key_name(k) -> str:
  if isinstance(k, jax.tree_util.DictKey):
    return str(k.key)
  if isinstance(k, jax.tree_util.GetAttrKey):
    return k.name
  if isinstance(k, jax.tree_util.SequenceKey):
    return str(k.idx)
  if isinstance(k, jax.tree_util.FlattenedIndexKey):
    return str(k.key)
  raise TypeError(f"unsupported pytree key {k!r}")


def _path_names(path) -> tuple[str, ...]:
  names = tuple(_key_name(k) for k in path)
  # nnx Variables flatten to a `.value` leaf: drop it so paths read like parameter names.
  return names[:-1] if len(names) > 1 and names[-1] == "value" else names


def flatten(tree: Any) -> dict[str, Any]:
  """{'a/b/c': leaf} for every leaf of `tree` (any pytree: struct dataclasses, nnx.State)."""
  leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
  flat = {"/".join(_path_names(p)): x for p, x in leaves}
  if len(flat) != len(leaves):
    raise ValueError("two leaves of the state map to the same checkpoint path")
  return flat


def _nest(flat: dict[str, Any]) -> dict:
  out: dict = {}
  for name, x in flat.items():
    d = out
    parts = name.split("/")
    for p in parts[:-1]:
      d = d.setdefault(p, {})
    d[parts[-1]] = x
  return out


def _unnest(nested: Any, prefix: str = "") -> dict[str, Any]:
  if isinstance(nested, dict):
    out = {}
    for k, v in nested.items():
      out.update(_unnest(v, f"{prefix}/{k}" if prefix else str(k)))
    return out
  if isinstance(nested, (list, tuple)):  # orbax may hand back {"0":..,"1":..} as a list
    return _unnest({str(i): v for i, v in enumerate(nested)}, prefix)
  return {prefix: nested}


def check_compatible(saved: dict[str, tuple[tuple[int, ...], str]],
                     target: dict[str, tuple[tuple[int, ...], str]], where: str) -> None:
  """Raises CheckpointMismatchError unless `saved` and `target` hold the same paths/shapes.

  Args:
    saved, target: {path: (shape, dtype name)}.
    where: the checkpoint folder, for the message.
  """
  # Parameters first: optimiser moments repeat the same mismatches under opt_state/.
  order = lambda p: (not p.startswith("params/"), p)
  missing = sorted(set(target) - set(saved), key=order)
  extra = sorted(set(saved) - set(target), key=order)
  wrong = sorted((p for p in set(saved) & set(target)
                  if tuple(saved[p][0]) != tuple(target[p][0])), key=order)
  if not (missing or extra or wrong):
    return
  lines = [f"checkpoint {where} does not match the model:"]
  for p in wrong[:20]:
    lines.append(f"  {p}: checkpoint shape {tuple(saved[p][0])}, model shape "
                 f"{tuple(target[p][0])}")
  for p in missing[:10]:
    lines.append(f"  {p}: in the model, not in the checkpoint")
  for p in extra[:10]:
    lines.append(f"  {p}: in the checkpoint, not in the model")
  n = len(wrong) + len(missing) + len(extra)
  if n > len(wrong[:20]) + len(missing[:10]) + len(extra[:10]):
    lines.append(f"  ... {n} differences in all")
  lines.append("Fix: build the model with the config the checkpoint was written with (its "
               f"sidecar: {os.path.join(where, 'sidecar')}; `jaxplore.train.checkpoint."
               "read_sidecar`), or point --workdir at a fresh folder to train from scratch.")
  raise CheckpointMismatchError("\n".join(lines))


def _signature(flat: dict[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
  return {p: (tuple(np.shape(x)), str(getattr(x, "dtype", type(x).__name__)))
          for p, x in flat.items()}


# ------------------------------------------------------------------------------------------
# The manager.


# Shipped weights live in git, where each file must stay under 16 MB: OCDBT otherwise packs a
# whole checkpoint into one data file. Arrays are split across files at this target size.
DATA_FILE_BYTES = 8 * 2**20
# What a file that ships in the repo may weigh (weights/, scripts/ship_*.py).
SHIPPED_FILE_LIMIT_BYTES = 16 * 2**20


def files_over_limit(folder: str, limit: int = SHIPPED_FILE_LIMIT_BYTES) -> list[str]:
  """'path (X MB)' for each file under `folder` larger than `limit` bytes."""
  out = []
  for root, _, files in os.walk(folder):
    for name in sorted(files):
      path = os.path.join(root, name)
      if os.path.getsize(path) > limit:
        out.append(f"{path} ({os.path.getsize(path) / 2**20:.1f} MB)")
  return out


class Checkpointer:
  """Saves and restores one run's train state: `workdir/checkpoints/<step>`.

  Not jittable (host I/O). Saves are synchronous: the trainer saves rarely, and a save that
  is known to be on disk is what makes "keep the last good checkpoint" true.
  """

  def __init__(self, workdir: str, max_to_keep: int | None = 3):
    self.directory = os.path.abspath(os.path.join(workdir, "checkpoints"))
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                           enable_async_checkpointing=False)
    # Handlers named up front, so a fresh process can read metadata before any save.
    self._manager = ocp.CheckpointManager(
        self.directory, options=options,
        item_handlers={"state": ocp.PyTreeCheckpointHandler(),
                       "sidecar": ocp.JsonCheckpointHandler()})

  def latest_step(self) -> int | None:
    """The newest complete saved step, or None for a fresh run."""
    return self._manager.latest_step()

  def all_steps(self) -> list[int]:
    return sorted(self._manager.all_steps())

  def step_dir(self, step: int) -> str:
    return os.path.join(self.directory, str(step))

  def save(self, step: int, state: Any, sidecar: dict) -> None:
    """Writes `state` (any pytree of arrays) and the JSON-able `sidecar` at `step`."""
    nested = _nest({p: np.asarray(x) for p, x in flatten(jax.device_get(state)).items()})
    self._manager.save(int(step), args=ocp.args.Composite(
        state=ocp.args.PyTreeSave(nested, ocdbt_target_data_file_size=DATA_FILE_BYTES), sidecar=ocp.args.JsonSave(sidecar)), force=True)
    self._manager.wait_until_finished()

  def read_sidecar(self, step: int | None = None) -> dict:
    step = self._resolve(step)
    return self._manager.restore(step, args=ocp.args.Composite(
        sidecar=ocp.args.JsonRestore()))["sidecar"]

  def restore(self, like: Any, step: int | None = None) -> Any:
    """The state saved at `step` (default: latest) in the structure of `like`.

    Args:
      like: a pytree with the target structure and shapes (arrays or ShapeDtypeStructs).

    Raises:
      CheckpointMismatchError: paths or shapes differ (message lists them and the fix).
      FileNotFoundError: no checkpoint.
    """
    step = self._resolve(step)
    where = self.step_dir(step)
    meta = self._manager.item_metadata(step)["state"]
    saved = {p: (tuple(m.shape), str(m.dtype)) for p, m in _unnest(dict(meta)).items()}
    target_flat = flatten(like)
    check_compatible(saved, _signature(target_flat), where)
    abstract = _nest({p: jax.ShapeDtypeStruct(np.shape(x), x.dtype)
                      for p, x in target_flat.items()})
    restored = self._manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.PyTreeRestore(
            abstract, restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
    ))["state"]
    flat = _unnest(restored)
    treedef = jax.tree_util.tree_structure(like)
    # flatten() walks leaves in treedef order, so its keys line up with the treedef.
    return jax.tree_util.tree_unflatten(treedef, [flat[p] for p in target_flat])

  def restore_raw(self, step: int | None = None) -> dict[str, np.ndarray]:
    """{path: array} as saved, with no target (for tools that only need some arrays)."""
    step = self._resolve(step)
    restored = self._manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.PyTreeRestore()))["state"]
    return _unnest(restored)

  def _resolve(self, step: int | None) -> int:
    if step is None:
      step = self.latest_step()
    if step is None or step not in self._manager.all_steps():
      raise FileNotFoundError(f"no checkpoint{'' if step is None else f' at step {step}'} "
                              f"in {self.directory}")
    return int(step)

  def close(self) -> None:
    self._manager.close()


# ------------------------------------------------------------------------------------------
# Dataclass configs <-> JSON.


def config_to_json(cfg: Any) -> dict:
  """A frozen dataclass config (nested dataclasses, tuples) as a JSON-able dict."""
  return dataclasses.asdict(cfg)


def config_from_json(cls: type, d: dict) -> Any:
  """Inverse of `config_to_json` for dataclasses whose nested fields have defaults."""
  kwargs = {}
  for f in dataclasses.fields(cls):
    if f.name not in d:
      continue
    v = d[f.name]
    default = f.default if f.default is not dataclasses.MISSING else None
    if dataclasses.is_dataclass(default) and isinstance(v, dict):
      v = config_from_json(type(default), v)
    elif isinstance(v, list):
      v = tuple(v)
    kwargs[f.name] = v
  return cls(**kwargs)


def load_mapping_models(workdir: str, step: int | None = None):
  """Rebuilds the mapper and pose estimator from a checkpoint alone (no training code).

    map_fn, pose_fn, params, sidecar = load_mapping_models("runs/mapper")
    probs = map_fn(params["mapper"], rgb, depth)

  Returns:
    (map_fn, pose_fn, params {'mapper', 'pose'}, sidecar dict); map_fn / pose_fn as in
    `jaxplore.mapping.train.make_apply`.
  """
  from flax import nnx
  from jaxplore.mapping import mapper as mapper_lib
  from jaxplore.mapping import pose as pose_lib

  ckpt = Checkpointer(workdir, max_to_keep=None)
  try:
    step = ckpt._resolve(step)
    side = ckpt.read_sidecar(step)
    mcfg = config_from_json(mapper_lib.MapperConfig, side["mapper"])
    # Checkpoints from before the scan-matching volume (no "scan_match" key, e.g.
    # weights/mapper-cpu-small) hold the CNN-only estimator: rebuild that one.
    pcfg = config_from_json(pose_lib.PoseConfig, {"scan_match": None, **side["pose"]})
    m_def, m_params = mapper_lib.init_mapper(jax.random.key(0), mcfg)
    p_def, p_params = pose_lib.init_pose_estimator(jax.random.key(0), pcfg)
    like = {"params": {"mapper": m_params, "pose": p_params}}
    raw = ckpt.restore_raw(step)
    where = ckpt.step_dir(step)
    target = flatten(like)
    saved = {p: (tuple(np.shape(x)), str(x.dtype)) for p, x in raw.items()
             if p.startswith("params/")}
    check_compatible(saved, _signature(target), where)
    treedef = jax.tree_util.tree_structure(like)
    params = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(raw[p]) for p in target])
  finally:
    ckpt.close()

  def map_fn(p, rgb, depth):
    return jax.nn.sigmoid(nnx.merge(m_def, p)(rgb, depth))

  def pose_fn(p, prev_local, local, sensor_delta):
    return nnx.merge(p_def, p)(prev_local, local, sensor_delta)

  return map_fn, pose_fn, params["params"], side


def read_sidecar_of_kind(ckpt: "Checkpointer", step: int | None, kind: str,
                        what: str, command: str) -> tuple[int, dict]:
  """(resolved step, sidecar) of a checkpoint that must hold `kind` (e.g. a CLIP).

  Raises:
    FileNotFoundError: no checkpoint (at `step`).
    CheckpointMismatchError: the sidecar names another kind; the message says which workdir
      to pass (the one `command` writes).
  """
  step = ckpt._resolve(step)
  side = ckpt.read_sidecar(step)
  if side.get("kind") != kind:
    raise CheckpointMismatchError(
        f"{ckpt.step_dir(step)} is a {side.get('kind')!r} checkpoint, not a {what} "
        f"({kind!r}); pass the workdir of `{command}`")
  return step, side


def restore_like(ckpt: "Checkpointer", step: int, like: dict) -> dict:
  """The arrays of checkpoint `step` shaped like `like` (a dict of pytrees, e.g. params).

  Only the checkpoint's entries under `like`'s top-level keys are compared, so a training
  state's optimiser entries don't get in the way of loading its parameters for inference.

  Raises:
    CheckpointMismatchError: listing each parameter whose shape or dtype differs.
  """
  raw = ckpt.restore_raw(step)
  target = flatten(like)
  sig = lambda d: {p: (tuple(np.shape(x)), str(x.dtype)) for p, x in d.items()}
  saved = {p: v for p, v in sig(raw).items() if p.split("/")[0] in like}
  check_compatible(saved, sig(target), ckpt.step_dir(step))
  treedef = jax.tree_util.tree_structure(like)
  return jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(raw[p]) for p in target])
