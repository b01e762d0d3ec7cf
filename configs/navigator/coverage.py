"""The navigator trained with the coverage reward (Table 1), on configs/navigator/default.py.

    jaxplore train navigator --config configs/navigator/coverage.py --workdir runs/nav-coverage

Expected time and result: as default.py; the row of benchmarks/results/table1.csv.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.reward.name = "coverage"
  c.reward.scale = 0.1
  return c.lock()
