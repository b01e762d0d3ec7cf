"""The hierarchical navigator for ONE agent: global goal -> planner -> local goal -> action.

Every `goal_every` (25) env steps `decide` picks a long-term goal cell and plans to it:
  goal_source "policy"   the global policy (`policies.GlobalPolicy`) samples a cell of the
                         G x G grid over the pooled map (`policies.global_policy_input`);
              "frontier" the nearest frontier cell by geodesic distance, retargeted by the
                         frontier rules (`nav.frontier`);
              "random"   a uniformly random known cell (`frontier.random_goal`, region
                         "known").
  then `planner.plan` on the agent's global map (unknown = free, obstacles dilated by the
  robot radius, the collision map blocked) gives the shortest path and the local goal (the
  path's point within `planner.local_goal_distance`, 1.25 m).
Every env step `make_policy` (the rollout's `Policy`) marks the visited trail and the
collision map (cells just ahead of the estimated pose when the last action was blocked),
moves the local goal along the stored path (`planner.advance`), and acts:
  local_control "policy" the local policy (`policies.LocalPolicy`) on the RGB-D view, the
                         local goal's (distance, angle) relative to the ESTIMATED pose and
                         the step within the window;
                "greedy" turn towards the local goal when it is more than `greedy_turn_deg`
                         off the heading, else forward (the baselines' controller).
The navigator sees only the `rollout.Observation` (estimated pose, its own map): never the
true pose.

Between two `decide`s the rollout runs `goal_every` steps (`rollout.rollout`), so one
window is one compiled scan and the planner runs once per window (its cost would be 25x
per step otherwise, `planner`'s docstring); `decide` and the window's rollout are the two
calls of a navigator step (explore, the trainer and the evaluation all use `run_window`).

The agent-level reward (`make_reward_hook`, `rollout.AgentReward`) gives per step:
  'exploration'  the Table 1 reward chosen by name (`jaxplore.rewards`), raw per step (the
                 trainer sums it over the window and scales it for the global policy);
  'local'        d(t) - d(t+1) + reach_bonus * arrived - collision_penalty * collided
                 (`progress_reward`): the decrease of the geodesic distance to the local goal
                 (metres; both read on the local field the action was taken with,
                 `Plan.local_field`); where either cell has no geodesic distance (off the
                 field's window, or a cell blocked by the obstacles' dilation) both
                 distances are the straight-line ones to the local goal's cell instead, so
                 walking away from the goal still costs. `arrived`: the step entered the
                 reach_distance disc (d(t) > reach_distance >= d(t+1)) for the first time
                 in the window; the bonus is paid once per window, never for standing at
                 the goal (a goal the planner put on the agent's own cell paid 0.5 a step).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxplore import geometry
from jaxplore.mapping import registration
from jaxplore.nav import frontier as frontier_lib
from jaxplore.nav import planner as planner_lib
from jaxplore.nav import policies
from jaxplore.nav import rollout
from jaxplore.nav.rollout import AgentReward, AgentState, Observation
from jaxplore.rewards.base import Reward, Transition

GoalSource = Literal["policy", "frontier", "random"]
LocalControl = Literal["policy", "greedy"]


@dataclasses.dataclass(frozen=True)
class NavigatorConfig:
  """The navigator's parts and settings (module docstring)."""
  goal_source: GoalSource = "policy"
  local_control: LocalControl = "policy"
  goal_every: int = 25
  global_policy: policies.GlobalPolicyConfig = policies.GlobalPolicyConfig()
  local_policy: policies.LocalPolicyConfig = policies.LocalPolicyConfig()
  planner: planner_lib.PlannerConfig = planner_lib.PlannerConfig()
  frontier: frontier_lib.FrontierConfig = frontier_lib.FrontierConfig()
  greedy_turn_deg: float = 15.0
  # m: ground within this of the trail counts as known for the frontier rule (the camera
  # never sees the robot's own feet; without it the nearest "frontier" is that blind spot).
  self_seen_radius: float = 1.0
  reach_distance: float = 0.25     # m: the local goal counts as reached (bonus)
  reach_bonus: float = 0.5         # added to the local reward on reaching it
  collision_penalty: float = 0.0   # subtracted from the local reward when blocked

  def __post_init__(self):
    if self.goal_source not in ("policy", "frontier", "random"):
      raise ValueError(f"NavigatorConfig.goal_source must be policy, frontier or random; got "
                       f"{self.goal_source!r}")
    if self.local_control not in ("policy", "greedy"):
      raise ValueError(f"NavigatorConfig.local_control must be policy or greedy; got "
                       f"{self.local_control!r}")
    if self.goal_every < 1:
      raise ValueError(f"NavigatorConfig.goal_every={self.goal_every} must be >= 1")

  def check_map(self, map_size: int) -> None:
    """Refuses a global-policy grid or a planning crop that the map cannot hold."""
    g = self.global_policy.grid
    if self.goal_source == "policy" and g > map_size:
      raise ValueError(f"global_policy.grid G={g} is larger than the global map (M="
                       f"{map_size}); choose G <= M (the paper: G = 240, M = 961 / 2001)")
    need = self.planner.crop + 2 * self.planner.dilation_cells
    if map_size < need:
      raise ValueError(f"planner.crop={self.planner.crop} (+ a {self.planner.dilation_cells}-"
                       f"cell halo each side) does not fit the {map_size}-cell map; lower "
                       "planner.crop")


