"""Orbax checkpoints in `<workdir>/checkpoints/<step>`, JSON sidecars, shape and I/O checks.

Bottom-level: this module imports nothing from jaxplore, so the packages that own the models
(`mapping.load`, `caption.load`) read checkpoints with it without importing the training jobs.

Layout (one folder per saved step, written atomically by orbax):
    <workdir>/checkpoints/<step>/state/    the state as a nested dict of arrays
    <workdir>/checkpoints/<step>/sidecar/  JSON: the model configs and the run's config
The state is saved as a plain nested dict keyed by path ("params/mapper/dec/head/kernel"),
not as the live pytree, so that a checkpoint can be read back without the classes that wrote
it (`mapping.load.load_mapping_models` rebuilds the models from the sidecar alone) and so
that a model of the wrong shape is refused by name (`CheckpointMismatchError`) before orbax
touches an array. Typed PRNG keys are stored as their uint32 key data and rewrapped on
restore (the target's key type says how).

Resume is automatic: `Checkpointer.latest_step()` is the newest complete step (orbax ignores
the `<step>.orbax-checkpoint-tmp*` folders a killed save leaves), `restore(like)` returns it in
the structure of `like` (arrays or `jax.ShapeDtypeStruct`s, e.g. from `jax.eval_shape`).

I/O failures (a read-only or full disk, a damaged checkpoint) raise `StorageError`: one line
that names the path and the fix, with orbax's own thread tracebacks kept off the terminal.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import logging
import os
import re
import shutil
import sys
import tempfile
from typing import Any, Iterator

import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointMismatchError(ValueError):
  """A checkpoint's arrays (or model configs) do not fit the model it is loaded into."""


class StorageError(OSError):
  """A file-system failure (read-only folder, full disk, damaged checkpoint); the message is
  one line naming the path and the fix. `errno` is the OS error's (EIO when unknown)."""

  def __init__(self, message: str, code: int = errno.EIO):
    super().__init__(code, message)

  def __str__(self) -> str:
    return self.strerror


# ------------------------------------------------------------------------------------------
# I/O failures -> one line.


_ERRNO_IN_TEXT = re.compile(r"os_error_code='?(\d+)")


def _errno_of(err: BaseException) -> int | None:
  """The OS error number of `err` or of a tensorstore message that quotes one."""
  while err is not None:
    if isinstance(err, OSError) and err.errno:
      return err.errno
    m = _ERRNO_IN_TEXT.search(str(err))
    if m:
      return int(m.group(1))
    err = err.__cause__ or err.__context__
  return None


def _reason(err: BaseException) -> str:
  """A short one-line reason: the OS error's text where there is one."""
  code = _errno_of(err)
  if code is not None:
    return os.strerror(code)
  text = " ".join(str(err).split()) or type(err).__name__
  return text if len(text) <= 160 else text[:157] + "..."


def fix_for(code: int | None, path: str) -> str:
  """What to do about OS error `code` while writing under `path`."""
  if code in (errno.ENOSPC, errno.EDQUOT):
    return (f"free space on the disk of {path} (or point --workdir at another disk), then "
            "rerun with the same --workdir to resume from the last checkpoint")
  if code in (errno.EACCES, errno.EPERM, errno.EROFS):
    return f"make {path} writable, or point --workdir at a folder you can write"
  if code in (errno.ENOTDIR, errno.EEXIST):
    return f"a file stands where a folder is needed in {path}: move it or pick another --workdir"
  return f"check {path} (disk, permissions), or point --workdir at another folder"


def storage_error(err: BaseException, path: str, doing: str = "write") -> BaseException:
  """A one-line StorageError for `err`, raised while `doing` ("write" | "read") `path`, if
  it is a file-system failure (an OS error, or a message that quotes one); else `err`."""
  if isinstance(err, StorageError):
    return err
  code = _errno_of(err)
  if code is None:
    return err
  return StorageError(f"cannot {doing} {path}: {_reason(err)}. Fix: {fix_for(code, path)}",
                      code)


