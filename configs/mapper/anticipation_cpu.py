"""The Occupancy-Anticipation target at CPU scale (measured, not shipped: see below).

    jaxplore train mapper --config configs/mapper/anticipation_cpu.py --workdir runs/mapper-antic-cpu
    python scripts/ship_mapper.py --workdir runs/mapper-antic-cpu --out weights/mapper \
        --command "jaxplore train mapper --config configs/mapper/anticipation_cpu.py ..."
    python scripts/eval_outside.py --checkpoint none,weights/mapper --pose true,deployed

configs/mapper/cpu_l101.py (width 0.125, the full 5 m local window L = 101, 4 robots on 4
small train apartments, batch 8, the scan-matching pose estimator at its fixed temperature)
trained on the anticipation target (`registration.anticipation_target`: the true occupancy
inside the camera's FOV wedge plus the dilated depth projection, "not free, not explored"
beyond the apartment's walls; the masked loss; the output masked to that region), which is
every mapper run's target since issue 16; configs/mapper/anticipation.py is the same change
at half.py's size for one GPU (the run meant to replace weights/mapper/).
Expected time: the 1800 s wall-clock budget (max_seconds) ends the run on one CPU core.
Expected result (benchmarks/README.md, "The map outside the apartment"): 436 Adam steps,
local validation IoU 0.32 (projection 0.23), but 32.6 m² called free outside the apartment
on explore's default episode (the criterion is < 2 m²): too little training to learn where
the apartment ends, so it is not shipped.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "cpu_l101.py")
  c.max_seconds = 1800.0
  c.checkpoint_every = 100
  return c.lock()