@struct.dataclass
class NavigatorState:
  """One agent's navigator memory (the rollout's policy state).

  Attributes:
    goal: [2] int32 the global goal cell in use (after the planner's rules).
    plan: the `planner.Plan` towards it (local goal moved along it every step).
    visited: BitMap [M, M] of cells the estimated position has occupied.
    self_seen: BitMap [M, M] of cells within self_seen_radius of the trail (frontier rule).
    collision: BitMap [M, M] stamped where an action was blocked.
    since_goal: [] int32 env steps since the goal was chosen (the local policy's time).
    frontier: the frontier baseline's goal memory (unused by the other sources).
    global_obs: [G, G, 8] uint8 the global policy's input at the last decision (None
      unless goal_source == "policy").
    global_action, global_logp, global_value: the last decision's action (goal index),
      log-probability and value (PPO's sample of the global policy).
    local_obs: the local policy's input of the last step (None with "greedy").
    local_action, local_logp, local_value: the last step's action and PPO quantities.
  """
  goal: jax.Array
  plan: planner_lib.Plan
  visited: registration.BitMap
  self_seen: registration.BitMap
  collision: registration.BitMap
  since_goal: jax.Array
  frontier: frontier_lib.FrontierState
  global_obs: jax.Array | None
  global_action: jax.Array
  global_logp: jax.Array
  global_value: jax.Array
  local_obs: Any
  local_action: jax.Array
  local_logp: jax.Array
  local_value: jax.Array


@dataclasses.dataclass(frozen=True)
class Navigator:
  """The static half: config, map size and the two policies' graph definitions."""
  cfg: NavigatorConfig
  map_size: int
  global_graph: Any = None    # nnx.GraphDef of GlobalPolicy (goal_source "policy")
  local_graph: Any = None     # nnx.GraphDef of LocalPolicy (local_control "policy")

  def __post_init__(self):
    self.cfg.check_map(self.map_size)
    if self.cfg.goal_source == "policy" and self.global_graph is None:
      raise ValueError("Navigator: goal_source='policy' needs global_graph (init_params)")
    if self.cfg.local_control == "policy" and self.local_graph is None:
      raise ValueError("Navigator: local_control='policy' needs local_graph (init_params)")


def _makers(cfg: NavigatorConfig) -> dict:
  makers = {}
  if cfg.goal_source == "policy":
    makers["global"] = lambda r: policies.GlobalPolicy(cfg.global_policy, rngs=r)
  if cfg.local_control == "policy":
    makers["local"] = lambda r: policies.LocalPolicy(cfg.local_policy, rngs=r)
  return makers


