"""One program on 1..N devices: the 'data' mesh, batch shardings, multi-host start-up.

    from jaxplore import parallel
    parallel.initialize()                  # jax.distributed, when a coordinator is set
    mesh = parallel.make_mesh()            # Mesh(jax.devices(), ('data',))
    parallel.check_batch(cfg.num_envs, mesh, "num_envs")
    scenes = parallel.shard_batch(scenes, mesh)        # leading axis over 'data'
    params = parallel.replicate(params, mesh)
    step = jax.jit(fn, in_shardings=..., out_shardings=parallel.replicated(mesh))

The design's decision 3: the env, the mapper and the policies are written for one instance,
`jax.vmap` batches them in one place, and that batch axis is what this module shards, with
`NamedSharding` on a one-axis `Mesh(('data',))`. Parameters and optimiser states are
replicated; a loss that averages over a sharded batch has its gradient all-reduced by XLA's
SPMD partitioner (no hand-written collectives, no pmap). Inside a jitted function,
`constrain` (`jax.lax.with_sharding_constraint`) pins the batch axis where propagation
alone would not keep it (a scan carry, a gathered minibatch). On one device every sharding
here is trivial and the programs are the ones the code ran before.

Multi-host (several processes, one per host, each with its local devices):
  * `initialize()` calls `jax.distributed.initialize()` when JAX_COORDINATOR_ADDRESS is set
    (with JAX_NUM_PROCESSES and JAX_PROCESS_ID, or what jax detects from the cluster), or
    when a SLURM / Open MPI job has more than one task; before any computation, once.
  * The mesh spans every process's devices (`jax.devices()` is global), so a jitted step
    is one global program; each process feeds and reads only its addressable shards.
  * The rule for data, which makes the numbers independent of the process count:
    - device-side randomness is keyed by the GLOBAL index (env i of the global batch draws
      `split(key(seed, step), B)[i]`), never by the process;
    - host-side generation is split by index ranges: process p builds items
      `process_range(n)` (a contiguous, balanced block: the apartments of its own envs, its
      own episodes) and `host_local_batch` assembles the global array from the blocks, or
      `gather_hosts` concatenates them on every host where all of them are needed (the
      navigator's scene pool);
    - files that every process would write (generated datasets, a tokenizer) are written
      by the primary process first (`primary_first`), the others then read them.
  * Checkpoints (`jaxplore.checkpoint.Checkpointer`, orbax): every process calls save and
    restore; replicated arrays are written once by the primary process, sharded ones shard
    by shard by their owners; restore reads each array straight into the target sharding,
    so a checkpoint of any device count resumes on any other.
"""
from __future__ import annotations

import os
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"

# The variables that ask for a multi-process run (jax reads the same names).
COORDINATOR_VARIABLES = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")

_INITIALIZED: list[bool] = []


# ------------------------------------------------------------------------------------------
# Start-up.


def _cluster_processes(env: Mapping[str, str]) -> int:
  """Tasks of a SLURM or Open MPI job that jax.distributed can detect (1 if none)."""
  for var in ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE"):
    try:
      n = int(env.get(var, "1"))
    except ValueError:
      n = 1
    if n > 1:
      if var == "SLURM_NTASKS" and "SLURM_JOB_ID" not in env:
        continue
      return n
  return 1


def distributed_requested(env: Mapping[str, str] | None = None) -> bool:
  """Whether the environment asks for a multi-process run (module docstring)."""
  env = os.environ if env is None else env
  return bool(env.get("JAX_COORDINATOR_ADDRESS")) or _cluster_processes(env) > 1


