"""The navigator's learning signals (nav/navigator.py, train/navigator.py): the local reward
(progress, the once-per-window arrival bonus, the straight-line fallback off the local
field), the hook's per-window memory, the local critic's bootstrap time and the global
policy's window sums. Hand-computed values on an empty map."""
from types import SimpleNamespace as NS

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.mapping.navigator_maps import NavMapConfig
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.mapping.registration import GlobalMapConfig, bitmap_init
from jaxplore.nav import navigator as nav_lib
from jaxplore.nav import planner as planner_lib
from jaxplore.nav import policies, rollout
from jaxplore.rewards.base import Reward, no_learner
from jaxplore.sim.camera import CameraConfig
from jaxplore.train import navigator as trainer

M = 101
# crop_margin 4: a goal 40 cells away fits the 64-cell crop unclamped.
PLANNER = planner_lib.PlannerConfig(crop=64, crop_margin=4, max_iterations=128)
CFG = nav_lib.NavigatorConfig(goal_source="random", local_control="greedy", planner=PLANNER,
                              reach_distance=0.25, reach_bonus=0.5, collision_penalty=0.1)
INF = float("inf")


def _plan(goal_east_cells: int):
  """A plan on an empty map from the map centre (pose 0) to a goal east of it."""
  c = M // 2
  return planner_lib.plan(jnp.zeros((M, M), jnp.float32), bitmap_init(M),
                          jnp.zeros(3, jnp.float32),
                          jnp.array([c, c + goal_east_cells], jnp.int32), PLANNER)


def _states(plan, x0, x1, collided=False, since_goal=1):
  """(prev, new) stand-ins with what local_reward reads: poses at (x, 0) m."""
  pose = lambda x: jnp.array([x, 0.0, 0.0], jnp.float32)
  prev = NS(maps=NS(pose=pose(x0)))
  new = NS(maps=NS(pose=pose(x1)), env=NS(collided=jnp.bool_(collided)),
           policy=NS(plan=plan, since_goal=jnp.int32(since_goal),
                     local_action=jnp.int32(0)))
  return prev, new


@pytest.mark.parametrize("geo, straight, collided, reached, want, want_reached", [
    ((1.0, 0.75), (9.0, 9.0), False, False, 0.25, False),   # progress, geodesic
    ((0.3, 0.2), (9.0, 9.0), False, False, 0.6, True),      # arrival: + bonus
    ((0.2, 0.2), (9.0, 9.0), False, False, 0.0, False),     # standing at the goal: nothing
    ((0.3, 0.2), (9.0, 9.0), False, True, 0.1, True),       # second arrival in the window
    ((INF, 1.0), (1.0, 1.2), False, False, -0.2, False),    # off the field: straight line
    ((1.0, 1.0), (9.0, 9.0), True, False, -0.1, False),     # blocked
])
def test_progress_reward_hand_values(geo, straight, collided, reached, want, want_reached):
  f = jnp.float32
  r, now = nav_lib.progress_reward(CFG, (f(geo[0]), f(geo[1])),
                                   (f(straight[0]), f(straight[1])), jnp.bool_(collided),
                                   jnp.bool_(reached))
  assert r.dtype == jnp.float32
  np.testing.assert_allclose(float(r), want, atol=1e-6)
  assert bool(now) == want_reached


def test_local_reward_on_a_plan_forward_pays_and_walking_off_the_field_costs():
  plan = _plan(40)   # 2 m east: the local goal is 1.25 m along the path
  np.testing.assert_allclose(float(plan.local_goal[0]), 1.25, atol=1e-6)
  r, reached = nav_lib.local_reward(nav_lib.Navigator(CFG, M), *_states(plan, 0.0, 0.25))
  np.testing.assert_allclose(float(r), 0.25, atol=1e-5)
  assert not bool(reached)
  # 2.5 m west of the local goal is off its 64-cell (3.2 m) field: before the fix this
  # step paid 0 (walking away from the goal was free there); now the straight line: -0.25.
  prev, new = _states(plan, -1.25, -1.5)
  c = np.asarray(planner_lib.agent_cell(new.maps.pose, M))
  assert not np.isfinite(float(planner_lib.geodesic_distance_to(
      plan.local_field, c, plan.local_origin)))
  r, _ = nav_lib.local_reward(nav_lib.Navigator(CFG, M), prev, new)
  np.testing.assert_allclose(float(r), -0.25, atol=1e-5)


