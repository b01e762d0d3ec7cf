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
Measured (one NVIDIA H100 80GB HBM3, commit ca1ca8f, 2026-12-22, `MAPPER_SECONDS=380 bash
scripts/gpu_mapper.sh`): 13,168 Adam steps of 64 in 381 s (first call 63 s, then 48 steps/s);
local validation IoU 0.619 (projection 0.234). Shipped as weights/mapper/. Against the
criteria (issue 16; rows in benchmarks/README.md, "The map outside the apartment"): 0.0 m²
predicted free outside the footprint on explore's default episode (small/val/0, 300 steps)
at the true and the scan-matched pose; 2.3 % / 3.1 % (small/test, 8 x 500) and 1.0 % / 2.3 %
(large/test, 4 x 500) of the predicted free area outside, true / scan-matched pose; IoU and
Acc above the projection's at the same pose in every row. Before it, the shipped
whole-window weights (half.py's run) at the true pose there: 40.8 m² (38 %) free outside with
the fusion and the unmasked output of before issue 16 (the issue's 41 m²), 28.7 m² with
the fusion that lowers contradicted beliefs, 29.0 m² (30 %) with the output masked to the
anticipation region too (IoU 0.609; the projection's: 0.482).
Measured on the CPU at tiny scale (/tmp script of the issue-16 helper: width 0.125, L = 101,
4 small train apartments, 320 Adam steps of 8, 7.5 min on 2 shared cores), the default
episode at the true pose, `scripts/eval_outside.py --pose true`:
  target          IoU    Acc m²  free outside m² (% of free)  occupied outside m²  IoU window
  whole window    0.482  70.8    74.2 (51 %)                  2.5                  0.304
  anticipation    0.536  65.1     0.4 (0.8 %)                22.4                  0.432
  projection      0.482  61.5     0.0 (0 %)                   0.0                  0.482
(the small mapper's explored channel is soft beyond the walls, so what leaks there is
called occupied, not free: the outside (1, 0) target keeps such cells off the free map).
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "half.py")
  # Everything else is half.py's: the target change is in the data (train/mapper_data.py)
  # and in the loss, not in a config value.
  return c.lock()
