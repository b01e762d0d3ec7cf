"""MJCF for the LoCoBot-like robot, and MuJoCo models of whole apartments.

Two models are built here:
  * `robot_xml(config)`: the MJX template. It has the robot and `num_contact_slots` collision
    capsules whose pose and size are rewritten every env step with the obstacle sides nearest
    the robot
    (a per-env broad phase; DESIGN.md: "contact pairs pruned"), so every apartment shares one
    compiled program and MJX evaluates only a handful of sphere-box pairs per substep.
  * `apartment_xml(scene, ...)`: one apartment's full geometry as static world geoms (all
    render boxes and cylinders, floor and ceiling, all obstacles as collision boxes) plus the
    same robot and camera: the reference for `mj_ray` tests and the MuJoCo C peers
    (`mujoco.rollout`, `mujoco.Renderer`) in the benchmarks.

Robot: a Kobuki-like differential-drive base on three joints (slide x, slide y, hinge yaw:
the base moves on the floor plane; z, roll and pitch are fixed). Its bumper is a sphere of the
base radius whose centre is at bumper height; obstacles are prisms from the floor to 2 m, so the
sphere meets any obstacle whose footprint it reaches. Drive is by velocity servos on a site at
the base: forward speed and yaw rate in the robot frame (the wheel-speed pair maps to these
two by the differential-drive kinematics), and a lateral servo at zero speed that stands for
the wheels' side grip; contacts can overpower it, which is what lets the base slide along walls.
"""
from __future__ import annotations

import numpy as np

from jaxplore.scenes import types

OBSTACLE_HALF_HEIGHT = 1.0  # collision prisms span z in [0, 2] m
CONTACT_MARGIN = 0.0  # m
# Contacts are stiff for the 50 ms step (refsafe off lets solref go below 2 x timestep), where
# MuJoCo's safe default (timeconst 0.1 s) let the bumper sink 12 cm (measured). A contact acts
# only from the step after it is detected, so a drive substep can still end inside: pressing
# into a wall at the saturated servo command, single substeps end up to 6.6 cm in, and the
# settle substeps (env._drive) push the base out, so every action ends outside the wall (5 mm
# off it; measured, issue 17). What they cannot undo is a squeeze: between two obstacles closer
# than the robot's width the opposite contacts cancel and it stays 2-8 cm inside both, which is
# why apartments leave no such gaps (scenes/furnish.py) and the fuzz (sim/fuzz.py) checks
# every action's end state.


def _robot_body(radius: float, bumper_height: float, camera_height: float, fovy_deg: float,
                mass: float) -> str:
  # The camera looks along the body's +x with image up = +z (MuJoCo cameras look down -z).
  return f"""
    <body name="base" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 {bumper_height}" mass="{mass}" diaginertia="0.08 0.08 0.08"/>
      <geom name="bumper" type="sphere" size="{radius}" pos="0 0 {bumper_height}"
            contype="0" conaffinity="1" rgba="0.15 0.15 0.15 1"/>
      <site name="base" pos="0 0 0"/>
      <camera name="rgbd" pos="0 0 {camera_height}" xyaxes="0 -1 0 0 0 1" fovy="{fovy_deg}"/>
    </body>"""


def _actuators(drive_gain: float, turn_gain: float) -> str:
  return f"""
  <actuator>
    <velocity name="drive" site="base" gear="1 0 0 0 0 0" kv="{drive_gain}"/>
    <velocity name="grip" site="base" gear="0 1 0 0 0 0" kv="{drive_gain}"/>
    <velocity name="turn" site="base" gear="0 0 0 0 0 1" kv="{turn_gain}"/>
  </actuator>"""


def _option(timestep: float, solver_iterations: int) -> str:
  return f"""
  <option timestep="{timestep}" integrator="implicitfast" iterations="{solver_iterations}"
          ls_iterations="{solver_iterations}" gravity="0 0 0">
    <flag warmstart="disable" refsafe="disable"/>
  </option>
  <default>
    <geom condim="1" margin="{CONTACT_MARGIN}" solref="0.02 1" solimp="0.95 0.95 0.001"/>
  </default>
  <asset><material name="plain" rgba="1 1 1 1"/></asset>"""


def robot_xml(num_contact_slots: int, *, radius: float, bumper_height: float,
              camera_height: float, fovy_deg: float, mass: float, timestep: float,
              solver_iterations: int, drive_gain: float, turn_gain: float) -> str:
  """The MJX template: robot + `num_contact_slots` parked collision capsules (contype 1)."""
  slots = "\n".join(
      f'    <geom name="contact{i}" type="capsule" size="0.01 0.01" pos="0 0 {types.PARK_Z}" '
      f'contype="1" conaffinity="0" material="plain"/>' for i in range(num_contact_slots))
  return f"""<mujoco model="locobot_mjx">{_option(timestep, solver_iterations)}
  <worldbody>
{slots}{_robot_body(radius, bumper_height, camera_height, fovy_deg, mass)}
  </worldbody>{_actuators(drive_gain, turn_gain)}
</mujoco>"""


