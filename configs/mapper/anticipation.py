"""The shipped mapper retrained on the Occupancy-Anticipation target (jaxplore issue 16), one H100.

    jaxplore train mapper --config configs/mapper/anticipation.py --workdir runs/mapper-antic
    python scripts/ship_mapper.py --workdir runs/mapper-antic --out weights/mapper \
        --command "jaxplore train mapper --config configs/mapper/anticipation.py ..."
    python scripts/eval_outside.py --checkpoint runs/mapper-antic --pose true,deployed
    python scripts/eval_outside.py --checkpoint none,runs/mapper-antic --family large \
        --split test --episodes 8 --steps 1000 --pose true

configs/mapper/half.py (the paper's layout at width 0.5, L = 101, 64 robots on 64 small train
apartments, 16 Adam steps of 64 per rollout, lr 1e-3, obstacle cells x3 in the BCE, the
scan-matching pose estimator at its fixed temperature) with its training target replaced:
the rollouts' samples carry `registration.anticipation_target` (the true occupancy at the
true pose inside the camera's FOV wedge up to the window's forward edge, walls ignored, plus
the depth projection, dilated by 4 cells, in front of the robot; (1, 0) "not free, not
explored" beyond the apartment's walls) and its mask, the loss is masked to that region
(`mapper.mapper_loss`), and the mapper reports "unknown" outside it (`MapperConfig.
mask_output`, the default). The same budget as the shipped run: a wall-clock budget
(max_seconds) ends the run, compile included.
Expected time and result: ~380 s on one H100 (the wall-clock budget), local validation
IoU ~0.62 (the projection's ~0.23); what the shipped run measured against issue 16's
criteria is in benchmarks/README.md ("The map outside the apartment").
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "half.py")
  # Everything else is half.py's: the target change is in the data (train/mapper_data.py)
  # and in the loss, not in a config value.
  return c.lock()