def _zero_reward() -> Reward:
  return Reward(name="zero", config=None, needs=(), init_learner=no_learner,
                init=lambda p, k, t: (), reset=lambda p, s, t: s,
                step=lambda p, s, t: (jnp.float32(0.0), s, {}))


def _hook_states(plan, x0, x1, since_goal):
  prev, new = _states(plan, x0, x1, since_goal=since_goal)
  gmap = jnp.zeros((M, M, 2), jnp.uint8)
  env = NS(obs={"rgb": jnp.zeros((4, 4, 3), jnp.uint8), "depth": jnp.zeros((4, 4))},
           explored=None, scene=NS(occupancy=None), collided=jnp.bool_(False))
  prev = NS(maps=NS(pose=prev.maps.pose, global_map=gmap), env=env)
  new = NS(maps=NS(pose=new.maps.pose, global_map=gmap), env=env, policy=new.policy)
  return prev, new


def test_hook_pays_the_arrival_bonus_once_per_window():
  nav = nav_lib.Navigator(CFG, M)
  map_cfg = NavMapConfig(camera=CameraConfig(width=4, rows=4), local=LocalMapConfig(size=21),
                         global_=GlobalMapConfig(size=M))
  hook = nav_lib.make_reward_hook(nav, _zero_reward(), (), map_cfg)
  plan = _plan(6)    # goal 0.3 m east: the local goal is the goal
  rs = nav_lib.RewardState(inner=(), start_pose=jnp.zeros(3), reached=jnp.bool_(False))
  local = []
  # window 1: arrive (0.3 -> 0.15 m), leave (-> 0.35 m), arrive again; window 2: arrive.
  for x0, x1, since in ((0.0, 0.15, 1), (0.15, -0.05, 2), (-0.05, 0.15, 3),
                        (-0.05, 0.15, 1)):
    rs, terms = hook.step(rs, *_hook_states(plan, x0, x1, since))
    local.append(float(terms["local"]))
  np.testing.assert_allclose(local, [0.15 + 0.5, -0.2, 0.2, 0.2 + 0.5], atol=1e-5)


def test_local_value_bootstraps_at_a_time_the_policy_acts_at():
  cfg = nav_lib.NavigatorConfig(goal_source="random", local_control="policy", planner=PLANNER,
                                local_policy=policies.LocalPolicyConfig(view_size=36, hidden=32))
  nav, params = nav_lib.init_params(cfg, M, jax.random.key(0))
  sensors = {"rgb": jnp.zeros((36, 36, 3), jnp.uint8), "depth": jnp.ones((36, 36))}
  ns = nav_lib.init_state(nav, sensors).replace(plan=_plan(40),
                                                since_goal=jnp.int32(cfg.goal_every))
  obs = rollout.Observation(sensors=sensors, odometry=jnp.zeros(3), pose=jnp.zeros(3),
                            global_map=jnp.zeros((M, M, 2), jnp.uint8),
                            collided=jnp.bool_(False), step=jnp.int32(25))
  got = float(nav_lib.local_value(nav, params, ns, obs))
  model = nav_lib._merge(nav.local_graph, params["local"])
  plan = planner_lib.advance(ns.plan, obs.pose, M, PLANNER)
  at = lambda t: float(model(policies.local_policy_input(
      sensors["rgb"], sensors["depth"], nav_lib.local_goal_polar(plan, obs.pose),
      jnp.int32(t), cfg.local_policy))[1])
  np.testing.assert_allclose(got, at(cfg.goal_every - 1), rtol=1e-5)
  assert abs(at(cfg.goal_every) - at(cfg.goal_every - 1)) > 1e-6   # an untrained bin


def test_window_rewards_sum_each_window_of_the_time_major_steps():
  w, b, k = 3, 2, 4
  # per-window outputs [W, B, K] as run_window's scan gives them; value 100 w + 10 b + k.
  x = (100 * np.arange(w)[:, None, None] + 10 * np.arange(b)[None, :, None]
       + np.arange(k)[None, None, :]).astype(np.float32)
  steps = trainer._to_time_major(jnp.asarray(x))          # [W * K, B]
  assert steps.shape == (w * k, b)
  np.testing.assert_array_equal(np.asarray(steps[k + 2, 1]), 100 + 10 + 2)
  got = np.asarray(trainer.window_rewards(steps, w, 0.1))
  want = 0.1 * x.sum(axis=2)                               # [W, B]
  np.testing.assert_allclose(got, want, rtol=1e-6)
