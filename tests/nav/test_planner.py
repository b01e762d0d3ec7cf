"""The on-device planner against scipy's Dijkstra and scikit-fmm, and its rules, on CPU."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import coo_matrix, csgraph

from jaxplore.mapping import registration
from jaxplore.nav import planner as P

CELL = 0.05
M = 65                                    # test map, centre cell c = 32
C = M // 2
# A 48-cell crop holds a 1.0 m local goal's 44-cell window (the default 1.25 m needs 53).
CFG = P.PlannerConfig(crop=48, crop_margin=4, path_cells=96, local_goal_distance=1.0,
                      local_window=44)


def grid_graph(free: np.ndarray, connectivity: int = 8):
  """The planner's graph as a scipy matrix: straight moves 1 cell, diagonals sqrt(2), no
  corner cutting, weights in metres."""
  h, w = free.shape
  idx = np.arange(h * w).reshape(h, w)
  rows, cols, wts = [], [], []
  moves = [(0, 1), (1, 0)] + ([(1, 1), (1, -1)] if connectivity == 8 else [])
  for di, dj in moves:
    i0, i1 = 0, h - di
    j0, j1 = max(0, -dj), w - max(0, dj)
    a = free[i0:i1, j0:j1]
    b = free[i0 + di:i1 + di, j0 + dj:j1 + dj]
    ok = a & b
    if di and dj:
      ok &= free[i0 + di:i1 + di, j0:j1] & free[i0:i1, j0 + dj:j1 + dj]
    rows.append(idx[i0:i1, j0:j1][ok])
    cols.append(idx[i0 + di:i1 + di, j0 + dj:j1 + dj][ok])
    wts.append(np.full(ok.sum(), math.hypot(di, dj) * CELL))
  g = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))),
                 shape=(h * w, h * w)).tocsr()
  return g


def dijkstra(free, source, connectivity=8):
  g = grid_graph(free, connectivity)
  return csgraph.dijkstra(g, directed=False, indices=source[0] * free.shape[1] + source[1]
                          ).reshape(free.shape)


def random_grid(seed, shape=(40, 40), p_blocked=0.3):
  free = np.random.default_rng(seed).random(shape) > p_blocked
  return free


FIELD = jax.jit(P.distance_field, static_argnums=(2,))


@pytest.mark.parametrize("method,connectivity", [("wavefront", 8), ("wavefront", 4),
                                                 ("sweep", 8)])
def test_distance_field_equals_scipy_dijkstra(method, connectivity):
  cfg = P.PlannerConfig(method=method, connectivity=connectivity, max_iterations=4096)
  for seed in range(3):
    free = random_grid(seed)
    src = np.array([20, 20])
    free[tuple(src)] = True
    ref = dijkstra(free, src, connectivity)
    field, _, converged = FIELD(jnp.asarray(free), jnp.asarray(src), cfg)
    field = np.asarray(field)
    assert bool(converged)
    np.testing.assert_array_equal(np.isfinite(field), np.isfinite(ref))
    fin = np.isfinite(ref)
    np.testing.assert_allclose(field[fin], ref[fin], atol=1e-4, rtol=0)


def test_certified_target_distance_is_exact_before_convergence():
  free = random_grid(7, p_blocked=0.2)
  src, target = np.array([2, 2]), np.array([9, 12])
  free[tuple(src)] = free[tuple(target)] = True
  ref = dijkstra(free, src)
  full, k_full, _ = FIELD(jnp.asarray(free), jnp.asarray(src), CFG)
  part, k_part, done = FIELD(jnp.asarray(free), jnp.asarray(src), CFG, jnp.asarray(target))
  assert bool(done) and int(k_part) < int(k_full)
  assert abs(float(part[tuple(target)]) - ref[tuple(target)]) < 1e-4


def test_distance_field_agrees_with_scikit_fmm():
  """Two rooms joined by a door, with furniture. scikit-fmm solves the Eikonal equation
  (Euclidean geodesics, first order: within [0.99, 1.03] of the Euclidean distance in open
  space here); the 8-connected graph distance exceeds the Euclidean by up to the
  octile/Euclidean ratio 1.0824 (5.5 % averaged over directions). Stated tolerance, for
  cells at least 10 cells away: ours / fmm in [0.97, 1.09], mean ratio in [1.00, 1.06]
  (measured: [1.001, 1.076], mean 1.043)."""
  skfmm = pytest.importorskip("skfmm")
  free = np.ones((60, 60), bool)
  free[:, 30] = False
  free[25:33, 30] = True            # door
  free[10:20, 8:14] = False         # furniture
  free[40:50, 40:46] = False
  src = np.array([5, 5])
  field, _, _ = FIELD(jnp.asarray(free), jnp.asarray(src), CFG)
  phi = np.ones(free.shape)
  phi[tuple(src)] = -1.0
  fmm = np.asarray(skfmm.distance(np.ma.MaskedArray(phi, ~free), dx=CELL))
  fmm = fmm + CELL / 2              # FMM's zero contour lies half a cell from the source
  far = free & (np.asarray(field) > 10 * CELL)
  ratio = np.asarray(field)[far] / fmm[far]
  assert 0.97 <= ratio.min() and ratio.max() <= 1.09
  assert 1.0 <= ratio.mean() <= 1.06


def rooms_map():
  """A 65 x 65 float map: two rooms joined by a door, boxes; columns 50+ unknown."""
  obst = np.zeros((M, M), bool)
  obst[10, 5:60] = obst[55, 5:60] = True
  obst[10:56, 5] = obst[10:56, 59] = True
  obst[10:56, 30] = True
  obst[28:36, 30] = False            # door
  for i, j in ((30, 12), (44, 20), (24, 44), (48, 52)):
    obst[i:i + 3, j:j + 3] = True
  explored = np.ones((M, M), bool)
  explored[:, 50:] = False           # unknown: counts as free, even where walls are
  m = np.stack([obst, explored], -1).astype(np.float32)
  return m


PLAN1 = jax.jit(P.plan, static_argnums=(4,))
PLANB = jax.jit(jax.vmap(P.plan, in_axes=(None, None, 0, 0, None)), static_argnums=(4,))


def _pose(cell):
  return jnp.array([(cell[1] - C) * CELL, (cell[0] - C) * CELL, 0.0], jnp.float32)


def _crop(free, plan_out, n):
  """The planner's window of a full-map array, and the window's origin."""
  o = np.asarray(plan_out.origin)
  return free[o[0]:o[0] + n, o[1]:o[1] + n], o


def _check_path(plan_out, free, cfg):
  path = np.asarray(plan_out.path)
  n = int(plan_out.path_length)
  cells = path[:n]
  assert np.all(path[n:] == -1)
  for a, b in zip(cells[:-1], cells[1:]):
    di, dj = b - a
    assert max(abs(di), abs(dj)) == 1                                # 8-neighbours
    assert free[tuple(b)]                                            # never blocked
    if di and dj:                                                    # no corner cutting
      assert free[a[0] + di, a[1]] and free[a[0], a[1] + dj]
  steps = np.hypot(*np.diff(cells, axis=0).T) * CELL
  along = np.concatenate([[0.0], np.cumsum(steps)])
  return cells, along


def test_plan_follows_a_shortest_path_and_picks_the_local_goal():
  m = rooms_map()
  coll = jnp.zeros((M, M), bool)
  agent, goal = np.array([20, 12]), np.array([45, 45])
  out = PLAN1(jnp.asarray(m), coll, _pose(agent), jnp.asarray(goal), CFG)
  free = np.asarray(P.traversable(jnp.asarray(m), coll, CFG, jnp.asarray(agent)))
  window, o = _crop(free, out, CFG.crop)
  ref = np.full(free.shape, np.inf)
  ref[o[0]:o[0] + CFG.crop, o[1]:o[1] + CFG.crop] = dijkstra(window, goal - o)
  assert bool(out.reachable) and bool(out.converged) and not bool(out.clamped)
  np.testing.assert_array_equal(np.asarray(out.goal), goal)
  assert abs(float(out.distance) - ref[tuple(agent)]) < 1e-4
  cells, along = _check_path(out, free, CFG)
  assert tuple(cells[0]) == tuple(agent) and tuple(cells[-1]) == tuple(goal)
  # A shortest path: its length is the geodesic distance.
  assert abs(along[-1] - ref[tuple(agent)]) < 1e-4
  # Local goal: on the path, the last cell within local_goal_distance along it.
  lg = np.asarray(out.local_goal_cell)
  t = int(np.max(np.nonzero(along <= CFG.local_goal_distance + 1e-6)[0]))
  np.testing.assert_array_equal(lg, cells[t])
  assert along[t] <= CFG.local_goal_distance + 1e-6 < along[t + 1]
  assert np.hypot(*(lg - agent)) * CELL <= CFG.local_goal_distance + 1e-6
  np.testing.assert_allclose(np.asarray(out.local_goal), [(lg[1] - C) * CELL,
                                                         (lg[0] - C) * CELL], atol=1e-6)
  # The field, read back through geodesic_distance_to, is the distance from the agent.
  ref_a = dijkstra(window, agent - o)
  d_lg = float(P.geodesic_distance_to(out.field, jnp.asarray(lg), out.origin))
  assert abs(d_lg - ref_a[tuple(lg - o)]) < 1e-4 and abs(d_lg - along[t]) < 1e-4
  assert float(P.geodesic_distance_to(out.field, jnp.array([0, 0]), out.origin)) == math.inf
  # The local-goal field: distances to the local goal over its window (the reward's d).
  lo = np.asarray(out.local_origin)
  w = CFG.local_window
  assert np.all(lo - o >= 0) and np.all(lo - o + w <= CFG.crop)
  local = free[lo[0]:lo[0] + w, lo[1]:lo[1] + w]
  ref_l = dijkstra(local, lg - lo)
  got = np.asarray(out.local_field)
  np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref_l))
  np.testing.assert_allclose(got[np.isfinite(ref_l)], ref_l[np.isfinite(ref_l)], atol=1e-4)
  d_agent = float(P.geodesic_distance_to(out.local_field, jnp.asarray(agent), out.local_origin))
  assert abs(d_agent - ref_l[tuple(agent - lo)]) < 1e-4


ADVANCE = jax.jit(P.advance, static_argnums=(2, 3))


def test_advance_moves_the_local_goal_along_the_stored_path():
  m = rooms_map()
  coll = jnp.zeros((M, M), bool)
  agent, goal = np.array([20, 12]), np.array([45, 45])
  out = PLAN1(jnp.asarray(m), coll, _pose(agent), jnp.asarray(goal), CFG)
  same = ADVANCE(out, _pose(agent), M, CFG)
  for name in ("local_goal_cell", "local_field", "local_origin", "path", "goal"):
    np.testing.assert_array_equal(np.asarray(getattr(same, name)), np.asarray(getattr(out, name)))
  path = np.asarray(out.path)[:int(out.path_length)]
  later = ADVANCE(out, _pose(path[9] + np.array([0, 1])), M, CFG)   # beside the path
  nearest = np.argmin(np.sum((path - (path[9] + [0, 1])) ** 2, -1))
  along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))]) * CELL
  t = int(np.max(np.nonzero(along - along[nearest] <= CFG.local_goal_distance + 1e-6)[0]))
  lg = path[t]
  np.testing.assert_array_equal(np.asarray(later.local_goal_cell), lg)
  assert t > 9
  free = np.asarray(P.traversable(jnp.asarray(m), coll, CFG, jnp.asarray(agent)))
  lo = np.asarray(later.local_origin)
  w = CFG.local_window
  ref = dijkstra(free[lo[0]:lo[0] + w, lo[1]:lo[1] + w], lg - lo)
  got = np.asarray(later.local_field)
  np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
  np.testing.assert_allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], atol=1e-4)


def test_near_goal_is_the_local_goal():
  m = rooms_map()
  agent, goal = np.array([20, 12]), np.array([22, 15])
  out = PLAN1(jnp.asarray(m), jnp.zeros((M, M), bool), _pose(agent), jnp.asarray(goal), CFG)
  np.testing.assert_array_equal(np.asarray(out.local_goal_cell), goal)
  assert abs(float(out.distance) - (2 * math.sqrt(2) + 1) * CELL) < 1e-5


def test_unreachable_goal_falls_back_to_nearest_reachable_cell():
  """An enclosed, fully mapped closet: the goal inside it (free) cannot be reached; the goal
  used is the cell of the agent's component nearest to it (brute force over scipy's
  components), and the distance is the geodesic distance to that cell."""
  m = rooms_map()
  m[38:50, 36:48, 0] = 0.0
  m[38, 36:48, 0] = m[49, 36:48, 0] = 1.0      # closet walls
  m[38:50, 36, 0] = m[38:50, 47, 0] = 1.0
  coll = jnp.zeros((M, M), bool)
  agent = np.array([20, 40])
  free = np.asarray(P.traversable(jnp.asarray(m), coll, CFG, jnp.asarray(agent)))
  for goal in (np.array([44, 41]),       # free, inside the closet
               np.array([38, 40]),       # on the closet's wall
               np.array([10, 20])):      # on the outer wall (snaps to a reachable cell)
    out = PLAN1(jnp.asarray(m), coll, _pose(agent), jnp.asarray(goal), CFG)
    window, o = _crop(free, out, CFG.crop)
    ref = np.full(free.shape, np.inf)
    ref[o[0]:o[0] + CFG.crop, o[1]:o[1] + CFG.crop] = dijkstra(window, agent - o)
    reach = np.isfinite(ref)
    ii, jj = np.nonzero(reach)
    d2 = (ii - goal[0]) ** 2 + (jj - goal[1]) ** 2
    k = np.lexsort((jj, ii, d2))[0]          # nearest, then lowest row, then column
    expected = np.array([ii[k], jj[k]])
    assert not bool(out.reachable) and bool(out.converged)
    np.testing.assert_array_equal(np.asarray(out.goal), expected, err_msg=str(goal))
    assert abs(float(out.distance) - ref[tuple(expected)]) < 1e-4
    cells, _ = _check_path(out, free, CFG)
    assert tuple(cells[-1]) == tuple(expected)


def test_goal_outside_the_crop_is_clamped_along_the_line():
  m = np.zeros((M, M, 2), np.float32)
  agent = np.array([5, 8])
  goal = np.array([80, 40])                  # outside the map too: clipped first
  out = PLAN1(jnp.asarray(m), jnp.zeros((M, M), bool), _pose(agent), jnp.asarray(goal), CFG)
  reach = CFG.crop - 1 - 2 * CFG.crop_margin            # 39 cells
  g = np.clip(goal, 0, M - 1)                           # (64, 40)
  t = reach / np.max(np.abs(g - agent))
  expected = agent + np.round(t * (g - agent)).astype(int)
  assert bool(out.clamped) and bool(out.reachable)
  np.testing.assert_array_equal(np.asarray(out.goal), expected)
  assert np.max(np.abs(expected - agent)) == reach
  origin = np.asarray(out.origin)
  for cell in (agent, expected):   # inside the window; the margin where the map allows
    assert np.all(cell >= origin) and np.all(cell < origin + CFG.crop)
  assert expected[0] - origin[0] >= CFG.crop_margin
  # Open space: the octile distance.
  dr, dc = np.abs(expected - agent)
  assert abs(float(out.distance) - (max(dr, dc) + (math.sqrt(2) - 1) * min(dr, dc)) * CELL) < 1e-4


def test_crop_window_keeps_the_margin_inside_the_map():
  big = 301
  agent = jnp.array([150, 150])
  for goal in ([150, 290], [10, 20], [150, 160], [300, 0]):
    origin, g, _ = P.crop_window(agent, jnp.array(goal), big, CFG)
    origin, g = np.asarray(origin), np.asarray(g)
    for cell in (np.asarray(agent), g):
      assert np.all(cell - origin >= CFG.crop_margin), goal
      assert np.all(origin + CFG.crop - 1 - cell >= CFG.crop_margin), goal


STAMP = jax.jit(P.stamp_collision, static_argnums=(2,))


def test_collision_stamp_rectangle():
  cfg = P.PlannerConfig()
  for storage in ("array", "bitmap"):
    for yaw, rows, cols in ((0.0, (C - 2, C + 2), (C + 2, C + 6)),
                            (math.pi / 2, (C + 2, C + 6), (C - 2, C + 2)),
                            (math.pi, (C - 2, C + 2), (C - 6, C - 2))):
      coll = jnp.zeros((M, M), bool)
      if storage == "bitmap":
        if not hasattr(registration, "bitmap_init"):
          continue
        coll = registration.bitmap_init(M)
      out = STAMP(coll, jnp.array([0.0, 0.0, yaw]), cfg)
      got = np.asarray(registration.bitmap_decode(out) if storage == "bitmap" else out)
      expected = np.zeros((M, M), bool)
      expected[rows[0]:rows[1] + 1, cols[0]:cols[1] + 1] = True   # 5 x 5 cells
      np.testing.assert_array_equal(got, expected, err_msg=f"{storage} yaw={yaw}")
  coll = jnp.zeros((M, M), bool)
  assert not np.any(np.asarray(STAMP(coll, jnp.zeros(3), cfg, False)))
  assert not np.any(np.asarray(STAMP(coll, jnp.array([jnp.nan, 0.0, 0.0]), cfg)))


def test_traversable_thresholds_dilation_and_agent_rule():
  cfg = P.PlannerConfig()
  assert len(P._disc_offsets(cfg.robot_radius / cfg.cell_size)) == 37   # 7+2*7+2*5+2*3
  m = np.zeros((21, 21, 2), np.float32)
  m[..., 1] = 1.0
  m[10, 10] = (0.61, 0.61)    # obstacle
  m[3, 3] = (0.60, 1.0)       # not above the occupied threshold
  m[17, 17] = (1.0, 0.60)     # unknown: counts as free
  free = np.asarray(P.traversable(jnp.asarray(m), None, cfg))
  i, j = np.mgrid[:21, :21]
  disc = (i - 10) ** 2 + (j - 10) ** 2 <= (0.18 / 0.05) ** 2
  np.testing.assert_array_equal(free, ~disc)
  # A collision stamp blocks its cells, undilated.
  coll = np.zeros((21, 21), bool)
  coll[2, 15] = True
  free_c = np.asarray(P.traversable(jnp.asarray(m), jnp.asarray(coll), cfg))
  np.testing.assert_array_equal(free_c, ~disc & ~coll)
  # The agent rule: dilation-only cells near the agent are free; raw obstacles are not.
  agent = np.array([10, 13])
  free_a = np.asarray(P.traversable(jnp.asarray(m), None, cfg, jnp.asarray(agent)))
  near = (i - agent[0]) ** 2 + (j - agent[1]) ** 2 <= (0.18 / 0.05) ** 2
  expected = ~disc | near
  expected[10, 10] = False
  np.testing.assert_array_equal(free_a, expected)
  # uint8 storage reads the same (0.61 * 255 rounds to 156 > 153).
  u8 = np.round(m * 255).astype(np.uint8)
  np.testing.assert_array_equal(np.asarray(P.traversable(jnp.asarray(u8), None, cfg)), free)


def test_packed_storage_plans_like_float():
  if "obst4_expl4" not in getattr(registration, "PACKED_LAYOUTS", {}):
    pytest.skip("registration has no packed storage")
  m = rooms_map()
  packed = registration.encode_map(jnp.asarray(m), "obst4_expl4")
  coll = registration.bitmap_init(M)
  agent, goal = np.array([20, 12]), np.array([45, 45])
  a = PLAN1(jnp.asarray(m), jnp.zeros((M, M), bool), _pose(agent), jnp.asarray(goal), CFG)
  b = jax.jit(P.plan, static_argnums=(4,))(packed, coll, _pose(agent), jnp.asarray(goal), CFG)
  np.testing.assert_array_equal(np.asarray(a.path), np.asarray(b.path))
  assert float(a.distance) == float(b.distance)


def test_vmapped_batch_equals_per_item_and_does_not_recompile():
  m = jnp.asarray(rooms_map())
  coll = jnp.zeros((M, M), bool)
  agents = np.array([[20, 12], [40, 20], [30, 40]])
  goals = np.array([[45, 45], [12, 8], [10, 20]])
  poses = jnp.stack([_pose(a) for a in agents])
  batch = PLANB(m, coll, poses, jnp.asarray(goals), CFG)
  for b in range(3):
    one = PLAN1(m, coll, poses[b], jnp.asarray(goals[b]), CFG)
    for name in ("path", "goal", "local_goal_cell", "reachable", "field"):
      np.testing.assert_array_equal(np.asarray(getattr(batch, name))[b],
                                    np.asarray(getattr(one, name)), err_msg=name)
    assert abs(float(batch.distance[b]) - float(one.distance)) < 1e-6
  n = PLANB._cache_size()
  again = PLANB(m, coll, poses[::-1], jnp.asarray(goals[::-1]), CFG)
  jax.block_until_ready(again)
  assert PLANB._cache_size() == n
  np.testing.assert_array_equal(np.asarray(again.goal), np.asarray(batch.goal)[::-1])


def test_iteration_cap_heads_for_the_nearest_reached_cell():
  """Capped at 8 steps, the field holds the cells within 8 moves; the goal used is the one
  of them nearest to the goal (hop counts by scipy's unweighted BFS on the same graph)."""
  cfg = dataclasses.replace(CFG, max_iterations=8, unroll=8)
  m = rooms_map()
  agent, goal = np.array([20, 12]), np.array([45, 45])
  out = jax.jit(P.plan, static_argnums=(4,))(jnp.asarray(m), jnp.zeros((M, M), bool),
                                             _pose(agent), jnp.asarray(goal), cfg)
  assert not bool(out.converged) and not bool(out.reachable) and int(out.iterations) == 8
  free = np.asarray(P.traversable(jnp.asarray(m), None, cfg, jnp.asarray(agent)))
  window, o = _crop(free, out, cfg.crop)
  g = grid_graph(window)
  g.data[:] = 1.0
  hops = csgraph.dijkstra(g, directed=False, indices=(agent - o)[0] * cfg.crop
                          + (agent - o)[1]).reshape(window.shape)
  ii, jj = np.nonzero(hops <= 8)
  d2 = (ii + o[0] - goal[0]) ** 2 + (jj + o[1] - goal[1]) ** 2
  k = np.lexsort((jj, ii, d2))[0]
  np.testing.assert_array_equal(np.asarray(out.goal), [ii[k] + o[0], jj[k] + o[1]])
  cells, along = _check_path(out, free, cfg)
  assert tuple(cells[-1]) == tuple(np.asarray(out.goal))
  assert abs(along[-1] - float(out.distance)) < 1e-4


@pytest.mark.parametrize("kwargs,name", [
    (dict(connectivity=6), "connectivity"), (dict(crop=4), "crop"),
    (dict(crop=48, crop_margin=30), "crop_margin"), (dict(method="astar"), "method"),
    (dict(crop=48), "local_window"),
    (dict(path_cells=10), "path_cells"), (dict(obstacle_threshold=1.5), "obstacle_threshold"),
    (dict(collision_near=0.5), "collision_near"), (dict(max_iterations=0), "max_iterations")])
def test_bad_config_names_the_field(kwargs, name):
  with pytest.raises(ValueError, match=f"PlannerConfig.{name}"):
    P.PlannerConfig(**kwargs)


def test_map_smaller_than_crop_is_refused():
  with pytest.raises(ValueError, match="lower PlannerConfig.crop"):
    P.plan(jnp.zeros((50, 50, 2)), jnp.zeros((50, 50), bool), jnp.zeros(3), jnp.zeros(2, int),
           CFG)


def test_bench_planner_rows(tmp_path):
  """`jaxplore bench planner` on a tiny crop: JAX rows and both peers on the same problems,
  appended to the CSV with the common stamp."""
  import csv as csv_lib
  pytest.importorskip("skfmm")
  pytest.importorskip("pyastar2d")
  from jaxplore.bench import planner as bench
  out = tmp_path / "planner.csv"
  opts = bench.Options(batch="2", crop=64, family="small", methods="wavefront",
                       peers="scikit-fmm,pyastar2d", scenes=2, repeats=1, warmup=0, unroll=8,
                       seed=0, peer_workers=1, csv=str(out), json=False)
  rows = bench.main(opts)
  assert [r["impl"].split()[0] for r in rows] == ["jax", "scikit-fmm", "pyastar2d"]
  assert all(r["plans_per_s"] > 0 and r["batch"] == 2 for r in rows)
  assert rows[0]["steps_max"] >= 1 and rows[0]["step_bytes_per_cell"] > 0
  assert rows[0]["speedup_vs_scikit_fmm"] > 0 and rows[0]["speedup_vs_pyastar2d"] > 0
  assert rows[1]["solved_share"] == 1.0 and rows[2]["solved_share"] == 1.0
  with open(out) as f:
    written = list(csv_lib.DictReader(f))
  assert len(written) == 3 and written[0]["command"] == (
      "jaxplore bench planner --batch=2 --crop=64 --family=small --methods=wavefront "
      "--unroll=8 --peers=scikit-fmm,pyastar2d --peer-workers=1 --scenes=2 --repeats=1 "
      "--warmup=0 --seed=0")