def init_params(cfg: NavigatorConfig, map_size: int, key: jax.Array
                ) -> tuple[Navigator, dict]:
  """(Navigator, params {'global', 'local'}) with fresh policies where cfg uses them."""
  graphs, params = {}, {}
  for i, (name, make) in enumerate(sorted(_makers(cfg).items())):
    graphs[f"{name}_graph"], params[name] = policies.init_policy(
        make, jax.random.fold_in(key, i))
  return Navigator(cfg, map_size, **graphs), params


def abstract_params(cfg: NavigatorConfig, map_size: int) -> tuple[Navigator, dict]:
  """(Navigator, params of ShapeDtypeStructs): shapes only (`nnx.eval_shape`), no init."""
  from flax import nnx
  graphs, params = {}, {}
  for name, make in _makers(cfg).items():
    graphs[f"{name}_graph"], params[name] = nnx.split(nnx.eval_shape(
        lambda make=make: make(nnx.Rngs(0))))
  return Navigator(cfg, map_size, **graphs), params


KIND = "jaxplore.navigator"


def load_navigator(workdir: str, step: int | None = None) -> tuple[Navigator, dict, dict]:
  """(Navigator, params {'global', 'local'}, sidecar) of a `jaxplore train navigator`
  workdir or a shipped folder (weights/navigator), from its sidecar alone.

  Raises:
    FileNotFoundError: no checkpoint; checkpoint.CheckpointMismatchError: not a navigator
    or arrays that do not fit its sidecar's policies; checkpoint.StorageError: unreadable.
  """
  from jaxplore import checkpoint as ckpt_lib
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=None, create=False)
  try:
    step, side = ckpt_lib.read_sidecar_of_kind(ckpt, step, KIND, "navigator",
                                               "jaxplore train navigator")
    cfg = ckpt_lib.config_from_json(NavigatorConfig, side["navigator"])
    nav, like = abstract_params(cfg, int(side["map_size"]))
    params = ckpt_lib.restore_like(ckpt, step, like)
  finally:
    ckpt.close()
  return nav, params, side


# ------------------------------------------------------------------------------------------
# Per-agent pieces.


def _obs_like(nav: Navigator, sensors: dict) -> Any:
  if nav.cfg.local_control != "policy":
    return None
  goal, time = jnp.zeros(2, jnp.float32), jnp.int32(0)
  return jax.eval_shape(lambda s: policies.local_policy_input(
      s["rgb"], s["depth"], goal, time, nav.cfg.local_policy), sensors)


def init_state(nav: Navigator, sensors: dict) -> NavigatorState:
  """A navigator with no goal yet (`decide` sets one before the first step).

  sensors: the env's observation dict (for the local policy's input shapes only).
  """
  m = nav.map_size
  zeros = lambda tree: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), tree)
  empty = registration.bitmap_init(m)
  plan_like = jax.eval_shape(lambda g, c: planner_lib.plan(
      g, c, jnp.zeros(3), jnp.zeros(2, jnp.int32), nav.cfg.planner),
      jax.ShapeDtypeStruct((m, m, 2), jnp.uint8), empty)
  g = nav.cfg.global_policy.grid
  f0, i0 = jnp.float32(0.0), jnp.int32(0)
  return NavigatorState(
      goal=jnp.zeros(2, jnp.int32), plan=zeros(plan_like), visited=empty, self_seen=empty,
      collision=empty,
      since_goal=i0, frontier=frontier_lib.init_state(),
      global_obs=(jnp.zeros((g, g, 8), jnp.uint8) if nav.cfg.goal_source == "policy"
                  else None),
      global_action=i0, global_logp=f0, global_value=f0,
      local_obs=zeros(_obs_like(nav, sensors)), local_action=i0, local_logp=f0,
      local_value=f0)


def _stored_map(observation: Observation) -> jax.Array:
  if observation.global_map is None or observation.pose is None:
    raise ValueError("the navigator needs an agent with mapping (rollout.Agent(mapping=...))")
  return observation.global_map


def _cell(pose: jax.Array, m: int, cfg: planner_lib.PlannerConfig) -> jax.Array:
  return planner_lib.agent_cell(pose, m, cfg.cell_size)


def _global_input(nav: Navigator, nstate: NavigatorState, observation: Observation):
  cell = _cell(observation.pose, nav.map_size, nav.cfg.planner)
  return policies.global_policy_input(_stored_map(observation),
                                      registration.bitmap_decode(nstate.visited), cell,
                                      nav.cfg.global_policy.grid)


