"""The one host loop (train.loop) on a toy job: resume = uninterrupted (bit for bit), no metric
row or TensorBoard event twice, the non-finite stop, the model-config check on resume, and
I/O failures (read-only folder, full disk, damaged checkpoint) as one line naming the path.

The toy job regresses y = <w, x> with a carried "rollout" state (a typed PRNG key and a
running input drift) that the loss depends on, as the mapper's env state is: a resume that
did not restore it would diverge.
"""
import errno
import os
import shutil

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from jaxplore import checkpoint as ckpt_lib
from jaxplore.report.curves import read_jsonl
from jaxplore.train import logging as log_lib
from jaxplore.train import loop

W_TRUE = np.float32([0.5, -1.0, 2.0, 0.25])


def _config(**over):
  c = ml_collections.ConfigDict(dict(seed=0, total_steps=8, lr=0.05, width=4, heads=2,
                                     max_grad_norm=0.0))
  c.update(over)
  c.lock()
  return c


def _job(workdir, config, kill_at=None, **kw):
  """The toy job; `kill_at`: raise KeyboardInterrupt when a call starts at that step."""
  tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm or float("inf")),
                   optax.sgd(config.lr))
  k_loop = jax.random.key(config.seed)

  def init():
    params = {"w": jnp.zeros((config.width,), jnp.float32)}
    return {"step": jnp.int32(0), "params": params, "opt_state": tx.init(params),
            "rollout": {"key": jax.random.key(7), "drift": jnp.zeros((config.width,))}}

  @jax.jit
  def update(state, key):
    def body(st, _):
      k = jax.random.fold_in(key, st["step"])    # keys from (seed, step) only
      rk, nk = jax.random.split(st["rollout"]["key"])
      drift = 0.9 * st["rollout"]["drift"] + 0.1 * jax.random.normal(rk, (config.width,))
      x = jax.random.normal(k, (16, config.width)) + drift
      y = x @ jnp.asarray(W_TRUE[:config.width])

      def loss_fn(p):
        return jnp.mean((x @ p["w"] - y) ** 2)

      loss, g = jax.value_and_grad(loss_fn)(st["params"])
      upd, opt = tx.update(g, st["opt_state"], st["params"])
      params = optax.apply_updates(st["params"], upd)
      return {"step": st["step"] + 1, "params": params, "opt_state": opt,
              "rollout": {"key": nk, "drift": drift}}, loss

    state, loss = jax.lax.scan(body, state, None, length=2)
    finite = jnp.all(jnp.isfinite(state["params"]["w"]))
    return state, loss, finite

  def train(state, step):
    if kill_at is not None and step == kill_at:
      raise KeyboardInterrupt   # what the loop sees of a Ctrl-C (kill -9 runs no code)
    state, loss, finite = update(state, jax.random.fold_in(k_loop, step))
    return loop.Step(state=state, loss=loss, params_finite=finite,
                     metrics={"train/loss": loss})

  args = dict(name="toy", workdir=str(workdir), config=config,
              total_steps=config.total_steps, log_every=2, eval_every=4,
              checkpoint_every=4, init=init, train=train, step_of=lambda s: int(s["step"]),
              sidecar=lambda s: {"kind": "toy", "model": {"width": config.width,
                                                          "heads": config.heads}},
              models=lambda c: {"model": {"width": c.width, "heads": c.heads}},
              evaluate=lambda s: {"val/w_err": float(jnp.abs(s["params"]["w"]
                                                             - W_TRUE[:config.width]).sum())},
              advice="lower lr", progress=False, max_to_keep=None)
  args.update(kw)
  return loop.Job(**args)


def _events(folder):
  """TensorBoard's view of the event files in `folder`: {(tag, step): value}, applying its
  purge rule (a SessionLog START at step s hides the earlier events of steps >= s)."""
  from tensorboardX.proto.event_pb2 import Event, SessionLog
  seen = []
  for name in sorted(os.listdir(folder)):
    data = open(os.path.join(folder, name), "rb").read()
    i = 0
    while i < len(data):
      n = int.from_bytes(data[i:i + 8], "little")
      ev = Event.FromString(data[i + 12:i + 12 + n])
      i += 12 + n + 4
      if ev.HasField("session_log") and ev.session_log.status == SessionLog.START:
        seen = [e for e in seen if e[1] < ev.step]
      for v in ev.summary.value:
        seen.append((v.tag, ev.step, v.simple_value))
  out = {}
  for tag, step, value in seen:
    assert (tag, step) not in out, f"{tag} at step {step} twice"
    out[tag, step] = value
  return out


