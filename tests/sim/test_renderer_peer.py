"""The mujoco.Renderer peer: one GL context per spawned process, its GL strings, and the rule
that a software rasteriser is never reported as the GPU peer (issue 17)."""
import ctypes.util

import pytest

from jaxplore.bench import env as bench_env
from jaxplore.sim import mjcf, mujoco_renderer
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig
from toy_scene import toy_scene

# (GL_VENDOR, GL_RENDERER) strings as drivers report them.
SOFTWARE = [("Mesa/X.org", "llvmpipe (LLVM 15.0.6, 256 bits)"), ("Mesa", "softpipe"),
            ("VMware, Inc.", "llvmpipe (LLVM 12.0.0, 256 bits)"),
            ("Mesa Project", "Software Rasterizer"), ("Brian Paul", "Mesa OffScreen"),
            ("Mesa", "swrast")]
HARDWARE = [("NVIDIA Corporation", "NVIDIA H100 80GB HBM3/PCIe/SSE2"),
            ("NVIDIA Corporation", "NVIDIA H200/PCIe/SSE2"),
            ("Intel", "Mesa Intel(R) UHD Graphics 620 (KBL GT2)"),
            ("AMD", "AMD Radeon RX 6800 (radeonsi, navi21, LLVM 15.0.6)")]


@pytest.mark.parametrize("vendor, renderer", SOFTWARE)
def test_software_renderers_are_recognised(vendor, renderer):
  assert mujoco_renderer.is_software(vendor, renderer)


@pytest.mark.parametrize("vendor, renderer", HARDWARE)
def test_gpu_renderers_are_not_software(vendor, renderer):
  assert not mujoco_renderer.is_software(vendor, renderer)


def _rows(renderer_rate, software):
  mark = ", software renderer" if software else ""
  return [dict(impl="mujoco.rollout x16 threads", mode="physics", family="small", batch=1024,
               steps=10, env_steps_per_s=200_000.0, compile_s=0.0, bytes_per_env=0,
               device="cpu x16"),
          dict(impl=f"mujoco.Renderer x4 processes (egl{mark})", mode="render", family="small",
               batch=4, steps=48, env_steps_per_s=renderer_rate, compile_s=0.0,
               bytes_per_env=0, device="v | r")]


def test_full_step_peer_uses_hardware_rows_only():
  assert bench_env.full_step_peer(_rows(900.0, software=True)) is None
  peer = bench_env.full_step_peer(_rows(800.0, software=False))
  assert peer["env_steps_per_s"] == pytest.approx(1 / (1 / 200_000 + 1 / 800))
  assert peer["mode"] == "full" and set(peer) == set(_rows(1.0, False)[0])  # same CSV columns


GLS = [("egl", "EGL"), ("osmesa", "OSMesa")]


@pytest.mark.parametrize("gl, lib", GLS)
def test_one_context_per_process_reports_its_gl(gl, lib):
  if ctypes.util.find_library(lib) is None:
    pytest.skip(f"no system {lib} library (lib{lib}.so) on this machine: MUJOCO_GL={gl} "
                "cannot make a context")
  scene = toy_scene()
  xml = mjcf.apartment_xml(scene, collision_geoms=False, robot=EnvConfig().robot_kwargs(),
                           offscreen_size=(16, 16))
  r = mujoco_renderer.measure(xml, scene.start_pose[0], 16, 16, frames_per_context=3,
                              contexts=2, gl=gl)
  assert len(set(r["pids"])) == 2 and r["frames"] == 6 and r["gl"] == gl
  assert r["vendor"] and r["renderer"] and r["frames_per_s"] > 0
  assert r["software"] == mujoco_renderer.is_software(r["vendor"], r["renderer"])


def test_bench_row_names_the_gl_and_marks_software():
  if ctypes.util.find_library("EGL") is None:
    pytest.skip("no system EGL library (libEGL.so) on this machine")
  config = EnvConfig(camera=CameraConfig(width=16, rows=16))
  row = bench_env.measure_renderer_peer("small", 2, config, contexts=1, gl="egl")
  vendor, renderer = row["device"].split(" | ")
  assert row["mode"] == "render" and row["batch"] == 1
  assert ("software renderer" in row["impl"]) == mujoco_renderer.is_software(vendor, renderer)