def initialize(env: Mapping[str, str] | None = None) -> bool:
  """Starts JAX's distributed runtime when the environment asks for it; idempotent.

  Call it before any JAX computation (the CLI does, for `train`, `evaluate` and `bench`).
  With JAX_COORDINATOR_ADDRESS=host:port set, JAX_NUM_PROCESSES and JAX_PROCESS_ID give the
  process count and this process's id (unset: jax detects them from SLURM / Open MPI);
  without it, a SLURM or Open MPI job of more than one task is detected by jax itself.

  Returns:
    True when this process is part of a multi-process run (now or from an earlier call).

  Raises:
    ValueError: JAX_NUM_PROCESSES / JAX_PROCESS_ID are not integers.
    RuntimeError: JAX computations ran before this call (jax refuses to start then).
  """
  env = os.environ if env is None else env
  if _INITIALIZED:
    return jax.process_count() > 1
  if not distributed_requested(env):
    return False
  kwargs: dict[str, Any] = {}
  if env.get("JAX_COORDINATOR_ADDRESS"):
    kwargs["coordinator_address"] = env["JAX_COORDINATOR_ADDRESS"]
  for var, name in (("JAX_NUM_PROCESSES", "num_processes"), ("JAX_PROCESS_ID", "process_id")):
    if env.get(var):
      try:
        kwargs[name] = int(env[var])
      except ValueError:
        raise ValueError(f"{var}={env[var]!r} must be an integer") from None
  try:
    jax.distributed.initialize(**kwargs)
  except RuntimeError as err:
    if "only be called once" in str(err):
      _INITIALIZED.append(True)   # someone else started it: use it
      return jax.process_count() > 1
    raise RuntimeError(
        f"jax.distributed.initialize() failed: {err}. It must run before any JAX "
        f"computation; {', '.join(COORDINATOR_VARIABLES)} were "
        f"{[env.get(v) for v in COORDINATOR_VARIABLES]}") from err
  _INITIALIZED.append(True)
  return jax.process_count() > 1


def is_primary() -> bool:
  """Whether this is process 0 (the one that writes logs and shared files)."""
  return jax.process_index() == 0


def sync(name: str) -> None:
  """A barrier of every process (no-op with one)."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils
    multihost_utils.sync_global_devices(name)


def primary_first(fn: Callable[[], Any], name: str) -> Any:
  """fn() on the primary process, a barrier, then fn() on the others; returns fn()'s value.

  For steps that create shared files when missing (a generated dataset, a trained
  tokenizer): the primary creates them, the others find them and only read.
  """
  if jax.process_count() == 1:
    return fn()
  out = fn() if is_primary() else None
  sync(f"jaxplore-primary-first-{name}")
  return out if is_primary() else fn()


# ------------------------------------------------------------------------------------------
# The mesh and its shardings.


def make_mesh(devices: int | Sequence[jax.Device] | None = None) -> Mesh:
  """Mesh(('data',)) over `devices`: all of `jax.devices()` (None), their first n (int), or
  the given list (e.g. a subset for a scaling benchmark).

  Raises:
    ValueError: more devices asked for than there are, or none.
  """
  all_devices = jax.devices()
  if devices is None:
    chosen = list(all_devices)
  elif isinstance(devices, (int, np.integer)):
    if not 1 <= int(devices) <= len(all_devices):
      raise ValueError(f"devices={int(devices)}: this host has {len(all_devices)} "
                       f"{all_devices[0].platform} device(s); ask for 1..{len(all_devices)}")
    chosen = list(all_devices[:int(devices)])
  else:
    chosen = list(devices)
    if not chosen:
      raise ValueError("devices is empty: give at least one device")
  return Mesh(np.array(chosen), (AXIS,))


def size(mesh: Mesh) -> int:
  """Number of devices along 'data'."""
  return int(mesh.shape[AXIS])


def batch_spec(axis: int = 0) -> PartitionSpec:
  """PartitionSpec sharding dimension `axis` over 'data' (the others replicated)."""
  return PartitionSpec(*([None] * axis), AXIS)


def batch_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
  """Dimension `axis` over 'data' (axis 0: the env batch; axis 1: a [T, B, ...] rollout)."""
  return NamedSharding(mesh, batch_spec(axis))


def replicated(mesh: Mesh) -> NamedSharding:
  """Every device holds the whole array (parameters, optimiser state, scalars)."""
  return NamedSharding(mesh, PartitionSpec())


def check_batch(n: int, mesh: Mesh, setting: str) -> None:
  """Refuses a batch that the devices cannot share equally.

  Args:
    n: the global batch size; mesh: the 'data' mesh; setting: the name of the config key or
      flag that sets it (for the message), e.g. "num_envs" or "--batch".

  Raises:
    ValueError: n is not a positive multiple of the mesh's device count.
  """
  d = size(mesh)
  if n < 1 or n % d:
    fix = d * max(1, -(-n // d))
    raise ValueError(
        f"{setting}={n} must be a multiple of the {d} devices the batch is sharded over "
        f"(the '{AXIS}' mesh over jax.devices(): {d} x {mesh.devices.flat[0].platform}); "
        f"set {setting}={fix}, or run on fewer devices (e.g. CUDA_VISIBLE_DEVICES)")


def mesh_for(n: int, devices: Sequence[jax.Device] | None = None) -> Mesh:
  """The mesh over the largest number of `devices` (default all) that divides n.

  For evaluation, where the batch (episodes) is what the user asked for and any device
  count that shares it equally will do; training refuses instead (`check_batch`).
  """
  devices = list(jax.devices() if devices is None else devices)
  d = max(k for k in range(1, len(devices) + 1) if n % k == 0)
  return make_mesh(devices[:d])


def _leaf_sharding(x, mesh: Mesh, axis: int) -> NamedSharding:
  return replicated(mesh) if np.ndim(x) <= axis else batch_sharding(mesh, axis)


def batch_shardings(tree: Any, mesh: Mesh, axis: int = 0) -> Any:
  """A sharding per leaf of `tree`: dimension `axis` over 'data' (leaves with fewer
  dimensions replicated). For jit's in_shardings / out_shardings."""
  return jax.tree.map(lambda x: _leaf_sharding(x, mesh, axis), tree)