def _params(workdir, step=None):
  ck = ckpt_lib.Checkpointer(workdir)
  try:
    return ck.restore_raw(step)
  finally:
    ck.close()


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
  """An uninterrupted run to step 8."""
  workdir = str(tmp_path_factory.mktemp("straight"))
  summary = loop.run(_job(workdir, _config()))
  return workdir, summary


def test_a_run_logs_validates_checkpoints_and_draws_curves(straight):
  workdir, summary = straight
  assert summary["step"] == 8 and np.isfinite(summary["val/w_err"])
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [2, 4, 6, 8]
  assert [r["step"] for r in rows if "val/w_err" in r] == [4, 8]
  assert [r["step"] for r in rows if "train/steps_per_s" in r] == [4, 6, 8]  # 1st call apart
  ck = ckpt_lib.Checkpointer(workdir)
  assert ck.all_steps() == [4, 8]
  side = ck.read_sidecar()
  assert side["kind"] == "toy" and side["config"]["lr"] == 0.05   # the run config, added
  ck.close()
  assert os.path.getsize(f"{workdir}/curves.png") > 0
  assert sorted(_events(f"{workdir}/tb")) == sorted(
      [("train/loss", s) for s in (2, 4, 6, 8)] + [("val/w_err", s) for s in (4, 8)]
      + [(k, s) for s in (2, 4, 6, 8) for k in ("train/first_call_s",
                                                "train/wall_steps_per_s")]
      + [("train/steps_per_s", s) for s in (4, 6, 8)])


def test_killed_then_resumed_equals_uninterrupted_and_logs_each_step_once(straight, tmp_path):
  workdir = str(tmp_path / "killed")
  with pytest.raises(KeyboardInterrupt):
    loop.run(_job(workdir, _config(), kill_at=6))   # killed after logging step 6
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  assert [r["step"] for r in rows if "train/loss" in r] == [2, 4, 6]
  # What a kill -9 leaves: a torn metrics row and a half-written checkpoint folder.
  with open(f"{workdir}/metrics.jsonl", "a") as f:
    f.write('{"step": 8, "train/lo')
  os.makedirs(f"{workdir}/checkpoints/8.orbax-checkpoint-tmp-1234/state")

  summary = loop.run(_job(workdir, _config()))
  assert summary["step"] == 8
  a, b = _params(straight[0], 8), _params(workdir, 8)
  assert set(a) == set(b) and {"rollout/key", "rollout/drift"} <= set(a)
  for k in a:   # parameters, optimiser and the carried rollout state: bit for bit
    np.testing.assert_array_equal(a[k], b[k], err_msg=k)
  rows = read_jsonl(f"{workdir}/metrics.jsonl")
  want = read_jsonl(f"{straight[0]}/metrics.jsonl")
  # Each step once, with the uninterrupted run's values (timings aside).
  assert [r["step"] for r in rows] == [r["step"] for r in want]
  for r, w in zip(rows, want):
    for k in ("train/loss", "val/w_err"):
      assert r.get(k) == w.get(k), (r["step"], k)
  ev, ev_want = _events(f"{workdir}/tb"), _events(f"{straight[0]}/tb")
  assert {k for k in ev if k[0] == "train/loss"} == {k for k in ev_want if k[0] == "train/loss"}
  for k, v in ev_want.items():
    if k[0] == "train/loss":
      assert ev[k] == v, k


def test_metric_writer_drops_rows_after_the_start_step(tmp_path):
  w = log_lib.MetricWriter(str(tmp_path), tensorboard=False)
  for s in (1, 2, 3, 4):
    w.write(s, {"train/loss": float(s)})
  w.close()
  with open(tmp_path / "metrics.jsonl", "a") as f:
    f.write('{"step": 5')    # torn
  w = log_lib.MetricWriter(str(tmp_path), tensorboard=False, start_step=2)
  w.write(3, {"train/loss": 30.0})
  w.close()
  rows = read_jsonl(str(tmp_path / "metrics.jsonl"))
  assert [(r["step"], r["train/loss"]) for r in rows] == [(1, 1.0), (2, 2.0), (3, 30.0)]
  assert sorted(os.listdir(tmp_path)) == ["metrics.jsonl"]   # no temporary file left


