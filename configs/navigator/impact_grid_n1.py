"""The impact-grid navigator with the authors' count: r_t = ||phi' - phi|| / N (not sqrt N).

    jaxplore train navigator --config configs/navigator/impact_grid_n1.py \
        --workdir runs/nav-impact_grid_n1

rewards/impact_grid.py's `count_power = 1.0`, the grid variant of Focus on Impact's code
(the paper writes sqrt N). Why a row of its own: with sqrt N, impact-grid navigators never
beat random goals on small/val (benchmarks/README.md, "At 32 envs"); turning on the spot
keeps paying, since over n steps in one cell the window earns ~2 sqrt(n) impacts, against
~ln(n) when each visit divides by N. Everything else is impact_grid.py's.
Expected time and result: as default.py; the impact_grid_n1 rows of benchmarks/results/table1.csv.
"""
import ml_collections

from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.reward.name = "impact_grid"
  c.reward.scale = 0.01
  c.reward.config = ml_collections.ConfigDict({"count_power": 1.0})
  return c.lock()