def with_shardings(abstract: Any, shardings: Any) -> Any:
  """ShapeDtypeStructs of `abstract` carrying `shardings` (a matching tree or one sharding):
  the target a checkpoint is restored into."""
  if isinstance(shardings, jax.sharding.Sharding):
    shardings = jax.tree.map(lambda _: shardings, abstract)
  return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=s),
                      abstract, shardings)


# ------------------------------------------------------------------------------------------
# Placing data.


def _is_key(x) -> bool:
  dtype = getattr(x, "dtype", None)
  return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _put(x, sharding: NamedSharding):
  """device_put that also works across processes: a process-local committed array goes as
  its host value (jax shards a host value that is the same on every process)."""
  if getattr(x, "sharding", None) == sharding:
    return x
  if _is_key(x):
    impl = jax.random.key_impl(x)
    return jax.random.wrap_key_data(_put(jax.random.key_data(x), sharding), impl=impl)
  if (not sharding.is_fully_addressable and isinstance(x, jax.Array)
      and x.is_fully_addressable):
    x = np.asarray(x)
  return jax.device_put(x, sharding)


def place(tree: Any, shardings: Any) -> Any:
  """`tree` on `shardings` (a matching tree, or one sharding for every leaf); leaves already
  there are returned as they are."""
  if isinstance(shardings, jax.sharding.Sharding):
    return jax.tree.map(lambda x: _put(x, shardings), tree)
  return jax.tree.map(_put, tree, shardings)


def replicate(tree: Any, mesh: Mesh) -> Any:
  """Every leaf of `tree` replicated over the mesh (parameters, optimiser state, tables)."""
  return place(tree, replicated(mesh))