def check_writable(folder: str) -> str:
  """Creates `folder` if needed and proves a file can be written in it; returns its path.

  Raises:
    StorageError: the folder cannot be created or written (read-only, no space, a file in
      the way); one line naming it and the fix.
  """
  folder = os.path.abspath(folder)
  try:
    os.makedirs(folder, exist_ok=True)
    fd, probe = tempfile.mkstemp(prefix=".jaxplore-write-test-", dir=folder)
    try:
      os.write(fd, b"0")
    finally:
      os.close(fd)
      os.remove(probe)
  except OSError as err:
    raise storage_error(err, folder) from None
  return folder


class _Collect(logging.Filter):
  """Drops (and keeps) absl records: orbax logs each failed write thread's traceback."""

  def __init__(self):
    super().__init__()
    self.records: list[logging.LogRecord] = []

  def filter(self, record: logging.LogRecord) -> bool:
    if record.levelno >= logging.ERROR:
      self.records.append(record)
      return False
    return True


class _OrbaxThreadErrors(logging.Filter):
  """Drops the traceback each of orbax's threads logs for a write that failed."""

  def filter(self, record: logging.LogRecord) -> bool:
    return not (record.levelno >= logging.ERROR
                and "_SignalingThread.run() raised an exception" in str(record.msg))


_MUTED = []


def _mute_failed_write_echoes() -> None:
  """Mutes the echoes of a failed write, for the rest of the process (nothing else).

  When a save fails, orbax's threads and tensorstore's pending writes go on failing in the
  background: each thread logs its traceback, and each pending write finds orbax's asyncio
  loop closed, an unraisable "RuntimeError: Event loop is closed" that Python prints with
  its traceback (1,460 lines on a full disk). The caller gets the one error that matters
  (StorageError). Installed when the first Checkpointer is made: the echoes begin before
  the save returns its error.
  """
  if _MUTED:
    return
  _MUTED.append(True)
  logging.getLogger("absl").addFilter(_OrbaxThreadErrors())
  previous = sys.unraisablehook

  def hook(unraisable):
    if (unraisable.exc_type is RuntimeError
        and str(unraisable.exc_value) == "Event loop is closed"):
      return
    previous(unraisable)

  sys.unraisablehook = hook


@contextlib.contextmanager
def _quiet_orbax() -> Iterator[_Collect]:
  """Orbax reports a failed write from each of its threads (a traceback apiece) and then
  raises in the caller; the caller's exception is the one we report, in one line."""
  f = _Collect()
  logger = logging.getLogger("absl")
  logger.addFilter(f)
  try:
    yield f
  finally:
    logger.removeFilter(f)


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


def nest(flat: dict[str, Any]) -> dict:
  """{'a/b': x} -> {'a': {'b': x}} (the inverse of `flatten` for nested dicts)."""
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


def _is_key(x) -> bool:
  dtype = getattr(x, "dtype", None)
  return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _stored(x):
  """What is written for leaf `x`: typed PRNG keys as their uint32 key data."""
  return jax.random.key_data(x) if _is_key(x) else x


def _target_sharding(x) -> jax.sharding.NamedSharding | None:
  """The sharding a restore puts leaf `x` on: a ShapeDtypeStruct's NamedSharding (the
  'data' mesh of `jaxplore.parallel`); None for anything else (restored on the host, then
  the default device, as before meshes)."""
  s = getattr(x, "sharding", None) if isinstance(x, jax.ShapeDtypeStruct) else None
  return s if isinstance(s, jax.sharding.NamedSharding) else None


def _stored_spec(x) -> jax.ShapeDtypeStruct:
  """Shape, dtype (and target sharding) on disk of a target leaf (an array or a
  ShapeDtypeStruct)."""
  if _is_key(x):
    spec = jax.eval_shape(jax.random.key_data, jax.ShapeDtypeStruct(np.shape(x), x.dtype))
    return jax.ShapeDtypeStruct(spec.shape, spec.dtype, sharding=_target_sharding(x))
  return jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=_target_sharding(x))


