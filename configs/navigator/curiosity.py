"""The navigator trained with the curiosity reward (Table 1), on configs/navigator/default.py.

    jaxplore train navigator --config configs/navigator/curiosity.py --workdir runs/nav-curiosity

Expected time and result: as default.py; the row of benchmarks/results/table1.csv.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.reward.name = "curiosity"
  c.reward.scale = 1.0
  return c.lock()
