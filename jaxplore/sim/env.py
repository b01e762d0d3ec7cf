"""The LoCoBot exploration env: MJX physics + the JAX renderer + ground truth, for ONE robot.

Brax/Playground style: `env.reset(key, scene) -> State`, `env.step(state, action) -> State`,
pure and jittable, written for one robot and batched by `jax.vmap` (see wrappers.py).

Actions (int32): 0 = forward 0.25 m, 1 = turn left 10 deg, 2 = turn right 10 deg. Each is
executed as wheel commands over `substeps` MJX physics steps, so collisions, sliding along
walls and getting stuck happen physically. Out-of-range rule: any other value is a no-op (the
robot's wheels stay still for the step's duration; the step counts and `invalid_action` is
set) — never an error inside jit, never silently remapped to a motion.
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
from jaxplore.sim import ground_truth, mjcf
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
    for f in dataclasses.fields(self):
      if getattr(self, f.name) < 0:
        raise ValueError(f"noise.{f.name}={getattr(self, f.name)} must be >= 0")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Robot, sensor and physics settings. Invalid values fail here, naming the setting."""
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

  def __post_init__(self):
    checks = {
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
    }
    for name, ok in checks.items():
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
    step: [] int32 steps since reset. collided: [] bool this step hit something.
    collisions: [] int32 count. path_length: [] float32 metres travelled.
    invalid_action: [] bool the last action was out of range (executed as a no-op).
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


def _contacts(data: mjx.Data):
  return data._impl.contact if hasattr(data, "_impl") and hasattr(data._impl, "contact") \
      else data.contact


EDGE_RADIUS = 0.02  # m; radius of the capsules that stand for obstacle edges


def obstacle_edges(scene: types.Scene):
  """Every obstacle rectangle's 4 sides as capsule axes: (start [4NO, 2], end [4NO, 2], r [4NO]).

  A side is a capsule of radius r whose axis is inset by r from the rectangle's boundary, so
  its surface is the side itself (corners rounded by r). MJX collides a sphere with a capsule
  analytically; its sphere-box path goes through a generic convex routine that we measured
  missing corner contacts (the bumper sank 6.5 cm into furniture corners), so edges it is.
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
    # A bumper within 1 cm of (or into) an obstacle counts as touching it.
    self._touch = 0.01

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

  def _drive(self, model, data, start_pose, target_delta):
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

    def substep(i, carry):
      data, contact = carry
      pose = data.qpos[:3]
      remaining_time = (cfg.substeps - i) * dt
      to_go = geometry.relative(pose, target)
      v = jnp.clip(to_go[0] / remaining_time, -v_max, v_max)
      w = jnp.clip(to_go[2] / remaining_time, -w_max, w_max)
      data = data.replace(ctrl=jnp.stack([v, 0.0, w]))
      data = mjx.step(model, data)
      # A stiff contact resolving a deep overlap can fling the base; no Kobuki moves faster
      # than this, and a flung base could tunnel through an obstacle outside the slots.
      data = data.replace(qvel=jnp.clip(data.qvel, -speed_limit, speed_limit))
      contact = contact | jnp.any(_contacts(data).dist < self._touch)
      return data, contact

    carry = jax.lax.fori_loop(0, cfg.substeps, substep, (data, jnp.bool_(False)))

    # MuJoCo detects contacts at the start of a step, so the last drive substep may end up to
    # one substep's travel (v_max * dt) inside an obstacle. The wheels stop for
    # `settle_substeps` more steps and the contacts push the base back out.
    def settle(i, carry):
      data, contact = carry
      data = mjx.step(model, data.replace(ctrl=jnp.zeros(3)))
      data = data.replace(qvel=jnp.clip(data.qvel, -speed_limit, speed_limit))
      return data, contact | jnp.any(_contacts(data).dist < self._touch)

    data, contact = carry
    carry = (data.replace(qvel=jnp.zeros_like(data.qvel)), contact)  # the wheels brake
    return jax.lax.fori_loop(0, cfg.settle_substeps, settle, carry)

  # -- sensing ------------------------------------------------------------------------------
  def _observe(self, scene, pose, explored):
    cfg = self.config
    obs = render(scene, pose, cfg.camera)
    explored = ground_truth.update_explored(explored, obs["depth"], pose, cfg.camera,
                                            cfg.explore_stride)
    visible = ground_truth.instance_fractions(obs["instance"], scene.instance_category.shape[0])
    return obs, explored, visible

  def start(self, key: jax.Array, scene: types.Scene, obs_like: dict | None = None) -> State:
    """A new episode's state before observing: robot at a start pose chosen by `key`."""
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
    valid = (action >= 0) & (action < NUM_ACTIONS)
    row = jnp.where(valid, action, NUM_ACTIONS)
    return nominal[row] + sigma[row] * jax.random.normal(key, (3,)), valid

  def step(self, state: State, action: jax.Array) -> State:
    """Executes one action and observes; see the module docstring for the action set."""
    return self.observe(self.move(state, action))

  def move(self, state: State, action: jax.Array) -> State:
    """Physics and odometry of one action; `obs` is left stale until `observe`."""
    n = self.config.noise
    key, k_act, k_sense = jax.random.split(state.key, 3)
    action = jnp.asarray(action, jnp.int32)
    target_delta, valid = self._commanded_motion(action, k_act)
    model = self._model_with_obstacles(state.scene, state.pose[:2])
    data = state.data.replace(qvel=jnp.zeros_like(state.data.qvel))
    data, contact = self._drive(model, data, state.pose, target_delta)
    pose = jnp.stack([data.qpos[0], data.qpos[1], geometry.wrap_angle(data.qpos[2])])
    data = data.replace(qpos=pose, qvel=jnp.zeros_like(data.qvel))
    # Odometry integrates the true per-step motion plus sensor noise (it drifts).
    true_delta = geometry.relative(state.pose, pose)
    sense_sigma = n.scale * jnp.array([n.sensor_xy, n.sensor_xy, math.radians(n.sensor_yaw)])
    odometry = geometry.compose(state.odometry, true_delta + sense_sigma * jax.random.normal(k_sense, (3,)))
    # A forward step that covered under half its commanded distance was blocked.
    blocked = (action == FORWARD) & (true_delta[0] < 0.5 * target_delta[0])
    collided = contact | blocked
    return state.replace(
        data=data, pose=pose, odometry=odometry, step=state.step + 1, collided=collided,
        collisions=state.collisions + collided.astype(jnp.int32),
        path_length=state.path_length + jnp.linalg.norm(true_delta[:2]),
        invalid_action=~valid, key=key, done=jnp.bool_(False), truncation=jnp.bool_(False))