def global_value(nav: Navigator, params: dict, nstate: NavigatorState,
                 observation: Observation) -> jax.Array:
  """[] float32 the global critic's value of the current map (bootstrap at a time limit)."""
  model = _merge(nav.global_graph, params["global"])
  return model(_global_input(nav, nstate, observation))[1]


def _merge(graph, params):
  from flax import nnx
  return nnx.merge(graph, params)


def decide(nav: Navigator, params: dict, nstate: NavigatorState, observation: Observation,
           key: jax.Array) -> NavigatorState:
  """Chooses the window's global goal and plans to it (one agent; module docstring)."""
  cfg, m = nav.cfg, nav.map_size
  gmap = _stored_map(observation)
  pose = observation.pose
  new = nstate
  if cfg.goal_source == "policy":
    obs = _global_input(nav, nstate, observation)
    fn = policies.make_policy_fn(nav.global_graph, params["global"])
    action, ps = fn(policies.init_policy_state(), obs, key)
    goal = policies.goal_cell(action, m, cfg.global_policy.grid)
    new = new.replace(global_obs=obs, global_action=action, global_logp=ps.logp,
                      global_value=ps.value)
  elif cfg.goal_source == "frontier":
    failed = (nstate.plan.path_length == 0) | ~nstate.plan.reachable
    goal, fstate = frontier_lib.frontier_goal(nstate.frontier, gmap, nstate.collision, pose,
                                              observation.step, key, cfg.frontier,
                                              plan_failed=failed & nstate.frontier.active,
                                              self_seen=nstate.self_seen)
    new = new.replace(frontier=fstate)
  else:
    goal = frontier_lib.random_goal(key, gmap, "known", cfg.planner)
  plan = planner_lib.plan(gmap, nstate.collision, pose, goal, cfg.planner)
  return new.replace(goal=plan.goal, plan=plan, since_goal=jnp.int32(0))


def local_goal_polar(plan: planner_lib.Plan, pose: jax.Array) -> jax.Array:
  """[2] float32 (distance m, angle rad, + = left) of the local goal from a map-frame pose."""
  rel = geometry.rotate(plan.local_goal - pose[:2], -pose[2])
  return jnp.stack([jnp.linalg.norm(rel), jnp.arctan2(rel[1], rel[0])])


def greedy_action(goal_polar: jax.Array, turn_deg: float) -> jax.Array:
  """Turn towards the goal if it is more than `turn_deg` off the heading, else forward."""
  angle = goal_polar[1]
  turn = math.radians(turn_deg)
  return jnp.where(angle > turn, 1, jnp.where(angle < -turn, 2, 0)).astype(jnp.int32)


def _mark_disc(bm: registration.BitMap, cell: jax.Array, radius_cells: float
               ) -> registration.BitMap:
  """Sets the cells within radius_cells of `cell` (a small window read and written)."""
  h = int(math.ceil(radius_cells))
  w = min(2 * h + 1, bm.size)
  start = jnp.clip(cell - h, 0, bm.size - w)
  r = jnp.arange(w)[:, None] + start[0] - cell[0]
  c = jnp.arange(w)[None, :] + start[1] - cell[1]
  disc = (r * r + c * c) <= radius_cells * radius_cells
  return registration.bitmap_write_window(
      bm, start, registration.bitmap_read_window(bm, start, w) | disc)