def test_nonfinite_stop_keeps_the_last_good_checkpoint(straight, tmp_path):
  workdir = str(tmp_path / "nan")
  shutil.copytree(straight[0], workdir)
  good = _params(workdir, 8)
  with pytest.raises(FloatingPointError,
                     match=r"non-finite loss or parameters at step 10 \(losses of steps "
                           r"9\.\.10: .*NOT saved.*checkpoints/8\. Fix: lower lr, then "
                           r"rerun with the same --workdir"):
    loop.run(_job(workdir, _config(total_steps=12, lr=float("inf"))))
  assert ckpt_lib.Checkpointer(workdir).all_steps() == [4, 8]
  for k, x in _params(workdir).items():
    np.testing.assert_array_equal(x, good[k])
  # Clipping on (another optimiser hyper-parameter, the same tree): the resume works.
  summary = loop.run(_job(workdir, _config(total_steps=12, max_grad_norm=1.0)))
  assert summary["step"] == 12


def test_resume_refuses_a_model_the_shapes_do_not_tell_apart(straight, tmp_path):
  workdir = str(tmp_path / "heads")
  shutil.copytree(straight[0], workdir)
  with pytest.raises(ckpt_lib.CheckpointMismatchError) as err:
    loop.run(_job(workdir, _config(total_steps=12, heads=4)))   # same shapes, other model
  msg = str(err.value)
  assert "model.heads is 2 there, 4 now" in msg and "\n" not in msg
  assert "Fix: resume with --config.heads=2 (the checkpoint's values)" in msg
  assert "total_steps" not in msg.split("Fix:")[1]   # only the model-defining key
  # A wider model: refused by the same check, before any shape is compared.
  with pytest.raises(ckpt_lib.CheckpointMismatchError, match=r"--config.width=4"):
    loop.run(_job(workdir, _config(total_steps=12, width=5)))
  assert ckpt_lib.Checkpointer(workdir).latest_step() == 8


def test_read_only_workdir_is_one_line_before_anything_runs(tmp_path, monkeypatch, capfd):
  import tempfile
  calls = []

  def denied(*a, **k):
    raise PermissionError(errno.EACCES, "Permission denied", k.get("dir"))

  monkeypatch.setattr(tempfile, "mkstemp", denied)
  job = _job(tmp_path / "ro", _config(), init=lambda: calls.append(1))
  with pytest.raises(ckpt_lib.StorageError) as err:
    loop.run(job)
  msg = str(err.value)
  assert msg.startswith(f"cannot write {tmp_path / 'ro'}: Permission denied. Fix: make ")
  assert "writable" in msg and "\n" not in msg and not calls
  # A file where the workdir should be: the real thing, same one line.
  (tmp_path / "file").write_text("x")
  monkeypatch.undo()
  with pytest.raises(ckpt_lib.StorageError, match=r"^cannot write .*file/run: .*Fix: a file"):
    loop.run(_job(tmp_path / "file" / "run", _config()))
  assert "Traceback" not in capfd.readouterr().err


