"""A hand-made one-room Scene for sim tests that must not depend on the generator."""
import numpy as np

from jaxplore.scenes import types

CAP = types.Capacity(num_boxes=16, num_cylinders=4, num_obstacles=12, num_instances=8,
                     num_rooms=2, num_starts=2, grid_size=128)


def toy_scene(room=(1.0, 1.0, 5.0, 4.0), ceiling=2.6) -> types.Scene:
  """A 4 m x 3 m room (x0, y0, x1, y1) with 0.1 m walls, a table (box) and a pot (cylinder)."""
  nb, nc, no = CAP.num_boxes, CAP.num_cylinders, CAP.num_obstacles
  box_center = np.zeros((nb, 3), np.float32); box_center[:, 2] = types.PARK_Z
  box_half = np.zeros((nb, 3), np.float32)
  box_yaw = np.zeros(nb, np.float32)
  box_rgb = np.zeros((nb, 3), np.float32)
  box_cat = np.zeros(nb, np.int32); box_inst = np.zeros(nb, np.int32)
  obs_c = np.full((no, 2), -1000.0, np.float32); obs_h = np.zeros((no, 2), np.float32)
  obs_yaw = np.zeros(no, np.float32)
  x0, y0, x1, y1 = room
  t = 0.05
  walls = [((x0 + x1) / 2, y0 - t, (x1 - x0) / 2 + 2 * t, t), ((x0 + x1) / 2, y1 + t, (x1 - x0) / 2 + 2 * t, t),
           (x0 - t, (y0 + y1) / 2, t, (y1 - y0) / 2), (x1 + t, (y0 + y1) / 2, t, (y1 - y0) / 2)]
  for i, (cx, cy, hx, hy) in enumerate(walls):
    box_center[i] = (cx, cy, ceiling / 2); box_half[i] = (hx, hy, ceiling / 2)
    box_rgb[i] = (0.8, 0.8, 0.75); box_cat[i] = types.CATEGORY_WALL
    obs_c[i] = (cx, cy); obs_h[i] = (hx, hy)
  # A rotated table top at (3.5, 2.8), 0.75 m high, instance 1, and a tall cabinet, instance 2.
  box_center[4] = (3.5, 2.8, 0.73); box_half[4] = (0.6, 0.4, 0.02); box_yaw[4] = 0.4
  box_rgb[4] = (0.5, 0.3, 0.1); box_cat[4] = types.FIRST_OBJECT_CATEGORY; box_inst[4] = 1
  obs_c[4] = (3.5, 2.8); obs_h[4] = (0.6, 0.4); obs_yaw[4] = 0.4
  box_center[5] = (1.5, 3.6, 0.9); box_half[5] = (0.4, 0.3, 0.9)
  box_rgb[5] = (0.2, 0.4, 0.7); box_cat[5] = types.FIRST_OBJECT_CATEGORY + 1; box_inst[5] = 2
  obs_c[5] = (1.5, 3.6); obs_h[5] = (0.4, 0.3)
  cyl_center = np.zeros((nc, 3), np.float32); cyl_center[:, 2] = types.PARK_Z
  cyl_radius = np.zeros(nc, np.float32); cyl_hh = np.zeros(nc, np.float32)
  cyl_rgb = np.zeros((nc, 3), np.float32); cyl_cat = np.zeros(nc, np.int32)
  cyl_inst = np.zeros(nc, np.int32)
  cyl_center[0] = (4.4, 1.5, 0.3); cyl_radius[0] = 0.25; cyl_hh[0] = 0.3
  cyl_rgb[0] = (0.2, 0.6, 0.2); cyl_cat[0] = types.FIRST_OBJECT_CATEGORY + 2; cyl_inst[0] = 3
  obs_c[6] = (4.4, 1.5); obs_h[6] = (0.25, 0.25)
  g = CAP.grid_size
  occ = np.zeros((g, g), np.uint8); room_index = np.full((g, g), -1, np.int8)
  centres = (np.arange(g) + 0.5) * types.CELL_SIZE
  xx, yy = np.meshgrid(centres, centres)
  inside = (xx > x0) & (xx < x1) & (yy > y0) & (yy < y1)
  occ[inside] = types.OCC_FREE; room_index[inside] = 0
  for c, h, yaw in zip(obs_c, obs_h, obs_yaw):
    dx, dy = xx - c[0], yy - c[1]
    lx = np.cos(yaw) * dx + np.sin(yaw) * dy; ly = -np.sin(yaw) * dx + np.cos(yaw) * dy
    occ[(np.abs(lx) <= h[0]) & (np.abs(ly) <= h[1]) & (h[0] > 0)] = types.OCC_OBSTACLE
  inst_cat = np.zeros(CAP.num_instances, np.int32); inst_cat[1:4] = box_cat[4], box_cat[5], cyl_cat[0]
  inst_room = np.full(CAP.num_instances, -1, np.int32); inst_room[1:4] = 0
  return types.Scene(
      box_center=box_center, box_half=box_half, box_yaw=box_yaw, box_rgb=box_rgb,
      box_category=box_cat, box_instance=box_inst, cyl_center=cyl_center, cyl_radius=cyl_radius,
      cyl_half_height=cyl_hh, cyl_rgb=cyl_rgb, cyl_category=cyl_cat, cyl_instance=cyl_inst,
      obstacle_center=obs_c, obstacle_half=obs_h, obstacle_yaw=obs_yaw, occupancy=occ,
      room_index=room_index, room_type=np.array([3, -1], np.int32),
      room_bounds=np.array([room, (0, 0, 0, 0)], np.float32), instance_category=inst_cat,
      instance_room=inst_room, start_pose=np.array([(2.0, 2.0, 0.0), (3.0, 1.8, 1.0)], np.float32),
      num_rooms=np.int32(1), num_instances=np.int32(3),
      free_area=np.float32((occ == types.OCC_FREE).sum() * types.CELL_SIZE**2),
      ceiling_height=np.float32(ceiling))