def make_policy(nav: Navigator, params: dict, deterministic: bool = False):
  """The rollout `Policy` of the navigator's per-step half (module docstring).

  Build it inside the jitted function from the current params (closed over as traced
  values); deterministic takes the local policy's argmax.
  """
  cfg, m = nav.cfg, nav.map_size

  def policy(nstate: NavigatorState, observation: Observation, key: jax.Array):
    pose = observation.pose
    cell = _cell(pose, m, cfg.planner)
    collision = planner_lib.stamp_collision(nstate.collision, pose, cfg.planner,
                                            collided=observation.collided)
    visited = registration.bitmap_set(nstate.visited, cell[0], cell[1])
    self_seen = nstate.self_seen
    if cfg.goal_source == "frontier":
      self_seen = _mark_disc(self_seen, cell, cfg.self_seen_radius / cfg.planner.cell_size)
    # The plan of `decide` is fresh at the window's first step; later steps move along it.
    fresh = nstate.since_goal == 0
    moved = planner_lib.advance(nstate.plan, pose, m, cfg.planner)
    plan = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), nstate.plan, moved)
    polar = local_goal_polar(plan, pose)
    new = nstate.replace(plan=plan, collision=collision, visited=visited,
                         self_seen=self_seen, since_goal=nstate.since_goal + 1)
    if cfg.local_control == "greedy":
      return greedy_action(polar, cfg.greedy_turn_deg), new.replace(
          local_action=greedy_action(polar, cfg.greedy_turn_deg))
    obs = policies.local_policy_input(observation.sensors["rgb"], observation.sensors["depth"],
                                      polar, nstate.since_goal, cfg.local_policy)
    fn = policies.make_policy_fn(nav.local_graph, params["local"], deterministic=deterministic)
    action, ps = fn(policies.init_policy_state(), obs, key)
    return action, new.replace(local_obs=obs, local_action=action, local_logp=ps.logp,
                               local_value=ps.value)

  return policy


def local_value(nav: Navigator, params: dict, nstate: NavigatorState,
                observation: Observation) -> jax.Array:
  """[] float32 the local critic's value of the current observation (bootstrap).

  At a window's end since_goal is goal_every, a time the policy never acts at (it sees
  0 .. goal_every - 1): the critic is asked at goal_every - 1, the nearest time it was
  trained on, not at an embedding no sample ever reached.
  """
  plan = planner_lib.advance(nstate.plan, observation.pose, nav.map_size, nav.cfg.planner)
  time = jnp.minimum(nstate.since_goal, nav.cfg.goal_every - 1)
  obs = policies.local_policy_input(observation.sensors["rgb"], observation.sensors["depth"],
                                    local_goal_polar(plan, observation.pose),
                                    time, nav.cfg.local_policy)
  return _merge(nav.local_graph, params["local"])(obs)[1]


def run_window(agent: rollout.Agent, nav: Navigator, params: dict, state: AgentState,
               map_params: Any, record=None):
  """One navigator window for a batch of agents: `decide`, then goal_every rollout steps
  (`rollout.rollout`; the agent's policy is `make_policy(nav, params)`).

  Args:
    state: AgentStates with a leading [B] axis; map_params: the mapping parameters.
    record: the rollout's per-step record function (None: nothing).

  Returns:
    (state, the decision's global sample {obs, action, logp, value} [B, ...], the per-step
    outputs [B, goal_every, ...] of `record`).
  """
  def decide_one(s: AgentState):
    k_decide, key = jax.random.split(s.key)
    ns = decide(nav, params, s.policy, rollout.observation(s), k_decide)
    return s.replace(policy=ns, key=key)

  state = jax.vmap(decide_one)(state)
  p = state.policy
  sample = dict(obs=p.global_obs, action=p.global_action, logp=p.global_logp,
                value=p.global_value)
  run = rollout.batched(functools.partial(rollout.rollout, agent, steps=nav.cfg.goal_every,
                                          record=record), shared=(1,))
  state, outs = run(state, map_params)
  return state, sample, outs


# ------------------------------------------------------------------------------------------
# Rewards.


def progress_reward(cfg: NavigatorConfig, geodesic: tuple[jax.Array, jax.Array],
                    straight: tuple[jax.Array, jax.Array], collided: jax.Array,
                    reached: jax.Array) -> tuple[jax.Array, jax.Array]:
  """The local reward of one step from its distances (module docstring, 'local').

  Args:
    cfg: the navigator's settings (reach_distance, reach_bonus, collision_penalty).
    geodesic: (d(t), d(t+1)) [] float32 m, the geodesic distances to the local goal before
      and after the step (inf where undefined).
    straight: (e(t), e(t+1)) [] float32 m, the straight-line distances to it (the fallback
      where either geodesic one is inf).
    collided: [] bool the step was blocked.
    reached: [] bool the local goal was already reached in this window.

  Returns:
    (reward [] float32, reached after the step [] bool).
  """
  ok = jnp.isfinite(geodesic[0]) & jnp.isfinite(geodesic[1])
  d0 = jnp.where(ok, geodesic[0], straight[0])
  d1 = jnp.where(ok, geodesic[1], straight[1])
  arrived = (d1 <= cfg.reach_distance) & (d0 > cfg.reach_distance) & ~reached
  reward = d0 - d1 + cfg.reach_bonus * arrived - cfg.collision_penalty * collided
  return reward.astype(jnp.float32), reached | arrived


