"""MuJoCo's OpenGL renderer (`mujoco.Renderer`) as a peer of the JAX renderer: one GL context
per PROCESS, and the GL implementation that served it.

Contexts in threads of one process share one driver connection and serialise (the recorded
EGL rows fell from 227 to 22 frames/s going from 1 to 16 thread contexts), and a machine
without a GPU GL driver silently falls back to Mesa's CPU rasterisers. So each context here
lives in its own spawned process (`multiprocessing`, start method "spawn": no inherited GL or
CUDA state), reads GL_VENDOR / GL_RENDERER once its context is current, renders after a
barrier, and reports its own frames and wall-clock interval. `measure` returns the aggregate
throughput with the GL strings and whether they name a software rasteriser
(`is_software`), which a benchmark must never report as the GPU peer.

The workers need only this module, mujoco and PyOpenGL (a mujoco dependency). Spawn
re-imports the parent's __main__ module in each of them, which may import JAX; their
environment has JAX_PLATFORMS=cpu so that never claims the accelerator.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import time

# Substrings (lower case) of GL_VENDOR / GL_RENDERER that name a CPU rasteriser: Mesa's
# llvmpipe / softpipe / swrast, OSMesa ("Mesa OffScreen"), and generic software names.
SOFTWARE_GL = ("llvmpipe", "softpipe", "swrast", "mesa offscreen", "software rasterizer",
               "software renderer")


def is_software(vendor: str, renderer: str) -> bool:
  """Whether GL_VENDOR / GL_RENDERER name a software (CPU) OpenGL implementation."""
  text = f"{vendor} {renderer}".lower()
  return any(s in text for s in SOFTWARE_GL)


def gl_strings() -> tuple[str, str]:
  """(GL_VENDOR, GL_RENDERER) of the context current in this thread (PyOpenGL)."""
  from OpenGL import GL
  vendor, renderer = GL.glGetString(GL.GL_VENDOR), GL.glGetString(GL.GL_RENDERER)
  if vendor is None or renderer is None:
    raise RuntimeError("glGetString returned NULL: no current OpenGL context")
  return vendor.decode(errors="replace"), renderer.decode(errors="replace")


def render_frames(renderer, model, data, frames: int, camera: str = "rgbd") -> None:
  """RGB, depth and segmentation passes of `frames` frames, the robot turning 0.05 rad each."""
  import mujoco
  for i in range(frames):
    data.qpos[2] = 0.05 * i
    mujoco.mj_kinematics(model, data)
    renderer.disable_depth_rendering()
    renderer.disable_segmentation_rendering()
    renderer.update_scene(data, camera=camera)
    renderer.render()
    renderer.enable_depth_rendering()
    renderer.update_scene(data, camera=camera)
    renderer.render()
    renderer.disable_depth_rendering()
    renderer.enable_segmentation_rendering()
    renderer.update_scene(data, camera=camera)
    renderer.render()


def _worker(xml: str, qpos, rows: int, width: int, frames: int, barrier, queue) -> None:
  """One process: one context; reports dict(ok, vendor, renderer, frames, t0, t1) or error."""
  try:
    import mujoco
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    with mujoco.Renderer(model, rows, width) as r:
      vendor, renderer = gl_strings()      # Renderer made its context current in this thread
      render_frames(r, model, data, 2)     # warm-up: shader compilation, buffer allocation
      barrier.wait(timeout=300)
      t0 = time.time()                     # wall clock: comparable across processes
      render_frames(r, model, data, frames)
      t1 = time.time()
    queue.put(dict(ok=True, pid=os.getpid(), vendor=vendor, renderer=renderer, frames=frames,
                   t0=t0, t1=t1))
  except BaseException as err:  # report to the parent, never hang it
    barrier.abort()
    queue.put(dict(ok=False, pid=os.getpid(), error=f"{type(err).__name__}: {err}"))


@contextlib.contextmanager
def _environ(**values):
  """Sets environment variables for processes spawned inside the block, then restores them."""
  old = {k: os.environ.get(k) for k in values}
  os.environ.update(values)
  try:
    yield
  finally:
    for k, v in old.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v


def measure(xml: str, qpos, rows: int, width: int, frames_per_context: int, contexts: int,
            gl: str | None = None, timeout_s: float = 600.0) -> dict:
  """Renders `frames_per_context` frames in each of `contexts` processes, at the same time.

  Args:
    xml: the MJCF (mjcf.apartment_xml with the robot and its "rgbd" camera).
    qpos: [3] robot pose. rows, width: image size.
    gl: MUJOCO_GL for the workers ("egl" headless GPU, "osmesa", "glfw"); default: this
      process's MUJOCO_GL, else "egl".

  Returns:
    dict(frames_per_s: all frames / (last end - first start), per_context: each process's
    own frames/s, frames, contexts, gl, vendor, renderer (the GL strings; several are joined
    with " ; " if the processes disagree), software: any of them is a CPU rasteriser).

  Raises:
    RuntimeError: a worker failed (no GL, no display, ...), with its message.
  """
  if contexts < 1 or frames_per_context < 1:
    raise ValueError(f"contexts={contexts} and frames_per_context={frames_per_context} "
                     "must be >= 1")
  gl = gl or os.environ.get("MUJOCO_GL") or "egl"
  ctx = multiprocessing.get_context("spawn")
  barrier, queue = ctx.Barrier(contexts), ctx.Queue()
  # mujoco picks its GL backend when imported, so the workers get MUJOCO_GL in their
  # environment; JAX_PLATFORMS keeps any jaxplore import in them off the accelerator.
  with _environ(MUJOCO_GL=gl, JAX_PLATFORMS="cpu"):
    procs = [ctx.Process(target=_worker, args=(xml, list(map(float, qpos)), rows, width,
                                               frames_per_context, barrier, queue), daemon=True)
             for _ in range(contexts)]
    for p in procs:
      p.start()
  try:
    results = [queue.get(timeout=timeout_s) for _ in procs]
  finally:
    for p in procs:
      p.join(timeout=30)
      if p.is_alive():
        p.terminate()
  failed = [r for r in results if not r["ok"]]
  if failed:
    raise RuntimeError(f"mujoco.Renderer worker (MUJOCO_GL={gl}) failed: {failed[0]['error']}")
  t0, t1 = min(r["t0"] for r in results), max(r["t1"] for r in results)
  frames = sum(r["frames"] for r in results)
  vendors = sorted({r["vendor"] for r in results})
  renderers = sorted({r["renderer"] for r in results})
  return dict(frames_per_s=frames / (t1 - t0), frames=frames, contexts=contexts, gl=gl,
              per_context=[r["frames"] / (r["t1"] - r["t0"]) for r in results],
              vendor=" ; ".join(vendors), renderer=" ; ".join(renderers),
              software=any(is_software(r["vendor"], r["renderer"]) for r in results),
              pids=sorted(r["pid"] for r in results))