def test_full_disk_is_one_line_and_leaves_the_checkpoints_usable(straight, tmp_path,
                                                                  monkeypatch, capfd):
  workdir = str(tmp_path / "full")
  shutil.copytree(straight[0], workdir)
  import orbax.checkpoint as ocp
  real_save = ocp.CheckpointManager.save

  def full(self, step, *a, **k):
    # What orbax raises when tensorstore hits ENOSPC (its message quotes the OS error),
    # after it has begun the step's temporary folder.
    os.makedirs(os.path.join(str(self.directory), f"{step}.orbax-checkpoint-tmp-99", "state"))
    raise ValueError(f'RESOURCE_EXHAUSTED: Error writing "w" in OCDBT database at local file '
                     f'"{self.directory}/{step}": Failed to write 123 bytes to file 14: No '
                     "space left on device [os_error_code='28']")

  monkeypatch.setattr(ocp.CheckpointManager, "save", full)
  with pytest.raises(ckpt_lib.StorageError) as err:
    loop.run(_job(workdir, _config(total_steps=12)))
  msg = str(err.value)
  assert msg.startswith(f"cannot write {workdir}/checkpoints/12: No space left on device. "
                        "Fix: free space on the disk") and "\n" not in msg
  assert "resume from the last checkpoint" in msg
  assert sorted(os.listdir(f"{workdir}/checkpoints")) == ["4", "8"]   # nothing half-written
  assert "Traceback" not in capfd.readouterr().err

  # ENOSPC on the metrics file (a plain OSError from a write).
  monkeypatch.setattr(ocp.CheckpointManager, "save", real_save)

  class FullFile:
    def __init__(self, f):
      self._f = f

    def write(self, text):
      raise OSError(errno.ENOSPC, "No space left on device")

    def __getattr__(self, name):
      return getattr(self._f, name)

  real_open = open
  def append_fails(path, mode="r", **k):   # the log file is opened to append rows
    f = real_open(path, mode, **k)
    return FullFile(f) if "a" in mode else f

  monkeypatch.setattr(log_lib, "open", append_fails, raising=False)
  with pytest.raises(ckpt_lib.StorageError,
                     match=r"^cannot write .*metrics\.jsonl: No space left on device\. Fix: "
                           r"free space"):
    loop.run(_job(workdir, _config(total_steps=12)))
  monkeypatch.undo()
  # Space freed: the same command resumes from the last good checkpoint.
  assert loop.run(_job(workdir, _config(total_steps=12)))["step"] == 12


def test_damaged_checkpoint_is_one_line_with_the_way_out(straight, tmp_path):
  workdir = str(tmp_path / "damaged")
  shutil.copytree(straight[0], workdir)
  for root, _, files in os.walk(f"{workdir}/checkpoints/8/state"):
    for name in files:
      with open(os.path.join(root, name), "wb") as f:
        f.write(b"\0garbage")
  with pytest.raises(ckpt_lib.StorageError) as err:
    loop.run(_job(workdir, _config(total_steps=12)))
  msg = str(err.value)
  assert msg.startswith("cannot read the ") and f"{workdir}/checkpoints/8" in msg
  assert f"Fix: delete {workdir}/checkpoints/8 to resume from step 4" in msg
  assert "\n" not in msg
  shutil.rmtree(f"{workdir}/checkpoints/8")   # the fix it names
  assert loop.run(_job(workdir, _config(total_steps=12)))["step"] == 12


def test_typed_keys_and_empty_arrays_round_trip_through_a_checkpoint(tmp_path):
  # An env state holds both (MJX data has empty arrays, which orbax does not store).
  state = {"k": jax.random.split(jax.random.key(3), 2), "x": jnp.arange(3.0),
           "e": jnp.zeros((0, 3), jnp.int32)}
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  ck.save(1, state, {})
  back = ck.restore(jax.eval_shape(lambda: state))
  ck.close()
  assert back["e"].shape == (0, 3) and back["e"].dtype == jnp.int32
  assert jax.dtypes.issubdtype(back["k"].dtype, jax.dtypes.prng_key)
  np.testing.assert_array_equal(jax.random.key_data(back["k"]), jax.random.key_data(state["k"]))
  np.testing.assert_array_equal(jax.random.uniform(back["k"][1]),
                                jax.random.uniform(state["k"][1]))


def test_json_diff_and_literals():
  assert ckpt_lib.json_diff({"a": {"b": [1, 2], "c": 1}}, {"a": {"b": (1, 2), "c": 2, "d": 0}}
                            ) == [("a.c", 1, 2), ("a.d", None, 0)]
  assert loop._literal((32, 64)) == "(32,64)" and loop._literal([5]) == "(5,)"
  assert loop._literal(True) == "true" and loop._literal(0.05) == "0.05"


def test_cli_reports_an_unwritable_workdir_in_one_line(tmp_path, capfd):
  from jaxplore import cli
  (tmp_path / "file").write_text("x")
  capfd.readouterr()
  rc = cli.main(["train", "mapper", "--config", "configs/mapper/tiny.py",
                 "--workdir", str(tmp_path / "file" / "run")])
  err = [line for line in capfd.readouterr().err.splitlines()
         if line.strip() and "import warp" not in line]   # mujoco's import notice
  assert rc == 2 and len(err) == 1, err
  assert err[0].startswith(f"jaxplore train: error: cannot write {tmp_path}/file/run: ")
  assert "Fix: a file stands where a folder is needed" in err[0]