def _host_value(x):
  """What `Checkpointer.save` hands orbax for leaf `x`: a numpy array, except for an array
  of which this process holds only some shards (several processes, a batch-sharded leaf):
  that one stays a jax.Array, and orbax has each process write the shards it owns."""
  x = _stored(x)
  if isinstance(x, jax.Array) and not (x.is_fully_addressable or x.is_fully_replicated):
    return x
  return np.asarray(jax.device_get(x))


def _as_target(x, like):
  """A restored array as the target leaf's type (rewraps PRNG key data)."""
  if _is_key(like):
    # A key type's implementation is not exposed publicly on the dtype of a
    # ShapeDtypeStruct; KeyTy._impl is what jax.random.key_impl reads for arrays.
    return jax.random.wrap_key_data(jax.numpy.asarray(x), impl=like.dtype._impl)
  return jax.numpy.asarray(x)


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
               f"sidecar: {os.path.join(where, 'sidecar')}; `jaxplore.checkpoint."
               "Checkpointer.read_sidecar`), or point --workdir at a fresh folder to train "
               "from scratch.")
  raise CheckpointMismatchError("\n".join(lines))


def signature(flat: dict[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
  """{path: (shape, dtype name)} of a flat dict of arrays / ShapeDtypeStructs, as stored
  (empty arrays are not stored: `Checkpointer.save`)."""
  out = {}
  for p, x in flat.items():
    s = _stored_spec(x)
    if int(np.prod(s.shape)):
      out[p] = (tuple(s.shape), str(s.dtype))
  return out


def _empty(like):
  """The value of an empty target leaf, which a checkpoint does not store."""
  spec = _stored_spec(like)
  zeros = np.zeros(spec.shape, spec.dtype)
  if spec.sharding is not None:
    zeros = jax.device_put(zeros, spec.sharding)
  return _as_target(zeros, like)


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
  """Saves and restores one run's state: `<workdir>/checkpoints/<step>`.

  Not jittable (host I/O). Saves are synchronous: the trainer saves rarely, and a save that
  is known to be on disk is what makes "keep the last good checkpoint" true.

  Devices and processes: a restore target of ShapeDtypeStructs with NamedShardings (a
  'data' mesh) is read straight into those shardings, whatever device count wrote the
  checkpoint: it holds whole arrays, never per-device pieces. With several processes
  (`jax.distributed`) every process calls save and restore on the same folder (a shared
  file system): orbax writes replicated (numpy) leaves and the sidecar from process 0 once,
  and a batch-sharded leaf shard by shard from the processes that own them.

  Raises (every method): StorageError for file-system failures and damaged checkpoints.
  """

  def __init__(self, workdir: str, max_to_keep: int | None = 3, create: bool = True):
    """`create=False` for readers: a mistyped path is "no checkpoint", not a new folder."""
    self.directory = os.path.abspath(os.path.join(workdir, "checkpoints"))
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create,
                                           enable_async_checkpointing=False)
    _mute_failed_write_echoes()
    try:
      with _quiet_orbax():
        # Handlers named up front, so a fresh process can read metadata before any save.
        self._manager = ocp.CheckpointManager(
            self.directory, options=options,
            item_handlers={"state": ocp.PyTreeCheckpointHandler(),
                           "sidecar": ocp.JsonCheckpointHandler()})
    except Exception as err:  # noqa: BLE001 - orbax wraps OS errors in several types
      raise storage_error(err, self.directory, "open") from None

  def latest_step(self) -> int | None:
    """The newest complete saved step, or None for a fresh run."""
    return self._manager.latest_step()

  def all_steps(self) -> list[int]:
    return sorted(self._manager.all_steps())

  def step_dir(self, step: int) -> str:
    return os.path.join(self.directory, str(step))

  def save(self, step: int, state: Any, sidecar: dict) -> None:
    """Writes `state` (any pytree of arrays) and the JSON-able `sidecar` at `step`.

    A failed save leaves no half-written folder behind (orbax's temporary one is removed) and
    the checkpoints already on disk untouched.
    """
    flat = flatten(jax.tree.map(_host_value, state))
    # Orbax refuses empty arrays (MJX data has some); their shape is all there is to them,
    # and a restore takes it from the target.
    nested = nest({p: x for p, x in flat.items() if np.size(x)})
    try:
      with _quiet_orbax():
        self._manager.save(int(step), args=ocp.args.Composite(
            state=ocp.args.PyTreeSave(nested, ocdbt_target_data_file_size=DATA_FILE_BYTES),
            sidecar=ocp.args.JsonSave(sidecar)), force=True)
        self._manager.wait_until_finished()
    except Exception as err:  # noqa: BLE001 - orbax wraps OS errors in several types
      with _quiet_orbax():
        try:   # let orbax's other threads give up before their folder is removed
          self._manager.wait_until_finished()
        except Exception:  # noqa: BLE001 - the same failure, already in hand
          pass
      self._remove_partial(step)
      raise storage_error(err, self.step_dir(step)) from None

  def _remove_partial(self, step: int) -> None:
    # Frees the space a failed write took; a complete step folder is never touched here.
    prefix = f"{int(step)}.orbax-checkpoint-tmp"
    if jax.process_index() == 0 and os.path.isdir(self.directory):   # one process deletes
      for name in os.listdir(self.directory):
        if name.startswith(prefix):
          shutil.rmtree(os.path.join(self.directory, name), ignore_errors=True)

  def _read(self, step: int, what: str, fn):
    try:
      with _quiet_orbax():
        return fn()
    except CheckpointMismatchError:
      raise
    except Exception as err:  # noqa: BLE001 - orbax/tensorstore raise many types
      older = [s for s in self.all_steps() if s < step]
      fix = (f"delete {self.step_dir(step)} to resume from step {older[-1]}, or point "
             "--workdir at a fresh folder" if older else
             f"delete {self.step_dir(step)} (or point --workdir at a fresh folder) to start "
             "over")
      raise StorageError(f"cannot read the {what} of checkpoint {self.step_dir(step)}: "
                         f"{_reason(err)}; it is damaged or incomplete. Fix: {fix}") from None

  def read_sidecar(self, step: int | None = None) -> dict:
    step = self.resolve(step)
    return self._read(step, "sidecar", lambda: self._manager.restore(
        step, args=ocp.args.Composite(sidecar=ocp.args.JsonRestore()))["sidecar"])

  def _metadata(self, step: int):
    meta = self._manager.item_metadata(step)["state"]
    if meta is None:
      raise ValueError("no array metadata")
    return meta

  def restore(self, like: Any, step: int | None = None) -> Any:
    """The state saved at `step` (default: latest) in the structure of `like`.

    Args:
      like: a pytree with the target structure and shapes (arrays or ShapeDtypeStructs,
        e.g. `jax.eval_shape(init, key)`: nothing is allocated for it).

    Raises:
      CheckpointMismatchError: paths or shapes differ (message lists them and the fix).
      FileNotFoundError: no checkpoint.
      StorageError: the checkpoint cannot be read.
    """
    step = self.resolve(step)
    where = self.step_dir(step)
    meta = self._read(step, "metadata", lambda: self._metadata(step))
    saved = {p: (tuple(m.shape), str(m.dtype)) for p, m in _unnest(dict(meta)).items()}
    target_flat = flatten(like)
    check_compatible(saved, signature(target_flat), where)
    stored = signature(target_flat)
    abstract = nest({p: _stored_spec(x) for p, x in target_flat.items() if p in stored})
    restored = self._read(step, "arrays", lambda: self._manager.restore(
        step, args=ocp.args.Composite(state=ocp.args.PyTreeRestore(
            abstract, restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
        ))["state"])
    flat = _unnest(restored)
    treedef = jax.tree_util.tree_structure(like)
    # flatten() walks leaves in treedef order, so its keys line up with the treedef.
    return jax.tree_util.tree_unflatten(
        treedef, [_as_target(flat[p], x) if p in stored else _empty(x)
                  for p, x in target_flat.items()])

  def restore_raw(self, step: int | None = None) -> dict[str, np.ndarray]:
    """{path: array} as saved, with no target (for tools that only need some arrays)."""
    step = self.resolve(step)
    restored = self._read(step, "arrays", lambda: self._manager.restore(
        step, args=ocp.args.Composite(state=ocp.args.PyTreeRestore()))["state"])
    return _unnest(restored)

  def resolve(self, step: int | None) -> int:
    """`step`, or the latest one for None.

    Raises:
      FileNotFoundError: no checkpoint (at `step`).
    """
    if step is None:
      step = self.latest_step()
    if step is None or step not in self._manager.all_steps():
      raise FileNotFoundError(f"no checkpoint{'' if step is None else f' at step {step}'} "
                              f"in {self.directory}")
    return int(step)

  def close(self) -> None:
    try:
      with _quiet_orbax():
        self._manager.close()
    except Exception:  # noqa: BLE001 - closing after a failed write must not hide its error
      pass


# ------------------------------------------------------------------------------------------
# Dataclass configs <-> JSON, and their differences.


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


def json_diff(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
  """[(dotted path, old value, new value)] of the leaves where two JSON trees differ.

  A key on one side only is a difference with `None` on the other (lists compare whole).
  """
  if isinstance(old, dict) and isinstance(new, dict):
    out = []
    for k in sorted(set(old) | set(new)):
      path = f"{prefix}.{k}" if prefix else str(k)
      out += json_diff(old.get(k), new.get(k), path)
    return out
  norm = lambda v: list(v) if isinstance(v, tuple) else v
  return [] if norm(old) == norm(new) else [(prefix, old, new)]


def read_sidecar_of_kind(ckpt: Checkpointer, step: int | None, kind: str,
                         what: str, command: str) -> tuple[int, dict]:
  """(resolved step, sidecar) of a checkpoint that must hold `kind` (e.g. a CLIP).

  Raises:
    FileNotFoundError: no checkpoint (at `step`).
    CheckpointMismatchError: the sidecar names another kind; the message says which workdir
      to pass (the one `command` writes).
  """
  step = ckpt.resolve(step)
  side = ckpt.read_sidecar(step)
  if side.get("kind") != kind:
    raise CheckpointMismatchError(
        f"{ckpt.step_dir(step)} is a {side.get('kind')!r} checkpoint, not a {what} "
        f"({kind!r}); pass the workdir of `{command}`")
  return step, side


def restore_like(ckpt: Checkpointer, step: int, like: dict) -> dict:
  """The arrays of checkpoint `step` shaped like `like` (a dict of pytrees, e.g. params).

  `like` may hold ShapeDtypeStructs (`nnx.eval_shape` of the model): nothing is initialised.
  Only the checkpoint's entries under `like`'s top-level keys are compared, so a training
  state's optimiser entries don't get in the way of loading its parameters for inference.

  Raises:
    CheckpointMismatchError: listing each parameter whose shape or dtype differs.
  """
  raw = ckpt.restore_raw(step)
  target = flatten(like)
  saved = {p: v for p, v in signature(raw).items() if p.split("/")[0] in like}
  check_compatible(saved, signature(target), ckpt.step_dir(step))
  treedef = jax.tree_util.tree_structure(like)
  return jax.tree_util.tree_unflatten(treedef, [_as_target(raw[p], x) if p in raw else
                                                _empty(x) for p, x in target.items()])