def local_reward(nav: Navigator, prev: AgentState, new: AgentState,
                 reached: jax.Array | bool = False) -> tuple[jax.Array, jax.Array]:
  """The local policy's reward of the step prev -> new (`progress_reward`).

  reached: the local goal was reached earlier in this window (`RewardState.reached`; the
  hook resets it at a window's first step). Returns (reward [] float32, reached [] bool).
  """
  cfg = nav.cfg
  plan = new.policy.plan   # the plan the action was taken with
  m = nav.map_size
  cells = [_cell(s.maps.pose, m, cfg.planner) for s in (prev, new)]
  geodesic = tuple(planner_lib.geodesic_distance_to(plan.local_field, c, plan.local_origin)
                   for c in cells)
  straight = tuple(cfg.planner.cell_size * jnp.linalg.norm(
      (c - plan.local_goal_cell).astype(jnp.float32)) for c in cells)
  return progress_reward(cfg, geodesic, straight, new.env.collided, jnp.asarray(reached))


def transition(prev: AgentState, new: AgentState, start_pose: jax.Array,
               window_start: jax.Array) -> Transition:
  """The exploration reward's view of the step prev -> new (`rewards.base.Transition`)."""
  e = new.env
  return Transition(action=new.policy.local_action, rgb=e.obs["rgb"], depth=e.obs["depth"],
                    pose=new.maps.pose, explored=e.explored, occupancy=e.scene.occupancy,
                    map_prev=prev.maps.global_map, map=new.maps.global_map,
                    window_start=window_start, start_pose_world=start_pose)


@struct.dataclass
class RewardState:
  """The hook's memory: the exploration reward's state, the episode's true start pose
  (the map frame's origin, for ground-truth rewards only; the policies never read it) and
  whether the window's local goal was reached (the bonus is paid once per window)."""
  inner: Any
  start_pose: jax.Array
  reached: jax.Array = False


def make_reward_hook(nav: Navigator, reward: Reward, reward_params: Any, map_cfg
                     ) -> AgentReward:
  """The `rollout.AgentReward` giving 'exploration', 'local' and the reward's metrics."""
  def window(state: AgentState):
    pose = state.maps.pose
    pose = jnp.where(jnp.isfinite(pose), pose, 0.0)   # as register_local_map does
    return registration.window_start(pose, map_cfg.local, map_cfg.global_)

  def first(state: AgentState) -> Transition:
    return transition(state, state, state.env.pose, window(state))

  def init(key, state):
    return RewardState(reward.init(reward_params, key, first(state)), state.env.pose,
                       jnp.bool_(False))

  def step(rstate: RewardState, prev: AgentState, new: AgentState):
    r, inner, metrics = reward.step(reward_params, rstate.inner,
                                    transition(prev, new, rstate.start_pose, window(new)))
    # since_goal is 1 after a window's first step (`make_policy` counts the step).
    before = rstate.reached & (new.policy.since_goal > 1)
    local, reached = local_reward(nav, prev, new, before)
    terms = {"exploration": r.astype(jnp.float32), "local": local,
             **{f"reward/{k}": v.astype(jnp.float32) for k, v in metrics.items()}}
    return rstate.replace(inner=inner, reached=reached), terms

  def reset(rstate: RewardState, state: AgentState):
    return RewardState(reward.reset(reward_params, rstate.inner, first(state)), state.env.pose,
                       jnp.bool_(False))

  return AgentReward(init=init, step=step, reset=reset)
