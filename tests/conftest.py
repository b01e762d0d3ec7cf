import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Most of the suite's time is XLA compiling on the CPU, and LLVM's optimisation of the
# generated code is about half of each compile. At backend optimisation level 0 the suite's
# compile-bound tests run 30-50 % faster (benchmarks/README.md, "Wall time on 2 CPU
# cores"); the few tests whose time is execution, not compiling, ask for the default level
# on their own jit (`compiler_options`, see tests/train/test_navigator_learns.py). Set in
# the environment, so the subprocesses some tests start (CLI, 8-device checks) inherit it;
# an XLA_FLAGS that already sets the level is kept.
# XLA's CPU fusion emitters (the default) compile the suite's programs up to ~40 % slower
# than the older loop emitters, which run them about as fast (benchmarks/README.md, "Wall
# time on 2 CPU cores"): the tests use the older ones; an XLA_FLAGS that chooses is kept.
# Tests of a bit-exact property jit with the default emitters (`compiler_options`).
def _xla_knows(flag: str) -> bool:
  # An XLA_FLAGS entry the installed XLA does not know aborts the process (not an error
  # one can catch): ask a child first (~2 s, once: the pytest-xdist workers inherit it).
  import subprocess
  env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
  return subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                        capture_output=True).returncode == 0


for flag in ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"):
  if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", "") and _xla_knows(flag):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "sim"))

# A compilation cache for this run only: many tests compile programs another test (or an
# earlier process of the same test: kill -> resume, the CLI subprocesses) compiled already,
# from new closures that jit's in-memory cache cannot match; XLA's persistent cache keys on
# the program itself. Made by the first process (pytest, before its xdist workers start, so
# they and every subprocess inherit the folder) and removed when that process exits. A
# JAX_COMPILATION_CACHE_DIR already set is used as it is and kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
  import atexit
  import shutil
  import tempfile
  _xla_cache = tempfile.mkdtemp(prefix="jaxplore-tests-xla-cache-")
  os.environ["JAX_COMPILATION_CACHE_DIR"] = _xla_cache
  # Every program (most of the suite's are sub-second compiles, repeated across tests).
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
  atexit.register(shutil.rmtree, _xla_cache, ignore_errors=True)

# The files that take longest (each 1-7 minutes on 2 cores, most of it XLA compiling), run
# first: `--dist loadfile` hands files to the two workers in collection order, so a long
# file collected last would leave one worker running it alone at the end.
LONG_FILES = (
    "train/test_train_mapper.py", "train/test_train_navigator.py",
    "parallel/test_sharded_steps.py", "train/test_train_caption.py", "test_cli.py",
    "test_explore_mapping.py", "nav/test_rollout.py", "sim/test_env.py",
    "train/test_navigator_learns.py", "eval/test_episodes_navigator.py",
    "mapping/test_pose_input.py", "mapping/test_train.py", "mapping/test_eval_mapper.py",
    "mapping/test_geometry_pose.py", "caption/test_caption_clip.py",
    "parallel/test_sharded_resume.py")


def pytest_collection_modifyitems(config, items):
  here = os.path.dirname(__file__)
  gone = [f for f in LONG_FILES if not os.path.exists(os.path.join(here, f))]
  assert not gone, f"tests/conftest.py LONG_FILES names files that are not there: {gone}"
  def rank(item):
    path = item.nodeid.split("::")[0].removeprefix("tests/")
    return LONG_FILES.index(path) if path in LONG_FILES else len(LONG_FILES)
  items.sort(key=rank)   # stable: the order inside a file and among the rest is kept
