"""The navigator trained with the impact_grid reward (Table 1), on configs/navigator/default.py.

    jaxplore train navigator --config configs/navigator/impact_grid.py --workdir runs/nav-impact_grid

Expected time and result: as default.py; the row of benchmarks/results/table1.csv.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.reward.name = "impact_grid"
  c.reward.scale = 0.01
  return c.lock()
