"""bench.profile: the device-time breakdown of a trace, by hand on synthetic traces (real
captures run in the CPU bench tests: tests/caption/test_caption_bench.py and
tests/test_explore_mapping.py)."""
import csv
import gzip
import json

import pytest

from jaxplore.bench import profile


def _trace(tmp_path, events):
  path = str(tmp_path / "perfetto_trace.json.gz")
  with gzip.open(path, "wt") as f:
    json.dump({"traceEvents": events}, f)
  return path


def _meta(pid, name, tid=None, thread=None):
  if thread is None:
    return {"ph": "M", "pid": pid, "name": "process_name", "args": {"name": name}}
  return {"ph": "M", "pid": pid, "tid": tid, "name": "thread_name", "args": {"name": thread}}


def _x(pid, tid, ts, dur, name):
  return {"ph": "X", "pid": pid, "tid": tid, "ts": ts, "dur": dur, "name": name}


GEMM = "sm90_xmma_gemm_bf16bf16_bf16f32_f32_tn_n_tilesize128x128x64"


def test_kernel_summary_by_hand(tmp_path):
  events = [
      _meta(1, "/host:CPU"), _meta(1, None, 7, "python"),
      _meta(2, "/device:GPU:0"), _meta(2, None, 10, "Stream #13(Compute)"),
      _meta(2, None, 11, "Stream #14(Compute)"), _meta(2, None, 12, "XLA Ops"),
      _x(1, 7, 0, 100, "PjitFunction(step)"),           # host: not a kernel
      _x(2, 10, 0, 10, GEMM),
      _x(2, 11, 5, 10, "loop_convert_fusion"),           # overlaps the GEMM on another stream
      _x(2, 10, 30, 5, "loop_convert_fusion"),
      _x(2, 12, 0, 35, "dot.3"),                         # a derived line: not counted again
  ]
  s = profile.kernel_summary(_trace(tmp_path, events))
  assert s["note"] == ""
  assert s["window_us"] == 35 and s["kernel_us"] == 25
  assert s["busy_us"] == 20                              # [0, 15) and [30, 35)
  assert s["busy_fraction"] == pytest.approx(20 / 35)
  assert s["by_class"] == {"matmul": 10, "other": 15}
  first, second = s["kernels"]
  assert (first["name"], first["calls"], first["total_us"], first["mean_us"]) == (
      "loop_convert_fusion", 2, 15, 7.5)
  assert first["share"] == pytest.approx(0.6) and first["class"] == "other"
  assert (second["class"], second["calls"]) == ("matmul", 1)
  counted = {t["thread"]: t["counted"] for t in s["threads"]}
  assert counted == {"python": False, "Stream #13(Compute)": True,
                     "Stream #14(Compute)": True, "XLA Ops": False}
  lines = profile.report(s, "train-b2")
  assert "device busy 57%" in lines and "matmul 40%, other 60%" in lines
  path = str(tmp_path / "kernels.csv")
  for _ in range(2):  # appends under one header
    profile.write_csv(s, path, bench="captioner", mode="train", batch=2, config="size=tiny")
  rows = list(csv.DictReader(open(path)))
  assert len(rows) == 4 and rows[0]["kernel"] == "loop_convert_fusion"
  assert (rows[0]["kernel_calls"], rows[0]["total_us"], rows[1]["class"]) == ("2", "15.0",
                                                                               "matmul")
  assert float(rows[0]["busy_fraction"]) == pytest.approx(20 / 35)


def test_kernel_summary_without_stream_threads_or_devices(tmp_path):
  events = [_meta(2, "/device:GPU:0"), _meta(2, None, 1, "Kernels"), _x(2, 1, 0, 4, GEMM),
            _x(2, 1, 10, 6, "fusion")]
  s = profile.kernel_summary(_trace(tmp_path, events))
  assert "every device thread" in s["note"] and s["kernel_us"] == 10
  assert s["busy_fraction"] == pytest.approx(10 / 16)
  host_only = profile.kernel_summary(_trace(tmp_path, [_meta(1, "/host:CPU"),
                                                       _x(1, 1, 0, 5, "python")]))
  assert "no device process" in host_only["note"]
  assert host_only["kernel_us"] == 0 and host_only["busy_fraction"] is None
  assert host_only["kernels"] == [] and host_only["threads"][0]["counted"] is False


@pytest.mark.parametrize("name,cls", [(GEMM, "matmul"), ("cutlass_80_tensorop_s1688", "matmul"),
                                      ("cudnn_conv_fprop", "matmul"),
                                      ("loop_convert_fusion", "other"),
                                      ("input_reduce_fusion", "other")])
def test_kernel_class(name, cls):
  assert profile.kernel_class(name) == cls

