"""The LoCoBot exploration env: MJX physics + the JAX renderer + ground truth, for ONE robot.

Brax/Playground style: `env.reset(key, scene) -> State`, `env.step(state, action) -> State`,
pure and jittable, written for one robot and batched by `jax.vmap` (see wrappers.py).

Actions (integers): 0 = forward 0.25 m, 1 = turn left 10 deg, 2 = turn right 10 deg. Each
is executed as wheel commands over `substeps` MJX physics steps, so collisions, sliding along
walls and getting stuck happen physically. The action rule:
  * only an integer-dtype scalar equal to 0, 1 or 2 moves the robot; every other value is a
    no-op (the robot stays exactly where it is, the step counts, `invalid_action` is set,
    `collided` is not; odometry still reads its sensor noise), compared in the action's own
    dtype so an int64 2**33 is out of range rather than wrapped to 0;
  * called outside jit with a concrete action (`env.step(state, 1.7)`), a non-integer dtype
    (float, bool, complex) is refused with a TypeError: it is a caller's bug;
  * inside jit/vmap a non-integer dtype cannot raise, so it is a flagged no-op by rule, whatever
    its value (1.0 included) — never silently remapped to a motion. One case is out of reach:
    under `jax.jit` with x64 off, JAX itself narrows an int64 argument to int32 at the jit
    boundary, silently (2**33 becomes 0), before this rule sees it; pass int32 actions to
    jitted steps (policies do), or step outside jit where the value is judged first.
  * an action that is not a scalar raises ValueError (shapes are static, so in jit too).

Contacts: no action ends with the footprint (a disc of robot_radius) more than 1 cm inside
an obstacle, in scenes that keep the gap contract (scenes/types.py); `sim/fuzz.py` checks it on
every step (tests/sim/test_fuzz.py on CPU, scripts/fuzz_sim.py for the long run).

Collisions: `collided` means the commanded motion was blocked — the executed motion fell short
of the commanded one by more than `EnvConfig.blocked_tolerance_m` along the commanded direction,
or by more than `blocked_tolerance_deg` of the commanded turn — not that the robot is near
something. No-ops never collide. In free space a forward action ends within 2 mm of its target
and a turn within 0.05 deg, far inside the tolerances.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
with contextlib.redirect_stdout(io.StringIO()):
  # MJX prints "Failed to import warp" when its optional Warp backend is not installed;
  # jaxplore uses the JAX backend only.
  from mujoco import mjx

from jaxplore import geometry
from jaxplore.scenes import types
from jaxplore.sim import checks, ground_truth, mjcf
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.render import render

FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2
NUM_ACTIONS = 3


@dataclasses.dataclass(frozen=True)
class NoiseConfig:
  """LoCoBot-like actuation and pose-sensor noise (Gaussian; standard deviations).

  Magnitudes follow the scale of the PyRobot/Habitat LoCoBot ("ILQR") models used by ANS,
  OccAnt and the paper: centimetres and about a degree per action. `scale` multiplies all of
  them (0 = noise-free, 1 = the defaults), as Habitat's noise multiplier does.

  Actuation (applied to the commanded motion, robot frame, before physics executes it):
    forward_along / forward_lateral (m), forward_yaw (deg) for the forward action;
    turn_along / turn_lateral (m), turn_yaw (deg) for the turns.
  Pose sensor (odometry reading w'_t, integrated per step from the true motion):
    sensor_xy (m) and sensor_yaw (deg) per step.
  """
  scale: float = 1.0
  forward_along: float = 0.02
  forward_lateral: float = 0.01
  forward_yaw: float = 1.0
  turn_along: float = 0.005
  turn_lateral: float = 0.005
  turn_yaw: float = 1.5
  sensor_xy: float = 0.01
  sensor_yaw: float = 0.5

  def __post_init__(self):
    checks.finite_numbers(self, "noise")
    for f in dataclasses.fields(self):
      if getattr(self, f.name) < 0:
        raise ValueError(f"noise.{f.name}={getattr(self, f.name)} must be >= 0")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Robot, sensor and physics settings. Invalid values fail here, naming the setting
  (NaN and inf included)."""
  camera: CameraConfig = CameraConfig()
  noise: NoiseConfig = NoiseConfig()
  robot_radius: float = 0.18       # Kobuki base radius, m
  bumper_height: float = 0.3       # bumper sphere centre height, m
  mass: float = 4.0                # kg
  forward_step: float = 0.25       # m per forward action
  turn_step_deg: float = 10.0      # degrees per turn action
  substeps: int = 6                # MJX steps per action, wheels driving
  settle_substeps: int = 2         # MJX steps per action, wheels stopped (see _drive)
  timestep: float = 0.05           # s per MJX step; an action lasts substeps * timestep
  max_speed_factor: float = 2.0    # servo command limit, x the nominal speed
  num_contact_slots: int = 24      # nearest obstacle sides written into the MJX model per step
  solver_iterations: int = 4
  drive_gain: float = 400.0        # velocity-servo gain (N per m/s)
  turn_gain: float = 20.0          # velocity-servo gain (N m per rad/s)
  explore_stride: int = 2          # pixel stride of the ground-truth explored-area update
  relevant_fraction: float = 0.10  # the paper's "relevant object": >= 10 % of the image
  blocked_tolerance_m: float = 0.02   # `collided` if a step falls this far short (8 % of a step)
  blocked_tolerance_deg: float = 1.0  # ... or this far short of its commanded turn

  def __post_init__(self):
    if not isinstance(self.camera, CameraConfig):
      raise TypeError(f"EnvConfig.camera must be a CameraConfig, got {type(self.camera).__name__}")
    if not isinstance(self.noise, NoiseConfig):
      raise TypeError(f"EnvConfig.noise must be a NoiseConfig, got {type(self.noise).__name__}")
    checks.finite_numbers(self, "EnvConfig")
    ranges = {
        "robot_radius": 0.05 <= self.robot_radius <= 0.5,
        "bumper_height": 0.0 < self.bumper_height < 2.0,
        "mass": self.mass > 0,
        "forward_step": 0.0 < self.forward_step <= 1.0,
        "turn_step_deg": 0.0 < self.turn_step_deg <= 90.0,
        "substeps": 1 <= self.substeps <= 100,
        "settle_substeps": 0 <= self.settle_substeps <= 100,
        "timestep": 0.001 <= self.timestep <= 0.2,
        "max_speed_factor": self.max_speed_factor >= 1.0,
        "num_contact_slots": 1 <= self.num_contact_slots <= 64,
        "solver_iterations": 1 <= self.solver_iterations <= 50,
        "explore_stride": 1 <= self.explore_stride <= 16,
        "relevant_fraction": 0.0 < self.relevant_fraction <= 1.0,
        "drive_gain": self.drive_gain > 0,
        "turn_gain": self.turn_gain > 0,
        "blocked_tolerance_m": 0.0 < self.blocked_tolerance_m < self.forward_step,
        "blocked_tolerance_deg": 0.0 < self.blocked_tolerance_deg < self.turn_step_deg,
    }
    for name, ok in ranges.items():
      if not ok:
        raise ValueError(f"EnvConfig.{name}={getattr(self, name)!r} is out of range; see the "
                         "EnvConfig docstring for valid values")
    if self.forward_step / (self.substeps * self.timestep) * self.max_speed_factor > 3.0:
      raise ValueError("forward_step / (substeps * timestep) exceeds 1.5 m/s: raise substeps or "
                       "timestep so a forward action is physically plausible")

  @property
  def action_seconds(self) -> float:
    return self.substeps * self.timestep

  def robot_kwargs(self) -> dict:
    return dict(radius=self.robot_radius, bumper_height=self.bumper_height,
                camera_height=self.camera.height, fovy_deg=self.camera.vfov_deg, mass=self.mass,
                timestep=self.timestep, solver_iterations=self.solver_iterations,
                drive_gain=self.drive_gain, turn_gain=self.turn_gain)


@struct.dataclass
class State:
  """One robot's env state (add a leading [B] axis under vmap), Brax-shaped.

  Attributes:
    scene: the apartment (static during an episode).
    data: mjx.Data of the robot (qpos = x, y, yaw).
    pose: [3] float32 true pose (x m, y m, yaw rad in [-pi, pi)) — for supervision/metrics.
    odometry: [3] float32 noisy pose-sensor reading w'_t (the pose estimator's input).
    obs: dict(rgb [H,W,3] uint8, depth [H,W] float32 m, category/instance [H,W] int32).
    explored: [G, G] bool ground-truth explored map: cells seen by the true depth so far.
    visible_fraction: [NI] float32 pixel-area fraction of each instance in the current frame.
    reward: [] float32 the env's own reward of the last step: the ground-truth area newly
      seen (m², the coverage reward); 0 on an episode's first frame. Agents with another
      reward compute it from their own state (`jaxplore.rewards`).
    done: [] bool the last step ended the episode (terminated or truncated). The bare env
      never ends one; `wrappers.EpisodeLimit` does.
    truncation: [] bool the episode was ended by the time limit, not by a terminal state
      (bootstrap the value there; exploration has no terminal states).
    metrics: dict of [] float32 per-step scalars ('area_seen_m2').
    info: dict of wrapper bookkeeping ('episodes' [] int32 under `EpisodeLimit`).
    step: [] int32 steps since reset.
    collided: [] bool the last action's motion was blocked (module docstring); never on a no-op.
    collisions: [] int32 count of collided steps. path_length: [] float32 metres travelled.
    invalid_action: [] bool the last action was not 0, 1 or 2 of an integer dtype (executed
      as a no-op; module docstring).
    key: PRNG key for noise.
  """
  scene: types.Scene
  data: mjx.Data
  pose: jax.Array
  odometry: jax.Array
  obs: dict
  explored: jax.Array
  visible_fraction: jax.Array
  step: jax.Array
  collided: jax.Array
  collisions: jax.Array
  path_length: jax.Array
  invalid_action: jax.Array
  key: jax.Array
  reward: jax.Array
  done: jax.Array
  truncation: jax.Array
  metrics: dict
  info: dict


# m; radius of the capsules that stand for obstacle edges. A rectangle's corner becomes a
# quarter circle of this radius, so the bumper can reach r (sqrt 2 - 1) inside the exact corner:
# 0.8 mm here (0.02 m gave 8.3 mm, most of the 1 cm penetration budget; issue 17).
EDGE_RADIUS = 0.002


def obstacle_edges(scene: types.Scene):
  """Every obstacle rectangle's 4 sides as capsule axes: (start [4NO, 2], end [4NO, 2], r [4NO]).

  A side is a capsule of radius r whose axis is inset by r from the rectangle's boundary, so
  its surface is the side itself (corners rounded by r, see EDGE_RADIUS). MJX collides a
  sphere with a capsule analytically; its sphere-box path goes through a generic convex
  routine that we measured missing corner contacts (the bumper sank 6.5 cm into furniture
  corners), so edges it is.
  """
  half = scene.obstacle_half
  r = jnp.minimum(EDGE_RADIUS, jnp.min(half, axis=-1))                  # [NO]
  a, b = half[:, 0] - r, half[:, 1] - r
  # Local corners of the inset rectangle, counter-clockwise.
  corners = jnp.stack([jnp.stack([a, -b], -1), jnp.stack([a, b], -1),
                       jnp.stack([-a, b], -1), jnp.stack([-a, -b], -1)], 1)   # [NO, 4, 2]
  c, s_ = jnp.cos(scene.obstacle_yaw)[:, None], jnp.sin(scene.obstacle_yaw)[:, None]
  world = jnp.stack([c * corners[..., 0] - s_ * corners[..., 1],
                     s_ * corners[..., 0] + c * corners[..., 1]], -1) + scene.obstacle_center[:, None]
  start = world.reshape(-1, 2)
  end = jnp.roll(world, -1, axis=1).reshape(-1, 2)
  radius = jnp.where(half[:, 0] > 0, r, 0.0)
  return start, end, jnp.repeat(radius, 4)


def nearest_edges(scene: types.Scene, xy: jax.Array, k: int):
  """The k obstacle sides nearest to xy: (start [k, 2], end [k, 2], radius [k])."""
  start, end, radius = obstacle_edges(scene)
  seg = end - start
  t = jnp.clip(jnp.sum((xy - start) * seg, -1) / jnp.maximum(jnp.sum(seg * seg, -1), 1e-12), 0, 1)
  dist = jnp.linalg.norm(start + t[:, None] * seg - xy, axis=-1) - radius
  dist = jnp.where(radius > 0, dist, jnp.inf)
  _, index = jax.lax.top_k(-dist, k)
  return start[index], end[index], radius[index]


def action_row(action, where: str = "action") -> tuple[jax.Array, jax.Array]:
  """The action rule (module docstring): (row [] int32, valid [] bool).

  row indexes the motion table (0 forward, 1 left, 2 right, NUM_ACTIONS the no-op); valid is
  False exactly when the action is a no-op. A concrete action (outside jit) is checked before
  any conversion, so nothing is wrapped or rounded into a motion; a non-integer dtype there
  raises TypeError. A traced action is compared in its own dtype; a non-integer one is a
  no-op. A non-scalar raises ValueError in both cases.
  """
  if isinstance(action, jax.core.Tracer):
    checks.shape(action, (), "action", where)
    if not jnp.issubdtype(action.dtype, jnp.integer):
      return jnp.int32(NUM_ACTIONS), jnp.bool_(False)
    valid = (action >= 0) & (action < NUM_ACTIONS)
    return jnp.where(valid, action, NUM_ACTIONS).astype(jnp.int32), valid
  value = np.asarray(action) if not isinstance(action, int) else action
  checks.shape(value, (), "action", where)
  if isinstance(value, np.ndarray):
    if not np.issubdtype(value.dtype, np.integer):
      raise TypeError(
          f"{where}: action must be an integer 0 (forward), 1 (turn left) or 2 (turn right), "
          f"got {value.dtype} {value.item()!r}; pass an int (inside jit a non-integer action "
          "is a flagged no-op by rule, see sim/env.py)")
    value = int(value)
  elif isinstance(value, bool):
    raise TypeError(f"{where}: action must be an integer 0, 1 or 2, got the bool {value}")
  valid = 0 <= value < NUM_ACTIONS
  return jnp.int32(value if valid else NUM_ACTIONS), jnp.bool_(valid)


class LocoBotEnv:
  """Exploration env over Scenes of one family (shapes fixed by the family's Capacity)."""

  def __init__(self, config: EnvConfig = EnvConfig()):
    if not isinstance(config, EnvConfig):
      raise TypeError(f"LocoBotEnv expects an EnvConfig, got {type(config).__name__}")
    self.config = config
    xml = mjcf.robot_xml(config.num_contact_slots, **config.robot_kwargs())
    self.mj_model = mujoco.MjModel.from_xml_string(xml)
    self.model = mjx.put_model(self.mj_model)
    self._slot_geoms = np.arange(config.num_contact_slots)
    self._z_slot = mjcf.OBSTACLE_HALF_HEIGHT

  # -- physics ------------------------------------------------------------------------------
  def _model_with_obstacles(self, scene: types.Scene, xy: jax.Array) -> mjx.Model:
    """Writes the obstacle sides nearest `xy` into the template's capsule contact slots."""
    k = self.config.num_contact_slots
    start, end, radius = nearest_edges(scene, xy, k)
    centre = 0.5 * (start + end)
    half_length = 0.5 * jnp.linalg.norm(end - start, axis=-1)
    yaw = jnp.arctan2(end[:, 1] - start[:, 1], end[:, 0] - start[:, 0])
    parked = radius <= 0.0
    z = jnp.where(parked, types.PARK_Z, self.config.bumper_height)
    pos = jnp.concatenate([centre, z[:, None]], -1)
    size = jnp.stack([jnp.maximum(radius, 1e-3), jnp.maximum(half_length, 1e-4),
                      jnp.zeros(k)], -1)
    # Capsule axis (local z) laid horizontal along the side: yaw about z after 90 deg about y.
    h = jnp.sqrt(0.5)
    cy, sy = jnp.cos(yaw / 2), jnp.sin(yaw / 2)
    quat = jnp.stack([cy * h, -sy * h, cy * h, sy * h], -1)
    m = self.model
    rbound = size[:, 0] + size[:, 1]
    geom_aabb = (m.geom_aabb.at[:k, :3].set(0.0)
                 .at[:k, 3:].set(jnp.stack([size[:, 0], size[:, 0], size[:, 0] + size[:, 1]], -1)))
    return m.replace(geom_pos=m.geom_pos.at[:k].set(pos), geom_size=m.geom_size.at[:k].set(size),
                     geom_quat=m.geom_quat.at[:k].set(quat),
                     geom_rbound=m.geom_rbound.at[:k].set(rbound), geom_aabb=geom_aabb)

  def _drive(self, model, data, start_pose, target_delta) -> mjx.Data:
    """Tracks `target_delta` (robot frame, from `start_pose`) with wheel servos over substeps.

    The commands are those of a differential-drive base: forward speed and yaw rate (the two
    wheel speeds), each set so the remaining motion finishes at the end of the action and
    clipped to max_speed_factor x nominal. Contacts, not the controller, decide what happens.
    """
    cfg = self.config
    dt = cfg.timestep
    v_max = cfg.max_speed_factor * cfg.forward_step / cfg.action_seconds
    w_max = cfg.max_speed_factor * math.radians(cfg.turn_step_deg) / cfg.action_seconds
    target = geometry.compose(start_pose, target_delta)
    speed_limit = jnp.array([1.5 * v_max, 1.5 * v_max, 1.5 * w_max])

    def substep(i, data):
      pose = data.qpos[:3]
      remaining_time = (cfg.substeps - i) * dt
      to_go = geometry.relative(pose, target)
      v = jnp.clip(to_go[0] / remaining_time, -v_max, v_max)
      w = jnp.clip(to_go[2] / remaining_time, -w_max, w_max)
      data = data.replace(ctrl=jnp.stack([v, 0.0, w]))
      data = mjx.step(model, data)
      # A stiff contact resolving a deep overlap can fling the base; no Kobuki moves faster
      # than this, and a flung base could tunnel through an obstacle outside the slots.
      return data.replace(qvel=jnp.clip(data.qvel, -speed_limit, speed_limit))

    data = jax.lax.fori_loop(0, cfg.substeps, substep, data)

    # MuJoCo detects contacts at the start of a step, so the last drive substep may end up to
    # one substep's travel (v_max * dt) inside an obstacle. The wheels stop for
    # `settle_substeps` more steps and the contacts push the base back out.
    def settle(i, data):
      data = mjx.step(model, data.replace(ctrl=jnp.zeros(3)))
      return data.replace(qvel=jnp.clip(data.qvel, -speed_limit, speed_limit))

    data = data.replace(qvel=jnp.zeros_like(data.qvel))  # the wheels brake
    return jax.lax.fori_loop(0, cfg.settle_substeps, settle, data)

  # -- sensing ------------------------------------------------------------------------------
  def _observe(self, scene, pose, explored):
    cfg = self.config
    obs = render(scene, pose, cfg.camera)
    explored = ground_truth.update_explored(explored, obs["depth"], pose, cfg.camera,
                                            cfg.explore_stride)
    visible = ground_truth.instance_fractions(obs["instance"], scene.instance_category.shape[0])
    return obs, explored, visible

  def start(self, key: jax.Array, scene: types.Scene, obs_like: dict | None = None) -> State:
    """A new episode's state before observing: robot at a start pose chosen by `key`.

    `scene` is ONE apartment (checks.scene: a batch raises, pointing at Batched / vmap).
    """
    checks.scene(scene, "LocoBotEnv.start/reset")
    key, pick = jax.random.split(key)
    index = jax.random.randint(pick, (), 0, scene.start_pose.shape[0])
    pose = jnp.asarray(scene.start_pose)[index].astype(jnp.float32)
    data = mjx.make_data(self.model).replace(qpos=pose)
    grid = scene.occupancy.shape[-1]
    if obs_like is None:
      obs_like = jax.eval_shape(functools.partial(render, camera=self.config.camera), scene, pose)
    obs = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), obs_like)
    zero = jnp.float32(0.0)
    return State(scene=scene, data=data, pose=pose, odometry=pose, obs=obs,
                 explored=jnp.zeros((grid, grid), bool),
                 visible_fraction=jnp.zeros(scene.instance_category.shape[0], jnp.float32),
                 step=jnp.int32(0), collided=jnp.bool_(False), collisions=jnp.int32(0),
                 path_length=zero, invalid_action=jnp.bool_(False), key=key,
                 reward=zero, done=jnp.bool_(False), truncation=jnp.bool_(False),
                 metrics={"area_seen_m2": zero}, info={})

  def observe(self, state: State) -> State:
    """Renders the current pose; updates the ground-truth explored map, visibility, reward.

    The reward is the area the new frame adds to the explored map (m²); a frame at step 0
    (a new episode's first) rewards nothing: no action led to it.
    """
    obs, explored, visible = self._observe(state.scene, state.pose, state.explored)
    area = ground_truth.area_seen(explored, state.scene.occupancy)
    gain = area - state.metrics["area_seen_m2"]
    return state.replace(obs=obs, explored=explored, visible_fraction=visible,
                         reward=jnp.where(state.step > 0, gain, 0.0).astype(jnp.float32),
                         metrics={**state.metrics, "area_seen_m2": area})

  def reset(self, key: jax.Array, scene: types.Scene) -> State:
    """Places the robot at one of the scene's start poses (chosen by `key`) and observes."""
    return self.observe(self.start(key, scene))

  def _commanded_motion(self, action, key):
    """Noisy target motion (dx, dy, dyaw) in the robot frame for one action."""
    cfg, n = self.config, self.config.noise
    turn = math.radians(cfg.turn_step_deg)
    nominal = jnp.array([[cfg.forward_step, 0.0, 0.0], [0.0, 0.0, turn], [0.0, 0.0, -turn],
                         [0.0, 0.0, 0.0]], jnp.float32)
    sigma = n.scale * jnp.array(
        [[n.forward_along, n.forward_lateral, math.radians(n.forward_yaw)],
         [n.turn_along, n.turn_lateral, math.radians(n.turn_yaw)],
         [n.turn_along, n.turn_lateral, math.radians(n.turn_yaw)],
         [0.0, 0.0, 0.0]], jnp.float32)
    row, valid = action_row(action, "LocoBotEnv.step/move")
    return nominal[row] + sigma[row] * jax.random.normal(key, (3,)), valid

  def step(self, state: State, action: jax.Array) -> State:
    """Executes one action and observes; see the module docstring for the action set."""
    return self.observe(self.move(state, action))

  def move(self, state: State, action) -> State:
    """Physics and odometry of one action; `obs` is left stale until `observe`.

    `action`: a scalar; the action rule (module docstring) decides whether it moves the robot.
    """
    cfg, n = self.config, self.config.noise
    checks.scene(state.scene, "LocoBotEnv.step/move (state.scene)")
    key, k_act, k_sense = jax.random.split(state.key, 3)
    target_delta, valid = self._commanded_motion(action, k_act)
    model = self._model_with_obstacles(state.scene, state.pose[:2])
    data = state.data.replace(qvel=jnp.zeros_like(state.data.qvel))
    data = self._drive(model, data, state.pose, target_delta)
    pose = jnp.stack([data.qpos[0], data.qpos[1], geometry.wrap_angle(data.qpos[2])])
    data = data.replace(qpos=pose, qvel=jnp.zeros_like(data.qvel))
    # A no-op leaves the robot exactly where it was (physics ran for vmap's sake; a contact
    # would otherwise nudge a robot resting against something).
    data = jax.tree.map(lambda new, old: jnp.where(valid, new, old), data, state.data)
    pose = jnp.where(valid, pose, state.pose)
    # Odometry integrates the true per-step motion plus sensor noise (it drifts).
    true_delta = geometry.relative(state.pose, pose)
    sense_sigma = n.scale * jnp.array([n.sensor_xy, n.sensor_xy, math.radians(n.sensor_yaw)])
    odometry = geometry.compose(state.odometry, true_delta + sense_sigma * jax.random.normal(k_sense, (3,)))
    # Blocked: the executed motion fell short of the commanded one (module docstring): the
    # translation along the commanded direction, or the turn in the commanded sense.
    length = jnp.linalg.norm(target_delta[:2])
    progress = jnp.dot(true_delta[:2], target_delta[:2]) / jnp.maximum(length, 1e-9)
    turn_short = jnp.abs(target_delta[2]) - true_delta[2] * jnp.sign(target_delta[2])
    collided = valid & ((length - progress > cfg.blocked_tolerance_m)
                        | (turn_short > math.radians(cfg.blocked_tolerance_deg)))
    return state.replace(
        data=data, pose=pose, odometry=odometry, step=state.step + 1, collided=collided,
        collisions=state.collisions + collided.astype(jnp.int32),
        path_length=state.path_length + jnp.linalg.norm(true_delta[:2]),
        invalid_action=~valid, key=key, done=jnp.bool_(False), truncation=jnp.bool_(False))