def shard_batch(tree: Any, mesh: Mesh, axis: int = 0, setting: str = "batch") -> Any:
  """Every leaf's dimension `axis` (the same size B in all) sharded over 'data'.

  The leaves hold the GLOBAL batch (every process passes the same values); see
  `host_local_batch` for data each process generated for its own part.

  Raises:
    ValueError: B is not a multiple of the device count (naming `setting`), or the leaves
      disagree on B.
  """
  sizes = {int(np.shape(x)[axis]) for x in jax.tree.leaves(tree) if np.ndim(x) > axis}
  if len(sizes) > 1:
    raise ValueError(f"{setting}: the leaves' dimension {axis} differ ({sorted(sizes)}); "
                     "shard_batch needs one batch size")
  for n in sizes:
    check_batch(n, mesh, setting)
  return place(tree, batch_shardings(tree, mesh, axis))


def constrain(tree: Any, mesh: Mesh | None, axis: int = 0) -> Any:
  """Inside jit: pins dimension `axis` of every leaf to 'data'
  (`jax.lax.with_sharding_constraint`), where that dimension exists and the devices share
  it equally (other leaves are left to XLA's propagation); None or a one-device mesh:
  `tree` as it is."""
  if mesh is None or size(mesh) == 1:
    return tree
  d = size(mesh)

  def pin(x):
    if np.ndim(x) <= axis or np.shape(x)[axis] % d:
      return x
    return jax.lax.with_sharding_constraint(x, batch_sharding(mesh, axis))

  return jax.tree.map(pin, tree)


# ------------------------------------------------------------------------------------------
# Host data across processes.


def process_range(n: int, process: int | None = None, count: int | None = None) -> range:
  """The contiguous block of items 0..n-1 that process `process` (default: this one) of
  `count` builds: balanced, the first n % count blocks one longer. All of 0..n-1 with one
  process."""
  p = jax.process_index() if process is None else process
  k = jax.process_count() if count is None else count
  base, extra = divmod(n, k)
  start = p * base + min(p, extra)
  return range(start, start + base + (p < extra))


def host_local_batch(local: Any, mesh: Mesh, global_batch: int, setting: str = "batch",
                     axis: int = 0) -> Any:
  """The global batch from each process's block (`process_range(global_batch)` of it).

  One process: `shard_batch(local)`. Several: `jax.make_array_from_process_local_data`,
  which needs the devices of each process to hold exactly its block, i.e. equal blocks
  (global_batch a multiple of the device count, the mesh in jax.devices() order).
  """
  check_batch(global_batch, mesh, setting)
  if jax.process_count() == 1:
    return shard_batch(local, mesh, axis, setting)

  def put(x):
    s = _leaf_sharding(x, mesh, axis)
    shape = list(np.shape(x))
    if len(shape) > axis:
      shape[axis] = global_batch
    if _is_key(x):
      raise TypeError("host_local_batch: pass key data, not typed keys")
    return jax.make_array_from_process_local_data(s, np.asarray(x), tuple(shape))

  return jax.tree.map(put, local)


def gather_hosts(local: Any, n: int) -> Any:
  """Items 0..n-1 on every host (numpy), from each process's `process_range(n)` block of
  them (leading axis). One process: `local` as it is."""
  k = jax.process_count()
  if k == 1:
    return local
  from jax.experimental import multihost_utils
  block = -(-n // k)

  def pad(x):   # equal blocks for the all-gather; the padding is dropped below
    x = np.asarray(x)
    if x.shape[0] < block:
      x = np.concatenate([x, np.repeat(x[-1:], block - x.shape[0], axis=0)])
    return x

  out = multihost_utils.process_allgather(jax.tree.map(pad, local), tiled=False)
  ranges = [process_range(n, p, k) for p in range(k)]
  return jax.tree.map(lambda x: np.concatenate([x[p, :len(r)] for p, r in enumerate(ranges)]),
                      out)


def to_host(tree: Any) -> Any:
  """Numpy values of `tree` on this host, the whole arrays (all-gathered across processes
  where a process holds only its shards); typed PRNG keys as their uint32 key data."""
  def get(x):
    if _is_key(x):
      x = jax.random.key_data(x)
    if isinstance(x, jax.Array) and not (x.is_fully_addressable or x.is_fully_replicated):
      from jax.experimental import multihost_utils
      return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(jax.device_get(x))
  return jax.tree.map(get, tree)
