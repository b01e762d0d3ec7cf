"""The long simulator fuzz (issue 17): env-steps checked and the worst footprint penetration.

  python scripts/fuzz_sim.py --steps 128 --batch 8192 --family small --scenes 128 \
      --csv benchmarks/results/fuzz.csv

Robots start 0-30 cm from obstacles in `--scenes` apartments (tiled over the batch) and take
random actions, 20 % of them out of range (`jaxplore.sim.fuzz`, which the CPU test
tests/sim/test_fuzz.py re-checks step by step with numpy). Every step is checked on device,
in jitted chunks of `--chunk` steps: footprint vs the exact signed distance to every obstacle
rectangle; invalid actions flagged, never colliding, never moving. `--steps` counts actions
per robot, so env-steps checked = steps x batch (>= 10^6: e.g. 128 x 8192). Exits 1 if any
step has the footprint more than --budget metres inside an obstacle or breaks the action
rule. A row (date, commit, command stamped by jaxplore.bench.common.finish) goes to --csv.
"""
import argparse
import sys

from jaxplore.bench import common
from jaxplore.sim import fuzz
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--steps", type=int, default=128, help="actions per robot")
  p.add_argument("--batch", type=int, default=1024, help="robots stepped together")
  p.add_argument("--family", default="small", choices=["small", "large", "both"],
                 help="both: --scenes of each family in one program (small re-slotted)")
  p.add_argument("--split", default="train", choices=["train", "val", "test"])
  p.add_argument("--scenes", type=int, default=64,
                 help="distinct apartments (of each family), tiled over the batch")
  p.add_argument("--chunk", type=int, default=64, help="steps per jitted call")
  p.add_argument("--invalid-fraction", type=float, default=0.2)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--budget", type=float, default=0.01, help="allowed penetration, metres")
  p.add_argument("--csv", default=None, help="append the result row to this CSV")
  p.add_argument("--json", action="store_true", help="print the row as JSON")
  a = p.parse_args(argv)
  if a.budget < 0:
    p.error(f"--budget={a.budget} must be >= 0")
  cfg = fuzz.FuzzConfig(family=a.family, split=a.split, scenes=a.scenes,
                        batch=a.batch, steps=a.steps, chunk=a.chunk,
                        invalid_fraction=a.invalid_fraction, seed=a.seed)
  # Physics only: nothing is rendered, so a tiny camera keeps the state's unused observation
  # buffers small at B = 8192 (the camera plays no part in the dynamics).
  r = fuzz.run(cfg, EnvConfig(camera=CameraConfig(width=8, rows=8)))
  at = r["worst_at"]
  print(f"{r['env_steps']:,} env-steps checked ({a.family}, {r['scenes']} apartments, "
        f"B={a.batch}, {a.steps} steps) on {r['device']}")
  print(f"worst penetration {r['worst_penetration_m'] * 100:.3f} cm (robot {at['robot']}, "
        f"{at['scene']}, step {at['step']}); steps over 1 cm: {r['steps_over_1cm']}")
  print(f"action rule: {r['flag_wrong']} misflagged, {r['noop_collided']} no-ops collided, "
        f"no-op motion max {r['noop_moved_max_m']:.2e} m, all poses finite: {r['all_finite']}; "
        f"invalid {r['invalid_fraction']:.1%}, collided {r['collided_fraction']:.1%}")
  print(f"{r['env_steps_per_s']:,.0f} env-steps/s checked (compile {r['compile_s']:.1f} s "
        f"apart)")
  row = {k: r[k] for k in ("family", "split", "scenes", "batch", "steps", "env_steps",
                           "worst_penetration_m", "steps_over_1cm", "flag_wrong",
                           "noop_collided", "noop_moved_max_m", "all_finite",
                           "collided_fraction", "invalid_fraction", "env_steps_per_s",
                           "compile_s", "device")}
  row["worst_at"] = f"robot {at['robot']} scene {at['scene']} step {at['step']}"
  command = "python scripts/fuzz_sim.py " + " ".join(argv if argv is not None else sys.argv[1:])
  common.finish([row], command, a.csv, a.json)
  ok = (r["worst_penetration_m"] <= a.budget and r["flag_wrong"] == 0
        and r["noop_collided"] == 0 and r["noop_moved_max_m"] == 0.0 and r["all_finite"])
  return 0 if ok else 1


if __name__ == "__main__":
  sys.exit(main())
