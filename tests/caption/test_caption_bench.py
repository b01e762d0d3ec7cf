"""`jaxplore bench captioner` on CPU: a 32-wide captioner, one batch size, every mode."""
import glob
import math
import os


def test_bench_captioner_rows_are_positive_and_finite(tmp_path, capsys):
  from jaxplore.bench import captioner as bench
  from jaxplore.bench import profile
  csv_path, prof = str(tmp_path / "c.csv"), str(tmp_path / "prof")
  # --profile traces one more call per point (bench.profile): on the CPU the trace holds
  # host events only, and the summary says there are no device kernels.
  opts = bench.Options(batch="2", steps=1, modes="train,greedy,beam", size="tiny",
                       dtype="float32", beam=3, tokens=4, feature_dim=16, max_len=8,
                       vocab=64, d_model=32, heads=4, layers=1, csv=csv_path, json=False,
                       profile=prof, profile_calls=1)
  rows = bench.main(opts)
  for label in ("train-b2", "greedy-b2", "beam-b2"):
    traces = glob.glob(os.path.join(prof, label, "plugins", "profile", "*",
                                    "perfetto_trace.json.gz"))
    assert len(traces) == 1
    summary = profile.kernel_summary(traces[0])
    assert summary["threads"] and "no device process" in summary["note"]
  assert "profile train-b2 (1 calls)" in capsys.readouterr().out
  header = open(os.path.join(prof, "kernels.csv")).readline()
  assert header.startswith("bench,mode,batch,config,traced_calls,device,commit,kernel,")
  assert [r["mode"] for r in rows] == ["train", "greedy", "beam"]
  for r in rows:
    for k in ("captions_per_s", "tokens_per_s", "step_ms", "compile_s", "flops_per_step",
              "achieved_flops_per_s"):
      assert math.isfinite(r[k]) and r[k] > 0, (r["mode"], k)
    assert r["tokens_per_s"] == r["captions_per_s"] * 8      # full-length captions
    assert r["mfu"] is None and "MFU" in r["mfu_note"]        # CPU: no peak in the table
    assert r["commit"] and r["device"] and r["date"]
    assert r["command"] == (   # the flags from the Options, 0 overrides left out
        "jaxplore bench captioner --batch=2 --steps=1 --modes=train,greedy,beam --size=tiny "
        "--dtype=float32 --beam=3 --tokens=4 --feature-dim=16 --max-len=8 --vocab=64 "
        "--d-model=32 --heads=4 --layers=1")
    assert r["size"] == "custom" and r["d_model"] == 32 and r["params"] > 0
  train, greedy, beam = rows
  assert beam["beam"] == 3 and greedy["beam"] == 1
  # Forward + backward of 8 positions costs more than decoding them; 3 beams more than 1
  # (less than 3x: the encoder runs once per image).
  assert train["flops_per_step"] > greedy["flops_per_step"]
  assert beam["flops_per_step"] > greedy["flops_per_step"]
  assert open(csv_path).read().count("\n") == 4


def test_bench_captioner_presets_and_errors():
  import pytest
  from jaxplore.bench import captioner as bench
  _, _, cfg = bench.make_model("small", 100, 8, 24, "bfloat16")
  assert (cfg.dec_layers, cfg.d_model, cfg.num_heads, cfg.dtype) == (6, 512, 8, "bfloat16")
  assert cfg.eos_id == 100                                    # never emitted: full decodes
  with pytest.raises(ValueError, match="divisible"):
    bench.make_model("tiny", 100, 8, 24, "float32", d_model=32)
  with pytest.raises(ValueError, match="profile-calls"):   # Options validate themselves
    bench.Options(batch="2", steps=1, modes="train", size="tiny", d_model=32, heads=4,
                  layers=1, profile="/tmp/unused", profile_calls=0)
