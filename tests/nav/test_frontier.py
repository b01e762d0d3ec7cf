"""The frontier baseline's goal selection and retarget rules, and random goals, on CPU."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import csgraph

from jaxplore.nav import frontier as F
from jaxplore.nav import planner as P

from test_planner import C, CELL, M, grid_graph

PCFG = P.PlannerConfig(crop=48, crop_margin=4, local_goal_distance=1.0, local_window=44)
CFG = F.FrontierConfig(planner=PCFG)


def test_frontier_mask_on_a_hand_made_map():
  # 5 x 6 window: 'F' free known, 'O' obstacle known, '?' unknown.
  rows = ["FFFF??",
          "FOFF??",
          "FFFFF?",
          "OOFFFF",
          "FF?FFF"]
  obst = np.array([[c == "O" for c in r] for r in rows], np.float32)
  expl = np.array([[c != "?" for c in r] for r in rows], np.float32)
  got = np.asarray(F.frontier_mask(jnp.asarray(np.stack([obst, expl], -1)), PCFG))
  expected = np.zeros((5, 6), bool)
  expected[0, 3] = expected[1, 3] = True          # left of the unknown block
  expected[2, 4] = True                           # below (1, 4) and left of (2, 5)
  expected[3, 5] = True                           # below (2, 5)
  expected[4, 1] = expected[4, 3] = True          # beside (4, 2)
  expected[3, 2] = True                           # above (4, 2)
  # (3, 4) touches (2, 5) only diagonally: 4-adjacency says no; (4, 0) is known free but
  # touches nothing unknown; the window's edge is not unknown ((0, 0)...).
  np.testing.assert_array_equal(got, expected)
  # uint8 storage gives the same cells.
  u8 = np.round(np.stack([obst, expl], -1) * 255).astype(np.uint8)
  np.testing.assert_array_equal(np.asarray(F.frontier_mask(jnp.asarray(u8), PCFG)), expected)


def explored_room():
  """65 x 65: a mapped room (rows 15-45, cols 15-45) with an open doorway on its right wall
  and a box; everything else unknown."""
  m = np.zeros((M, M, 2), np.float32)
  m[15:46, 15:46, 1] = 1.0
  m[15, 15:46, 0] = m[45, 15:46, 0] = 1.0
  m[15:46, 15, 0] = m[15:46, 45, 0] = 1.0
  m[26:34, 45, 0] = 0.0                 # doorway: free cells next to unknown
  m[20:26, 22:28, 0] = 1.0              # box
  m[35:40, 30:45, 1] = 0.0              # an unseen patch inside the room
  return m


NEAREST = jax.jit(F.nearest_frontier, static_argnums=(3,))


def _pose(cell):
  return jnp.array([(cell[1] - C) * CELL, (cell[0] - C) * CELL, 0.0], jnp.float32)


def test_nearest_frontier_by_geodesic_distance_equals_scipy():
  m = explored_room()
  coll = jnp.zeros((M, M), bool)
  for agent in (np.array([30, 20]), np.array([22, 40]), np.array([42, 20])):
    cell, found, dist = NEAREST(jnp.asarray(m), coll, _pose(agent), CFG)
    n = PCFG.crop
    origin = np.clip(agent - n // 2, 0, M - n)
    free = np.asarray(P.traversable(jnp.asarray(m), coll, PCFG, jnp.asarray(agent)))
    win = free[origin[0]:origin[0] + n, origin[1]:origin[1] + n]
    front = np.asarray(F.frontier_mask(jnp.asarray(m[origin[0]:origin[0] + n,
                                                     origin[1]:origin[1] + n]), PCFG)) & win
    a = agent - origin
    d = csgraph.dijkstra(grid_graph(win), directed=False,
                         indices=a[0] * n + a[1]).reshape(n, n)
    score = np.where(front, d, np.inf)
    score = np.where(score < CFG.min_distance - 1e-9, score + 1e6, score)
    assert bool(found)
    got = np.asarray(cell) - origin
    # The chosen cell is a frontier cell at the least score (several may tie).
    assert front[tuple(got)] and score[tuple(got)] <= score.min() + 1e-4, agent
    assert abs(float(dist) - score.min()) < 1e-4
    assert float(dist) >= CFG.min_distance


def test_no_reachable_frontier():
  m = np.zeros((M, M, 2), np.float32)
  m[..., 1] = 1.0                         # all known, all free: no frontier
  cell, found, dist = NEAREST(jnp.asarray(m), jnp.zeros((M, M), bool), _pose([30, 30]), CFG)
  assert not bool(found) and float(dist) == math.inf
  np.testing.assert_array_equal(np.asarray(cell), [30, 30])


GOAL = jax.jit(F.frontier_goal, static_argnums=(6,))


def test_retarget_rules():
  m = jnp.asarray(explored_room())
  coll = jnp.zeros((M, M), bool)
  key = jax.random.PRNGKey(0)
  agent = np.array([30, 20])
  pose = _pose(agent)
  s0 = F.init_state()
  goal, s1 = GOAL(s0, m, coll, pose, jnp.int32(0), key, CFG, False)
  expected, _, _ = NEAREST(m, coll, pose, CFG)
  np.testing.assert_array_equal(np.asarray(goal), np.asarray(expected))
  assert bool(s1.active) and bool(s1.is_frontier) and int(s1.since) == 0
  # Kept while nothing happens.
  far_state = s1.replace(goal=jnp.array([30, 45], jnp.int32))   # doorway, a frontier cell
  g, s2 = GOAL(far_state, m, coll, pose, jnp.int32(10), key, CFG, False)
  np.testing.assert_array_equal(np.asarray(g), [30, 45])
  assert int(s2.since) == 0
  # One failed plan is tolerated, the second retargets.
  g, s3 = GOAL(far_state, m, coll, pose, jnp.int32(11), key, CFG, True)
  assert int(s3.failures) == 1 and tuple(np.asarray(g)) == (30, 45)
  g, s4 = GOAL(s3, m, coll, pose, jnp.int32(12), key, CFG, True)
  assert int(s4.failures) == 0 and int(s4.since) == 12
  np.testing.assert_array_equal(np.asarray(g), np.asarray(expected))
  # Step budget.
  g, s5 = GOAL(far_state, m, coll, pose, jnp.int32(CFG.step_budget), key, CFG, False)
  assert int(s5.since) == CFG.step_budget
  # Reached (within 0.5 m).
  near_goal = far_state.replace(goal=jnp.array([30, 29], jnp.int32))
  assert bool(F.goal_reached(near_goal, pose, M, CFG))
  assert not bool(F.goal_reached(far_state, pose, M, CFG))
  # Blocked: a collision stamp on the goal, or an obstacle seen next to it.
  stamped = coll.at[30, 45].set(True)
  assert bool(F.goal_blocked(far_state, m, stamped, CFG))
  assert bool(F.goal_blocked(far_state, m.at[32, 44, 0].set(1.0), coll, CFG))
  assert not bool(F.goal_blocked(far_state, m, coll, CFG))
  # Stale: the unknown next to the goal became known.
  seen = m.at[25:35, 46:50, 1].set(1.0)
  assert bool(F.goal_explored(far_state, seen, CFG))
  assert not bool(F.goal_explored(far_state, m, CFG))
  retarget, _ = F.needs_retarget(far_state, seen, coll, pose, jnp.int32(5), CFG)
  assert bool(retarget)
  retarget, _ = F.needs_retarget(far_state.replace(is_frontier=jnp.bool_(False)), seen, coll,
                                 pose, jnp.int32(5), CFG)
  assert not bool(retarget)           # a random fallback goal is never 'stale'


def test_no_frontier_falls_back_to_a_random_known_goal():
  m = np.zeros((M, M, 2), np.float32)
  m[..., 1] = 1.0                                  # all known: no frontier
  goal, s = GOAL(F.init_state(), jnp.asarray(m), jnp.zeros((M, M), bool), _pose([30, 30]),
                 jnp.int32(0), jax.random.PRNGKey(3), CFG, False)
  assert bool(s.active) and not bool(s.is_frontier)
  n = PCFG.crop
  origin = np.clip(np.array([30, 30]) - n // 2, 0, M - n)
  assert np.all(np.asarray(goal) >= origin) and np.all(np.asarray(goal) < origin + n)


def test_random_goal_is_uniform_over_its_region():
  m = np.zeros((M, M, 2), np.float32)
  m[10:14, 50:55, 1] = 1.0                 # 20 known cells
  keys = jax.random.split(jax.random.PRNGKey(0), 4000)
  draw = jax.jit(jax.vmap(lambda k: F.random_goal(k, jnp.asarray(m), "known", PCFG)))
  cells = np.asarray(draw(keys))
  assert np.all((cells[:, 0] >= 10) & (cells[:, 0] < 14) & (cells[:, 1] >= 50)
                & (cells[:, 1] < 55))
  counts = np.bincount((cells[:, 0] - 10) * 5 + cells[:, 1] - 50, minlength=20)
  # 200 expected per cell; a chi-square of 19 dof beyond 43.8 has probability 0.001.
  assert np.sum((counts - 200.0) ** 2 / 200.0) < 43.8
  anywhere = np.asarray(jax.jit(jax.vmap(lambda k: F.random_goal(k, jnp.asarray(m), "map")))(
      keys))
  assert anywhere.min() >= 0 and anywhere.max() < M and len(np.unique(anywhere[:, 0])) > 50
  # A window around the agent; no known cell there: uniform over the window.
  win = np.asarray(jax.jit(jax.vmap(lambda k: F.random_goal(
      k, jnp.asarray(m), "known", PCFG, 9, _pose([30, 30]))))(keys[:200]))
  assert np.all((win >= 26) & (win < 35))
  # Nothing known anywhere: uniform over the map.
  none = np.asarray(jax.jit(F.random_goal, static_argnums=(2, 3))(
      keys[0], jnp.zeros((M, M, 2)), "known", PCFG))
  assert np.all((none >= 0) & (none < M))


@pytest.mark.parametrize("kwargs,name", [
    (dict(step_budget=0), "step_budget"), (dict(max_failures=0), "max_failures"),
    (dict(fallback_region="room"), "fallback_region"), (dict(min_distance=-1.0), "min_distance")])
def test_bad_config_names_the_field(kwargs, name):
  with pytest.raises(ValueError, match=f"FrontierConfig.{name}"):
    F.FrontierConfig(**kwargs)
  with pytest.raises(ValueError, match="region"):
    F.random_goal(jax.random.PRNGKey(0), jnp.zeros((M, M, 2)), "room")
