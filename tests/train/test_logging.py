"""StepRate keeps the first (compiling) call out of the steady training rate; None is skipped."""
import json

from jaxplore.train import logging as log_lib


def test_step_rate_leaves_the_first_call_out():
  now = [100.0]   # a hand-driven clock, s
  rate = log_lib.StepRate(clock=lambda: now[0])
  rate.add(steps=10, seconds=9.0)   # compile + 10 steps
  assert rate.metrics("train/")["train/steps_per_s"] is None   # one call: no steady rate yet
  rate.add(steps=10, seconds=1.0)
  rate.add(steps=10, seconds=1.5)
  now[0] = 112.0
  m = rate.metrics("train/")
  assert m["train/steps_per_s"] == 20 / 2.5
  assert m["train/first_call_s"] == 9.0
  assert m["train/wall_steps_per_s"] == 30 / 12.0   # every call, over the wall clock


def test_metric_writer_skips_none(tmp_path):
  writer = log_lib.MetricWriter(str(tmp_path), tensorboard=False)
  writer.write(3, {"train/loss": 0.5, "train/steps_per_s": None})
  writer.close()
  row = json.loads(open(tmp_path / "metrics.jsonl").readline())
  assert row["train/loss"] == 0.5 and "train/steps_per_s" not in row
