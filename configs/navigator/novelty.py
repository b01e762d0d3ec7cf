"""The navigator trained with the novelty reward (Table 1), on configs/navigator/default.py.

    jaxplore train navigator --config configs/navigator/novelty.py --workdir runs/nav-novelty

Expected time and result: as default.py; the row of benchmarks/results/table1.csv.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.reward.name = "novelty"
  c.reward.scale = 0.04
  return c.lock()
