"""The one host loop of every training job (mapper, CLIP, captioner, navigator).

    summary = loop.run(loop.Job(name="clip", workdir=..., config=config, total_steps=...,
                                log_every=..., eval_every=..., checkpoint_every=...,
                                init=init, train=train_call, step_of=step_of,
                                sidecar=sidecar, models=models, evaluate=evaluate))

A job describes itself with callbacks; the loop owns everything the jobs share:
  * resume: the latest checkpoint of `<workdir>/checkpoints` is restored into the shapes of
    `jax.eval_shape(job.init)` (or `job.like(sidecar)`), after its sidecar's model configs
    are compared with the new ones (`job.models`): a changed model-defining value that no
    shape shows (the captioner's num_heads, the mapper's cell_size) is refused by name, with
    the override that resumes;
  * cadences: a log row when the step is a multiple of log_every, validation
    (`job.evaluate`) at eval_every, a checkpoint at checkpoint_every; all three also at
    total_steps, at `job.stops` (a phase's end) and when the wall-clock budget
    (max_seconds > 0, counted from the loop's start) runs out. A log row holds the mean of
    each metric over the steps since the previous row, and the phase's StepRate;
  * the non-finite stop: a call whose loss or parameters are not finite raises
    FloatingPointError before anything of it is logged or saved, so the latest checkpoint
    is the last good one; the message names it and the job's advice;
  * JSON lines + TensorBoard (`train.logging.MetricWriter`), with the rows and events of
    the steps after the restored one dropped, so no step is logged twice;
  * the tqdm progress bar (the loss and the steady steps/s), and in `finally` the curves PNG
    (`report.curves.write_run_curves`) and the closing of the writers;
  * I/O: the workdir and its checkpoint folder are proven writable before anything runs,
    and file-system failures surface as `checkpoint.StorageError`, one line naming the path
    and the fix.

The loop is host code and NOT jittable: each `job.train` call is one jitted program (a
`lax.scan` of steps, state donated) and only its metrics come back to the host.
Bit-identical resume is the job's side of the contract: every key it draws must derive
from (seed, step), and everything that carries over between calls must be in the state.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any, Callable, Mapping

import jax
import ml_collections
import numpy as np
from tqdm import tqdm

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore.report import curves
from jaxplore.train.logging import MetricWriter, StepRate


@dataclasses.dataclass(frozen=True)
class Step:
  """What one training call returns to the loop (device or host values).

  Attributes:
    state: the new state (everything a checkpoint holds).
    loss: float [k], the loss of each of the call's k steps; checked finite.
    params_finite: bool [] or [k], whether the parameters after the call (or after each
      step) are finite; checked.
    metrics: {log name: [k] per-step values or [] per-call value}; logged as means.
    rate: prefix of the StepRate metrics logged with them (one rate per phase).
    show: the metric the progress bar shows (default: the loss).
  """
  state: Any
  loss: Any
  params_finite: Any
  metrics: Mapping[str, Any]
  rate: str = "train/"
  show: str | None = None


@dataclasses.dataclass(frozen=True)
class Job:
  """A training job, as the loop runs it.

  Attributes:
    name: for the progress bar ("train <name>").
    workdir: checkpoints, metrics.jsonl, tb/ and curves.png go there.
    config: the run's config; saved in every sidecar ("config") and compared on resume.
    total_steps, log_every, eval_every, checkpoint_every: the cadences, in steps.
    init: () -> the fresh state, a pytree of arrays (parameters, optimiser state, the step
      counter and whatever else carries over between calls, e.g. a rollout's env state).
    train: (state, step) -> Step, one call from `step` (its keys from (seed, step)).
    step_of: state -> its step (int).
    sidecar: state -> the JSON saved next to it (model configs under `models`' keys).
    models: config -> {sidecar key: model config JSON}; on resume each must equal the
      checkpoint's sidecar entry. None skips the check.
    evaluate: state -> {name: value}; validation metrics (None: no validation).
    like: sidecar -> the state's structure (ShapeDtypeStructs) for that checkpoint; default
      `jax.eval_shape(init)` (the captioner's optimiser state differs by phase).
    advice: the fix the non-finite stop names ("lower optim.learning_rate").
    stops: extra steps that validate and checkpoint (e.g. the end of a phase).
    max_seconds: wall-clock budget (> 0), counted from the loop's start; 0 = none.
    max_to_keep: checkpoints kept (None: all).
    tensorboard: also write TensorBoard events.
    progress: show the progress bar.
    eval_message: (step, validation metrics) -> a line printed under the bar, or None.
    shardings: state (arrays or ShapeDtypeStructs) -> where its leaves live (a matching
      tree of shardings, or one sharding; `jaxplore.parallel`): a checkpoint is restored
      straight into them, whatever device count wrote it, and a fresh state is placed on
      them. None: arrays restored on the default device (one-device jobs).
  """
  name: str
  workdir: str
  config: ml_collections.ConfigDict
  total_steps: int
  log_every: int
  eval_every: int
  checkpoint_every: int
  init: Callable[[], Any]
  train: Callable[[Any, int], Step]
  step_of: Callable[[Any], int]
  sidecar: Callable[[Any], dict]
  models: Callable[[ml_collections.ConfigDict], dict] | None = None
  evaluate: Callable[[Any], dict] | None = None
  like: Callable[[dict], Any] | None = None
  advice: str = "lower the learning rate"
  stops: tuple[int, ...] = ()
  max_seconds: float = 0.0
  max_to_keep: int | None = 3
  tensorboard: bool = True
  progress: bool = True
  eval_message: Callable[[int, dict], str] | None = None
  shardings: Callable[[Any], Any] | None = None

  def __post_init__(self):
    for name in ("total_steps", "log_every", "eval_every", "checkpoint_every"):
      if getattr(self, name) < 1:
        raise ValueError(f"{name}={getattr(self, name)} must be >= 1")


# ------------------------------------------------------------------------------------------
# Resume checks.


def _literal(v: Any) -> str:
  """`v` as a --config.key=VALUE value (tuples without spaces, so one shell word)."""
  if isinstance(v, (list, tuple)):
    return "(" + ",".join(_literal(x) for x in v) + ("," if len(v) == 1 else "") + ")"
  if isinstance(v, bool):
    return str(v).lower()
  return str(v)


def _with_value(config: ml_collections.ConfigDict, path: str, value: Any):
  """A copy of `config` with the dotted key `path` set to the JSON value `value`."""
  c = ml_collections.ConfigDict(config.to_dict())
  parts = path.split(".")
  node = c
  for p in parts[:-1]:
    node = node[p]
  current = node[parts[-1]]
  if isinstance(current, tuple) and isinstance(value, list):
    value = tuple(value)
  node[parts[-1]] = value
  return c


def check_models(job: Job, side: dict, where: str) -> None:
  """Refuses a resume whose config builds another model than the checkpoint's.

  Compares `job.models(job.config)` with the checkpoint sidecar's entries; for each run
  config key that differs from the sidecar's "config", tries the old value and names the
  keys that bring the models back (the override that resumes).

  Raises:
    checkpoint.CheckpointMismatchError: naming the model fields and config keys, and the fix.
  """
  if job.models is None:
    return
  new = job.models(job.config)
  keys = [k for k in new if k in side]
  saved = {k: side[k] for k in keys}
  diffs = ckpt_lib.json_diff(saved, {k: new[k] for k in keys})
  if not diffs:
    return
  fixes = []
  old_run = side.get("config")
  if isinstance(old_run, dict):
    for path, old, cur in ckpt_lib.json_diff(old_run, json.loads(job.config.to_json())):
      if old is None or cur is None:
        continue
      try:
        trial = job.models(_with_value(job.config, path, old))
      except Exception:  # noqa: BLE001 - an old value that no longer builds is no fix
        continue
      if len(ckpt_lib.json_diff(saved, {k: trial[k] for k in keys})) < len(diffs):
        fixes.append(f"--config.{path}={_literal(old)}")
  what = "; ".join(f"{p} is {_literal(o)} there, {_literal(n)} now" for p, o, n in diffs[:6])
  if len(diffs) > 6:
    what += f"; ... {len(diffs)} differences in all"
  fix = (f"resume with {' '.join(fixes)} (the checkpoint's values)" if fixes else
         f"resume with the config in {os.path.join(where, 'sidecar')}")
  raise ckpt_lib.CheckpointMismatchError(
      f"checkpoint {where} holds another model than this config builds: {what}. Fix: "
      f"{fix}, or point --workdir at a fresh folder to train this one from scratch.")


# ------------------------------------------------------------------------------------------
# The loop.


class _NoWriter:
  """The metric writer of a non-primary process: writes nothing."""

  def write(self, step: int, metrics) -> None:
    pass

  def close(self) -> None:
    pass


def _host(x) -> np.ndarray:
  return np.asarray(jax.device_get(x))


def _nonfinite_step(step: int, loss: np.ndarray, finite: np.ndarray) -> int:
  """The first step of a call (from `step`) whose loss or parameters are not finite."""
  bad = ~np.isfinite(loss.reshape(-1))
  f = finite.reshape(-1)
  if f.size == bad.size:   # per-step parameter checks: the earlier of the two failures
    bad = bad | ~f
  if bad.any():
    return step + 1 + int(np.argmax(bad))
  return step + max(loss.size, 1)   # the parameters after the call


def run(job: Job) -> dict:
  """Trains (or resumes) `job` to total_steps or its wall-clock budget; returns a summary.

  Returns:
    {"step", "workdir", "checkpoint", the last log row (means and rates), the last
     validation metrics, "wall_seconds", "device"}.

  Raises:
    FloatingPointError: a non-finite loss or parameters; the last good checkpoint is kept.
    checkpoint.CheckpointMismatchError: the workdir holds a checkpoint of another model.
    checkpoint.StorageError: a file-system failure (one line: the path and the fix).
    ValueError: the workdir holds a step beyond total_steps.
  """
  workdir = ckpt_lib.check_writable(job.workdir)
  ckpt_lib.check_writable(os.path.join(workdir, "checkpoints"))
  ckpt = ckpt_lib.Checkpointer(workdir, max_to_keep=job.max_to_keep)
  primary = parallel.is_primary()
  writer = bar = None
  failed_storage = False
  try:
    latest = ckpt.latest_step()
    if latest is None:
      state = job.init()
    else:
      side = ckpt.read_sidecar(latest)
      check_models(job, side, ckpt.step_dir(latest))
      like = job.like(side) if job.like is not None else jax.eval_shape(job.init)
      if job.shardings is not None:
        like = parallel.with_shardings(like, job.shardings(like))
      state = ckpt.restore(like, latest)
    if job.shardings is not None:
      state = parallel.place(state, job.shardings(state))
    start = int(job.step_of(state))
    if start > job.total_steps:
      raise ValueError(f"workdir {job.workdir} holds step {start} > total_steps="
                       f"{job.total_steps}; raise total_steps or use a fresh workdir")
    # Rows and events of steps after `start` were written by a run stopped after its last
    # checkpoint: this run writes those steps again.
    # With several processes (jax.distributed) only the primary writes logs and curves.
    writer = (MetricWriter(workdir, tensorboard=job.tensorboard, start_step=start)
              if primary else _NoWriter())
    run_config = json.loads(job.config.to_json())

    def save(step, state):
      ckpt.save(step, state, {**job.sidecar(state), "config": run_config})

    step, last, last_val, evaluated = start, {}, {}, False
    pending: dict[str, list[np.ndarray]] = {}
    rates: dict[str, StepRate] = {}
    t0 = time.time()
    bar = tqdm(total=job.total_steps, initial=start, desc=f"train {job.name}", unit="step",
               disable=not (job.progress and primary))
    while step < job.total_steps:
      t_call = time.perf_counter()
      try:
        out = job.train(state, step)
        loss, finite, metrics = jax.device_get((out.loss, out.params_finite,
                                                dict(out.metrics)))
      except FloatingPointError as err:   # a host-side step (SCST) found a non-finite value
        loss, finite, metrics, detail = np.float32([np.nan]), np.bool_(False), {}, str(err)
      else:
        detail = None
      loss, finite = np.asarray(loss, np.float64).reshape(-1), np.asarray(finite)
      if detail is not None or not (np.all(np.isfinite(loss)) and np.all(finite)):
        good = ckpt.latest_step()
        bad = _nonfinite_step(step, loss, finite)
        detail = detail or (f"losses of steps {step + 1}..{step + loss.size}: "
                            f"{loss.tolist()}")
        raise FloatingPointError(
            f"non-finite loss or parameters at step {bad} ({detail}); training stopped and "
            f"this state was NOT saved. Last good checkpoint: "
            f"{'none' if good is None else ckpt.step_dir(good)}. Fix: {job.advice}, then "
            "rerun with the same --workdir to resume from it.")
      rate = rates.setdefault(out.rate, StepRate(start=t_call))
      rate.add(loss.size, time.perf_counter() - t_call)
      state = out.state
      step = int(job.step_of(state))
      for k, v in metrics.items():
        pending.setdefault(k, []).append(np.asarray(v, np.float64).reshape(-1))
      bar.update(step - bar.n)
      shown = (np.mean(metrics[out.show]) if out.show else loss.mean())
      steady = rate.metrics()["train/steps_per_s"]
      bar.set_postfix_str(f"{(out.show or 'loss').split('/')[-1]}={shown:.3f}"
                          + (f", {steady:.3g} steps/s steady" if steady else ""))

      out_of_time = 0 < job.max_seconds < time.time() - t0
      due = step >= job.total_steps or out_of_time or step in job.stops
      if step % job.log_every == 0 or due:
        last = {k: float(np.mean(np.concatenate(v))) for k, v in pending.items()}
        last.update(rate.metrics(out.rate))
        pending = {}
        writer.write(step, last)
      if job.evaluate is not None and (step % job.eval_every == 0 or due):
        last_val, evaluated = dict(job.evaluate(state)), True
        writer.write(step, last_val)
        if job.progress and primary and job.eval_message is not None:
          tqdm.write(job.eval_message(step, last_val))
      if step % job.checkpoint_every == 0 or due:
        save(step, state)
      if out_of_time:
        break
    bar.close()
    if ckpt.latest_step() != step:   # e.g. resumed at total_steps: make sure it is on disk
      save(step, state)
    if job.evaluate is not None and not evaluated:   # nothing ran: report where it stands
      last_val = dict(job.evaluate(state))
    return {"step": step, "workdir": workdir, "checkpoint": ckpt.step_dir(step), **last,
            **last_val, "wall_seconds": round(time.time() - t0, 2),
            "device": jax.devices()[0].device_kind}
  except ckpt_lib.StorageError:
    failed_storage = True
    raise
  finally:
    if bar is not None:
      bar.close()
    if writer is not None:
      writer.close()
    ckpt.close()
    if not failed_storage and primary:   # the disk that failed would fail it too
      curves.write_run_curves(workdir)   # <workdir>/curves.png, also after a NaN stop
