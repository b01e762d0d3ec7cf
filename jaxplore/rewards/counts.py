"""Per-episode visit counts of square cells of the map frame, stored as the trajectory.

A dense count grid over the map frame would cost (M * 5 cm / cell)² counters per env (193²
for 25 cm cells of a 961-cell map, 401² at 2001). An episode visits at most T + 1 cells
(T = its steps), so we keep the visited cells themselves: a [K, 2] int32 ring buffer,
K = max_episode_steps + 1, and count by comparison, N(c) = |{k < n : cells[k] == c}|.
8 * K + 4 bytes per env (8 KB at K = 1001), O(K) work per step. Exact while the episode is
at most K - 1 steps long; beyond that the ring forgets the oldest visits (rule, not error).

Cell of a pose (x, y) with side s: (row, col) = (floor(y / s + 1/2), floor(x / s + 1/2)), so
the episode's start pose (the map origin) is the centre of cell (0, 0). Non-finite poses all
fall into one reserved cell, far from any real one.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

# Cell indices are clipped to +-_LIMIT (2^30 cells: far beyond any map); the reserved cell
# for non-finite poses sits outside that range.
_LIMIT = 2 ** 30
_NONFINITE = -(2 ** 31) + 1


@struct.dataclass
class VisitMemory:
  """cells: [K, 2] int32 visited (row, col); count: [] int32 visits recorded so far."""
  cells: jax.Array
  count: jax.Array


def empty(capacity: int) -> VisitMemory:
  """A memory with room for `capacity` visits (nothing recorded)."""
  if capacity < 1:
    raise ValueError(f"visit memory capacity must be >= 1; got {capacity}")
  return VisitMemory(cells=jnp.zeros((capacity, 2), jnp.int32), count=jnp.int32(0))


def cell_of(pose: jax.Array, cell_size: float) -> jax.Array:
  """[2] int32 (row, col) of the cell of a [>= 2] pose (x m, y m, ...)."""
  xy = jnp.asarray(pose, jnp.float32)[:2]
  ok = jnp.all(jnp.isfinite(xy))
  q = jnp.floor(jnp.where(ok, xy, 0.0) / cell_size + 0.5)
  q = jnp.clip(q, -_LIMIT, _LIMIT).astype(jnp.int32)
  return jnp.where(ok, q[::-1], jnp.int32(_NONFINITE))


def record(mem: VisitMemory, cell: jax.Array) -> VisitMemory:
  """Adds one visit of `cell` ([2] int32), overwriting the oldest once full."""
  k = mem.cells.shape[0]
  return VisitMemory(cells=mem.cells.at[mem.count % k].set(cell.astype(jnp.int32)),
                     count=mem.count + 1)


def visits(mem: VisitMemory, cell: jax.Array) -> jax.Array:
  """[] int32 number of recorded visits of `cell` among the last K."""
  k = mem.cells.shape[0]
  filled = jnp.arange(k) < jnp.minimum(mem.count, k)
  return jnp.sum(filled & jnp.all(mem.cells == cell, axis=-1), dtype=jnp.int32)


def visit(mem: VisitMemory, pose: jax.Array, cell_size: float
          ) -> tuple[VisitMemory, jax.Array]:
  """Records the pose's cell, then counts it: (memory, N >= 1) — incremented before use."""
  cell = cell_of(pose, cell_size)
  mem = record(mem, cell)
  return mem, visits(mem, cell)