def _quat_z(yaw: float) -> str:
  return f"{np.cos(yaw / 2):.7f} 0 0 {np.sin(yaw / 2):.7f}"


def apartment_xml(scene: types.Scene, *, render_geoms: bool = True, collision_geoms: bool = True,
                  robot: dict | None = None, offscreen_size: tuple[int, int] = (128, 128),
                  all_obstacle_slots: bool = False) -> str:
  """One apartment (no batch axis) as MJCF.

  Render geoms are in group 0 and collide with nothing; collision prisms are in group 3 and
  invisible; the geom *names* encode the slot (`box{i}`, `cyl{i}`, `obstacle{i}`) so ray hits
  can be mapped back to slots. `robot` holds the `robot_xml` keyword arguments (without
  num_contact_slots) to add the robot, its camera and actuators. `all_obstacle_slots` keeps
  parked obstacle slots too (as tiny boxes far below the floor), so every apartment of a
  family gets a model of the same size, as `mujoco.rollout` needs for a list of models.
  """
  geoms = ['    <geom name="floor" type="plane" size="200 200 0.1" material="plain" '
           'contype="0" conaffinity="0" rgba="0.62 0.52 0.40 1"/>',
           f'    <geom name="ceiling" type="box" size="200 200 0.05" pos="0 0 '
           f'{float(scene.ceiling_height) + 0.05}" contype="0" conaffinity="0" '
           'rgba="0.93 0.93 0.9 1"/>']
  if render_geoms:
    for i in np.flatnonzero(np.asarray(scene.box_category) > 0):
      c, h, rgb = scene.box_center[i], scene.box_half[i], scene.box_rgb[i]
      geoms.append(f'    <geom name="box{i}" type="box" pos="{c[0]} {c[1]} {c[2]}" '
                   f'size="{h[0]} {h[1]} {h[2]}" quat="{_quat_z(float(scene.box_yaw[i]))}" '
                   f'rgba="{rgb[0]} {rgb[1]} {rgb[2]} 1" contype="0" conaffinity="0"/>')
    for i in np.flatnonzero(np.asarray(scene.cyl_category) > 0):
      c, rgb = scene.cyl_center[i], scene.cyl_rgb[i]
      geoms.append(f'    <geom name="cyl{i}" type="cylinder" pos="{c[0]} {c[1]} {c[2]}" '
                   f'size="{scene.cyl_radius[i]} {scene.cyl_half_height[i]}" '
                   f'rgba="{rgb[0]} {rgb[1]} {rgb[2]} 1" contype="0" conaffinity="0"/>')
  if collision_geoms:
    used = np.asarray(scene.obstacle_half)[:, 0] > 0
    for i in (range(len(used)) if all_obstacle_slots else np.flatnonzero(used)):
      c, h = scene.obstacle_center[i], scene.obstacle_half[i]
      z = OBSTACLE_HALF_HEIGHT if used[i] else types.PARK_Z
      h = h if used[i] else (0.01, 0.01)
      geoms.append(f'    <geom name="obstacle{i}" type="box" group="3" rgba="0 0 0 0" '
                   f'pos="{c[0]} {c[1]} {z}" '
                   f'size="{h[0]} {h[1]} {OBSTACLE_HALF_HEIGHT}" '
                   f'quat="{_quat_z(float(scene.obstacle_yaw[i]))}" contype="1" conaffinity="0"/>')
  body = actuators = ""
  option = _option(0.05, 4)
  if robot is not None:
    option = _option(robot["timestep"], robot["solver_iterations"])
    body = _robot_body(robot["radius"], robot["bumper_height"], robot["camera_height"],
                       robot["fovy_deg"], robot["mass"])
    actuators = _actuators(robot["drive_gain"], robot["turn_gain"])
  w, h = offscreen_size
  return f"""<mujoco model="apartment">{option}
  <visual><global offwidth="{w}" offheight="{h}"/><map znear="0.01" zfar="50"/></visual>
  <worldbody>
    <light directional="true" dir="-0.45 -0.3 -0.84" diffuse="0.6 0.6 0.6" ambient="0.4 0.4 0.4"/>
{chr(10).join(geoms)}{body}
  </worldbody>{actuators}
</mujoco>"""
