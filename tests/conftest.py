import os
import sys
import tempfile

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "sim"))

# Most of the suite's time is XLA compiling the same programs again: every train() call,
# explore run or bench in a test builds fresh closures, which jit compiles anew although
# their HLO is the one compiled a test earlier. JAX's persistent compilation cache keys on
# the HLO, so it serves those repeats. The folder is new for each pytest run (shared by its
# xdist workers through the run's id) so no run is faster for an earlier one's compiles;
# JAXPLORE_TEST_XLA_CACHE=0 turns it off.
# Set as environment variables, so the CLI subprocesses some tests start share it.
if os.environ.get("JAXPLORE_TEST_XLA_CACHE", "1") != "0":
  run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
  CACHE = {"JAX_COMPILATION_CACHE_DIR": os.path.join(tempfile.gettempdir(),
                                                     f"jaxplore-test-xla-{run_id}"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
  os.environ.update(CACHE)
  import jax

  for name, value in CACHE.items():   # in case jax was imported before this file
    jax.config.update(name.lower(), type(jax.config.values[name.lower()])(value))
