"""The `jaxplore` command: explore | scene | data | train | evaluate | plot | bench."""
from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")


EXPLORE_FLAGS = ("family", "split", "index", "steps", "seed", "noise", "frame_every", "out",
                 "mapper_checkpoint", "pose_input", "captioner_checkpoint", "speaker", "agent")
DEFAULT_EXPLORE_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))), "configs", "explore", "default.py")


def _explore(a):
  import dataclasses
  from jaxplore.explore import ExploreConfig, explore
  from jaxplore.train import config as config_lib
  if a.config is None and os.path.isfile(DEFAULT_EXPLORE_CONFIG):
    a.config = DEFAULT_EXPLORE_CONFIG
  if a.config is not None:
    values = config_lib.load_config(a.config, a.overrides).to_dict()
  else:  # an installed package without the repo's configs/: the same defaults
    values = config_lib.apply_overrides(
        __import__("ml_collections").ConfigDict(dataclasses.asdict(ExploreConfig())),
        a.overrides).to_dict()
  values.update({k: getattr(a, k) for k in EXPLORE_FLAGS if getattr(a, k) is not None})
  summary = explore(ExploreConfig(**values))
  print(json.dumps({k: v for k, v in summary.items() if k not in ("report", "captions")},
                   indent=2))
  print(f"report: {summary['report']}")


def _scene(a):
  from jaxplore.report.scene import write_scene_views
  paths = write_scene_views(a.family, a.split, a.index, a.out, views=a.views)
  for p in paths:
    print(p)


def _train_mapper(a):
  _train_job("mapper", a)


def _train_job(module: str, a):
  """`train mapper | clip | captioner`: config + overrides -> the job's train().

  A non-finite stop, a file-system failure (read-only or full disk, a damaged checkpoint:
  `checkpoint.StorageError`, one line naming the path and the fix) and a missing checkpoint
  are reported like bad input: `jaxplore train: error: ...`, exit status 2, no traceback.
  """
  import importlib
  from jaxplore.train import config as config_lib
  job = importlib.import_module(f"jaxplore.train.{module}")
  cfg = config_lib.load_config(a.config, a.overrides)
  workdir = a.workdir or os.path.join("runs", f"{module}-" + os.path.splitext(
      os.path.basename(a.config))[0])
  try:
    summary = job.train(cfg, workdir)
  except (FloatingPointError, OSError) as err:
    raise ValueError(" ".join(str(err).split()) if isinstance(err, OSError) else str(err)
                     ) from err
  print(json.dumps(summary, indent=2))


def _train_clip(a):
  _train_job("clip", a)


def _train_captioner(a):
  _train_job("captioner", a)


def _train_navigator(a):
  _train_job("navigator", a)


def _evaluate_mapper(a):
  from jaxplore.bench import common
  from jaxplore.eval import mapper
  cfg = mapper.MapperEvalConfig(
      checkpoint=a.checkpoint, family=a.family, episodes=a.episodes, steps=a.steps,
      seed=a.seed, noise=a.noise, chunk=a.chunk, scan_match=a.scan_match,
      pose_reference=a.pose_reference, pose_input=a.pose_input,
      pose_estimator=a.pose_estimator)
  rows = mapper.evaluate_mapper(cfg)
  print("\n" + mapper.format_table(rows, cfg))
  command = "jaxplore evaluate mapper " + " ".join(
      f"--{k.replace('_', '-')}={getattr(a, k)}" for k in (
          "checkpoint", "family", "episodes", "steps", "seed", "noise", "chunk",
          "pose_reference", "pose_input", "pose_estimator")) + (
      "" if a.scan_match else " --no-scan-match")
  common.finish(rows, command, a.csv, print_json=False)


def _evaluate_navigator(a):
  from jaxplore.bench import common
  from jaxplore.eval import navigator
  cfg = navigator.NavigatorEvalConfig(
      checkpoint=a.checkpoint, family=a.family, split=a.split, episodes=a.episodes,
      steps=a.steps, seed=a.seed, noise=a.noise, mapper_checkpoint=a.mapper_checkpoint,
      deterministic=a.deterministic)
  row, _ = navigator.evaluate_navigator(cfg, out=a.out)
  print(navigator.format_table([row]))
  command = "jaxplore evaluate navigator " + " ".join(
      f"--{k.replace('_', '-')}={getattr(a, k)}" for k in (
          "checkpoint", "family", "split", "episodes", "steps", "seed", "noise",
          "mapper_checkpoint")) + (" --deterministic" if a.deterministic else "")
  common.finish([row], command, a.csv, print_json=False)


EPISODES_FLAGS = ("agent", "mapper_checkpoint", "family", "split", "first_index", "episodes",
                  "steps", "seed", "noise", "chunk", "camera_size", "captioner_checkpoint", "beam",
                  "caption_batch", "out")
DEFAULT_EPISODES_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))), "configs", "episodes", "default.py")


def _evaluate_episodes(a):
  """`evaluate episodes`: configs/episodes/default.py (or --config), --config.KEY=VALUE, then
  flags; prints the table, appends its rows to --csv and a throughput row to
  --throughput-csv (bench.common.finish: date, commit, command)."""
  import dataclasses
  from jaxplore.bench import common
  from jaxplore.eval import episodes as ev
  from jaxplore.train import config as config_lib
  path = a.config or (DEFAULT_EPISODES_CONFIG if os.path.isfile(DEFAULT_EPISODES_CONFIG)
                      else None)
  if path is not None:
    values = config_lib.load_config(path, a.overrides).to_dict()
  else:  # an installed package without the repo's configs/: the same defaults
    values = config_lib.apply_overrides(
        __import__("ml_collections").ConfigDict(dataclasses.asdict(ev.EpisodesEvalConfig())),
        a.overrides).to_dict()
  values.update({k: getattr(a, k) for k in EPISODES_FLAGS if getattr(a, k) is not None})
  values["speakers"] = tuple(a.speakers or values.get("speakers") or ())
  cfg = ev.EpisodesEvalConfig(**values)
  sha = common.commit()    # the code that runs: read now, not when the long run ends
  result = ev.evaluate_episodes(cfg)
  print("\n" + result["table"])
  print(f"per-episode JSON: {result['out']}")
  command = ("jaxplore evaluate episodes " + " ".join(
      f"--{k.replace('_', '-')}={getattr(cfg, k)}" for k in EPISODES_FLAGS if k != "out")
      + "".join(f" --speaker={s}" for s in cfg.speakers))
  before = os.environ.get("JAXPLORE_COMMIT")
  os.environ["JAXPLORE_COMMIT"] = before or sha
  try:
    common.finish(result["rows"], command, a.csv, print_json=a.json)
    if a.throughput_csv or a.json:
      common.finish([ev.throughput_row(result)], command, a.throughput_csv, print_json=a.json)
  finally:
    if before is None:
      del os.environ["JAXPLORE_COMMIT"]


def _plot_curves(a):
  from jaxplore.report import curves
  keys = [k for k in a.keys.split(",") if k]
  print(curves.plot_curves(curves.load_runs(a.runs), a.out, keys or None, title=a.title))


def _data_views(a):
  from jaxplore.caption.views import generate_views
  path = generate_views(a.split, a.count, a.out, family=a.family, size=a.size, seed=a.seed,
                        progress=True, workers=a.workers)
  print(json.dumps(dict(out=path, images=a.count, family=a.family, split=a.split,
                        size=a.size, seed=a.seed)))


def _evaluate_captioner(a):
  from jaxplore.eval import evaluate_captioner as ev
  try:
    result = ev.run(ev.Request(checkpoint=a.checkpoint, rescore=a.rescore,
                               coco=not a.no_coco, split=a.split, beam=a.beam, data=a.data,
                               max_images=a.max_images, out=a.out, grounded=a.grounded))
  except OSError as err:   # no or a damaged checkpoint: one line, like bad input
    raise ValueError(" ".join(str(err).split())) from err
  print(ev.format_table(result))


def _options(cls, a):
  """The frozen Options dataclass `cls` of a bench from the parsed flags `a`: each field
  from the Namespace attribute of its name (lists, e.g. the --config.KEY overrides, become
  tuples). Library code takes the typed Options, never the Namespace."""
  import dataclasses
  names = [f.name for f in dataclasses.fields(cls)]
  missing = [n for n in names if not hasattr(a, n)]
  if missing:
    raise TypeError(f"{cls.__module__}.{cls.__qualname__}: no parsed flag for {missing}")
  values = {n: getattr(a, n) for n in names}
  return cls(**{n: tuple(v) if isinstance(v, list) else v for n, v in values.items()})


def _bench(name: str):
  """The `bench NAME` command: bench.NAME.main(its Options from the parsed flags)."""
  def run(a):
    import importlib
    module = importlib.import_module(f"jaxplore.bench.{name}")
    return module.main(_options(module.Options, a))
  return run


_bench_navigator = _bench("navigator")   # accepts --config.KEY=VALUE overrides


def main(argv=None):
  p = argparse.ArgumentParser(prog="jaxplore", description=__doc__)
  sub = p.add_subparsers(dest="command", required=True)

  e = sub.add_parser("explore", help="run the agent in one apartment and write a report",
                     epilog="Defaults come from configs/explore/default.py (--config FILE for "
                     "another); flags and --config.KEY=VALUE override it.")
  e.add_argument("--config", default=None, metavar="FILE",
                 help="explore config file (default configs/explore/default.py)")
  e.add_argument("--family", default=None, choices=["small", "large"])
  e.add_argument("--split", default=None, choices=["train", "val", "test"])
  e.add_argument("--index", type=int, default=None, help="apartment index within the split")
  e.add_argument("--steps", type=int, default=None, help="episode length in actions (300)")
  e.add_argument("--seed", type=int, default=None,
                 help="PRNG seed (start pose, noise, policy; 0)")
  e.add_argument("--noise", type=float, default=None,
                 help="actuation/odometry noise multiplier (0 = noise-free; 1)")
  e.add_argument("--frame-every", type=int, default=None,
                 help="steps between report frames (50)")
  e.add_argument("--out", default=None, help="report folder (default runs/explore-<time>)")
  e.add_argument("--mapper-checkpoint", default=None, metavar="DIR",
                 help="mapper + pose estimator weights: a `jaxplore train mapper` workdir; "
                      "'auto' (default) uses weights/mapper/ if it holds a checkpoint, else "
                      "'scan-match': the geometric mapper with the parameter-free "
                      "scan-matching pose estimator; 'none': the geometric mapper with raw "
                      "odometry")
  e.add_argument("--pose-input", default=None, choices=["auto", "local", "projection"],
                 help="what a checkpoint's pose estimator sees: its mapper's local maps, or "
                      "the geometric projection of the depth, registered into a second "
                      "global map (navigator_maps.NavMapConfig.pose_input); 'auto' "
                      "(default): the projection for a scan matcher without a CNN head, "
                      "else the local maps")
  e.add_argument("--captioner-checkpoint", default=None, metavar="DIR",
                 help="captioner weights (a `jaxplore train captioner` workdir) to caption the "
                      "views the speaker chooses; 'auto' (default) uses weights/captioner/ if "
                      "it holds a checkpoint; 'none' explores without captions")
  e.add_argument("--agent", default=None, metavar="DIR|frontier|random|scripted|auto",
                 help="who drives: a `jaxplore train navigator` workdir (its policies); "
                      "frontier or random (goals + the planner, greedy path following); "
                      "scripted (the depth explorer); 'auto' (default): weights/navigator/ "
                      "if it holds a checkpoint, else scripted")
  e.add_argument("--speaker", default=None, metavar="NAME[:THRESHOLD]",
                 help="the speaker policy that decides when to caption (speaker.parse_speaker: "
                      "always, depth:2.0, objects:1, activation:VALUE, novelty, "
                      "novelty:min_new=1,min_depth=1.0, verified; default: verified (its "
                      "family preset), or depth:1.0 when there is no captioner)")
  e.set_defaults(fn=_explore, overrides=[])

  s = sub.add_parser("scene", help="write an apartment's floor plan and rendered views")
  s.add_argument("--family", default="small", choices=["small", "large"])
  s.add_argument("--split", default="val", choices=["train", "val", "test"])
  s.add_argument("--index", type=int, default=0)
  s.add_argument("--views", type=int, default=4, help="number of rendered views")
  s.add_argument("--out", required=True, help="output folder")
  s.set_defaults(fn=_scene)

  d = sub.add_parser("data", help="generate datasets (views: described views for captioning)")
  dsub = d.add_subparsers(dest="dataset", required=True)
  dv = dsub.add_parser("views", help="rendered robot views + 5 ground-truth captions each, "
                       "as a COCO-format folder (images/*.png, captions.json)")
  dv.add_argument("--split", default="train", choices=["train", "val", "test"])
  dv.add_argument("--count", type=int, required=True, help="number of views (images)")
  dv.add_argument("--out", required=True, help="output folder")
  dv.add_argument("--family", default="small", choices=["small", "large"])
  dv.add_argument("--size", type=int, default=224, help="image side, pixels")
  dv.add_argument("--seed", type=int, default=0, help="dataset seed (poses, captions)")
  dv.add_argument("--workers", type=int, default=1,
                  help="parallel processes (the host half bounds it on a GPU)")
  dv.set_defaults(fn=_data_views)

  t = sub.add_parser("train", help="train a part (mapper, clip, captioner, navigator)")
  tsub = t.add_subparsers(dest="part", required=True)
  tm = tsub.add_parser(
      "mapper", help="train the mapper and the pose estimator on scripted-explorer rollouts",
      epilog="Overrides: --config.KEY=VALUE for any key of the config file, e.g. "
             "--config.optim.learning_rate=3e-4 --config.data.num_envs=8. Rerunning with "
             "the same --workdir resumes from its latest checkpoint.")
  tm.add_argument("--config", required=True, help="config file, e.g. configs/mapper/tiny.py")
  tm.add_argument("--workdir", default=None,
                  help="checkpoints + logs folder (default runs/mapper-<config name>)")
  tm.set_defaults(fn=_train_mapper, overrides=[])
  for name, fn, what in (
      ("clip", _train_clip, "train our CLIP contrastively on the described views (data "
       "folders are generated if missing; tokenizer saved in the workdir)"),
      ("captioner", _train_captioner, "train the captioner on frozen CLIP features: XE "
       "(LAMB + Noam), then optional SCST (CIDEr-D)"),
      ("navigator", _train_navigator, "train the global and local policies with PPO on "
       "one of the exploration rewards (configs/navigator/<reward>.py), end to end on "
       "the device")):
    tc = tsub.add_parser(name, help=what, epilog="Overrides: --config.KEY=VALUE for any key "
                         "of the config file. Rerunning with the same --workdir resumes "
                         "from its latest checkpoint.")
    tc.add_argument("--config", required=True, help=f"config file, e.g. configs/{name}/tiny.py")
    tc.add_argument("--workdir", default=None,
                    help=f"checkpoints + logs folder (default runs/{name}-<config name>)")
    tc.set_defaults(fn=fn, overrides=[])

  ev = sub.add_parser("evaluate", help="evaluate a trained part (captioner: COCO metrics)")
  evsub = ev.add_subparsers(dest="part", required=True)
  ec = evsub.add_parser("captioner", help="decode a split and score it: BLEU-1..4, METEOR, "
                        "ROUGE-L, CIDEr-D, CLIP-S (SPICE unavailable offline)",
                        epilog="Without Java (the COCO scorers need it): --checkpoint DIR "
                        "--no-coco here, then --rescore <its JSON> on a machine with Java.")
  ec.add_argument("--checkpoint", default=None, metavar="DIR",
                  help="a `jaxplore train captioner` workdir (latest step)")
  ec.add_argument("--no-coco", action="store_true",
                  help="decode and compute CLIP-S only (no Java needed); the JSON's COCO "
                       "metrics are null until --rescore")
  ec.add_argument("--rescore", default=None, metavar="FILE",
                  help="compute BLEU/METEOR/ROUGE-L/CIDEr-D of a --no-coco JSON (no model, no "
                       "decoding; needs Java), keeping its CLIP-S")
  ec.add_argument("--split", default="test", choices=["train", "val", "test"])
  ec.add_argument("--beam", type=int, default=3, help="beam size (1 = greedy)")
  ec.add_argument("--data", default=None, metavar="DIR",
                  help="COCO-format folder instead of the run config's data.<split>_dir")
  ec.add_argument("--max-images", type=int, default=0, help="first N views only (0 = all)")
  ec.add_argument("--grounded", type=float, default=0.0, metavar="T",
                  help="grounded decoding: captions name only objects the CLIP's object head "
                       "gives p >= T (caption.grounded; 0 = off, as Table 2; the shipped "
                       "value is weights/captioner/MANIFEST.json's 'grounded')")
  ec.add_argument("--out", default=None,
                  help="JSON path (default <checkpoint>/eval-<split>-beam<k>.json, "
                       "...-nococo.json with --no-coco; with --rescore, next to FILE without "
                       "its -nococo suffix)")
  ec.set_defaults(fn=_evaluate_captioner)

  em = evsub.add_parser("mapper", help="whole-episode map (IoU, Acc, AS) and pose quality "
                        "of the mapping pipelines on validation apartments (eval/mapper.py)")
  em.add_argument("--checkpoint", default="weights/mapper",
                  help="a `jaxplore train mapper` workdir (or shipped weights), or 'none' "
                       "for the geometric pipelines only")
  em.add_argument("--family", choices=("small", "large"), default="small")
  em.add_argument("--episodes", type=int, default=4, help="val apartments 0..N-1")
  em.add_argument("--steps", type=int, default=1000)
  em.add_argument("--seed", type=int, default=0)
  em.add_argument("--noise", type=float, default=1.0)
  em.add_argument("--chunk", type=int, default=50, help="steps per compiled scan")
  em.add_argument("--scan-match", action=argparse.BooleanOptionalAction, default=True,
                  help="also run the parameter-free scan-matching pose estimator")
  em.add_argument("--pose-reference", choices=("global", "previous"), default="global",
                  help="what the pose estimators match l_t against (navigator_maps)")
  em.add_argument("--pose-input", choices=("local", "projection"), default="projection",
                  help="what the neural pipeline's pose estimator sees: the depth projection "
                       "(default) or the mapper's local maps (navigator_maps)")
  em.add_argument("--pose-estimator", choices=("checkpoint", "scan-match"),
                  default="checkpoint",
                  help="the neural pipeline's pose estimator: the checkpoint's, or the "
                       "parameter-free scan matcher (compares mappers at equal pose)")
  em.add_argument("--csv", default=None, help="append one row per pipeline to this CSV")
  em.set_defaults(fn=_evaluate_mapper)

  en = evsub.add_parser("navigator", help="Table 1 of a trained navigator or a baseline: "
                        "IoU, Acc, AS, %%AS over whole episodes (eval/navigator.py)")
  en.add_argument("--checkpoint", required=True, metavar="DIR|frontier|random|scripted",
                  help="a `jaxplore train navigator` workdir (or weights/navigator), or a "
                       "baseline: frontier, random (goals) or scripted (depth explorer)")
  en.add_argument("--family", choices=("small", "large"), default="small")
  en.add_argument("--split", choices=("train", "val", "test"), default="val")
  en.add_argument("--episodes", type=int, default=4, help="apartments 0..N-1 of the split")
  en.add_argument("--steps", type=int, default=1000, help="steps per episode (1000: paper)")
  en.add_argument("--seed", type=int, default=0)
  en.add_argument("--noise", type=float, default=1.0)
  en.add_argument("--mapper-checkpoint", default="auto",
                  help="the mapping pipeline every agent uses (mapping.pipelines)")
  en.add_argument("--deterministic", action="store_true",
                  help="argmax actions instead of sampling (learned navigators)")
  en.add_argument("--out", default=None, help="folder for episodes.json")
  en.add_argument("--csv", default=None, help="append the table row to this CSV")
  en.set_defaults(fn=_evaluate_navigator)

  ee = evsub.add_parser("episodes", help="the speaker policies scored by the episode "
                        "description metrics (Loq, Cov, Div, CLIP-S, ED-S: Tables 3/4) over one "
                        "batched rollout (eval/episodes.py)",
                        epilog="Defaults come from configs/episodes/default.py (--config FILE "
                        "for another); flags and --config.KEY=VALUE override it.")
  ee.add_argument("--config", default=None, metavar="FILE",
                  help="episodes config file (default configs/episodes/default.py)")
  ee.add_argument("--agent", default=None,
                  help="scripted (default), frontier, random, auto (weights/navigator) or a "
                  "navigator folder")
  ee.add_argument("--mapper-checkpoint", default=None,
                  help="the map-based agents' mapper: auto (weights/mapper, default) or none "
                  "(the depth projection)")
  ee.add_argument("--speaker", dest="speakers", action="append", default=None,
                  metavar="NAME[:ARGS]",
                  help="a speaker spec, repeatable (speaker.parse_speaker: always, depth:1.5, "
                       "objects:2, activation:paper5.0, activation:q0.5, novelty, "
                       "novelty:min_new=1,min_depth=1.0); default: the table's rows")
  ee.add_argument("--family", default=None, choices=["small", "large"])
  ee.add_argument("--split", default=None, choices=["train", "val", "test"])
  ee.add_argument("--first-index", type=int, default=None, help="first apartment index (0)")
  ee.add_argument("--episodes", type=int, default=None, help="apartments, one episode each (4)")
  ee.add_argument("--steps", type=int, default=None, help="actions per episode (1000)")
  ee.add_argument("--seed", type=int, default=None, help="PRNG seed (0)")
  ee.add_argument("--noise", type=float, default=None, help="actuation/odometry noise scale (1)")
  ee.add_argument("--chunk", type=int, default=None, help="steps per compiled scan (50)")
  ee.add_argument("--camera-size", type=int, default=None,
                  help="square camera side in pixels (0 = the env's 128)")
  ee.add_argument("--captioner-checkpoint", default=None, metavar="DIR",
                  help="'auto' (weights/captioner/) or a `jaxplore train captioner` workdir")
  ee.add_argument("--beam", type=int, default=None, help="beam size (1 = greedy; default 1)")
  ee.add_argument("--caption-batch", type=int, default=None,
                  help="views per CLIP / decoder call (64)")
  ee.add_argument("--out", default=None,
                  help="folder for the per-episode JSON (default runs/episodes-<family>-"
                       "<split>-<time>)")
  ee.add_argument("--csv", default=None, help="append the table's rows to this CSV")
  ee.add_argument("--throughput-csv", default=None,
                  help="append one throughput row (episodes/s, captions/s) to this CSV")
  ee.add_argument("--json", action="store_true",
                  help="print the rows and the throughput row as JSON")
  ee.set_defaults(fn=_evaluate_episodes, overrides=[])

  pl = sub.add_parser("plot", help="pictures of finished runs (curves: learning curves)")
  plsub = pl.add_subparsers(dest="picture", required=True)
  pc = plsub.add_parser("curves", help="the metrics.jsonl of training runs as one PNG: a "
                        "panel per metric, a line per run")
  pc.add_argument("runs", nargs="+", metavar="RUN",
                  help="training --workdir folders (or their metrics.jsonl files)")
  pc.add_argument("--keys", default="",
                  help="comma-separated metrics (default: every logged metric but timings)")
  pc.add_argument("--out", default="curves.png", help="PNG path to write")
  pc.add_argument("--title", default=None, help="figure title")
  pc.set_defaults(fn=_plot_curves)

  b = sub.add_parser("bench", help="throughput benchmarks (see benchmarks/README.md)")
  bsub = b.add_subparsers(dest="target", required=True)
  be = bsub.add_parser("env", help="env-steps/s: physics, rendering, full step, and peers")
  be.add_argument("--batch", default="1,16,256", help="comma-separated batch sizes")
  be.add_argument("--steps", type=int, default=20, help="timed env steps per measurement")
  be.add_argument("--family", default="small", choices=["small", "large"])
  be.add_argument("--peers", action="store_true", help="also time the MuJoCo C peers")
  be.add_argument("--box-budget", type=int, default=0,
                  help="render only the K nearest hittable boxes per frame (0 = all, exact)")
  be.add_argument("--peer-threads", type=int, default=0, help="rollout threads (0 = all cores)")
  be.add_argument("--csv", default=None, help="append rows to this CSV")
  be.add_argument("--json", action="store_true", help="print machine-readable results")
  be.set_defaults(fn=_bench("env"))
  bn = bsub.add_parser("navigator", help="end-to-end navigator training frames/s by stage "
                       "(env, mapping, navigator, rewards, PPO), compile time apart")
  bn.add_argument("--batch", default="16,64", help="comma-separated batch sizes (envs)")
  bn.add_argument("--steps", type=int, default=100, help="env steps per call (x25)")
  bn.add_argument("--modes", default="env,mapping,eval,collect,train",
                  help="comma-separated subset of env,mapping,eval,collect,train")
  bn.add_argument("--mapper", default="auto",
                  help="mapping pipeline: auto (weights/mapper), scan-match, none or DIR")
  bn.add_argument("--config", default="configs/navigator/default.py",
                  help="navigator config (its reward, grid, planner, PPO settings); "
                  "--config.KEY=VALUE overrides its keys")
  bn.add_argument("--calls", type=int, default=2, help="timed calls per point")
  bn.add_argument("--devices", default="",
                  help="scaling mode (bench.scaling): comma-separated device counts, e.g. "
                  "1,2,4,8; --batch is then per device, rows go to "
                  "benchmarks/results/scaling.csv (or --csv)")
  bn.add_argument("--profile", default=None,
                  help="scaling mode: trace each point into this folder and print its "
                  "device-time breakdown")
  bn.add_argument("--profile-calls", type=int, default=1, help="traced calls per point")
  bn.add_argument("--csv", default=None, help="append rows to this CSV")
  bn.add_argument("--json", action="store_true", help="print machine-readable results")
  bn.set_defaults(fn=_bench_navigator, overrides=[])
  bp = bsub.add_parser("planner", help="plans/s of the on-device planner vs scikit-fmm and "
                       "pyastar2d on the same apartment problems")
  bp.add_argument("--batch", default="1,64,1024", help="comma-separated batch sizes (plans)")
  bp.add_argument("--crop", type=int, default=256, help="planning window side, cells")
  bp.add_argument("--family", default="small", choices=["small", "large"])
  bp.add_argument("--methods", default="wavefront",
                  help="comma-separated subset of wavefront,sweep (distance-field methods)")
  bp.add_argument("--unroll", type=int, default=8, help="wavefront steps between stop checks")
  bp.add_argument("--peers", default="scikit-fmm,pyastar2d",
                  help="comma-separated CPU planners timed on the same problems ('' = none)")
  bp.add_argument("--peer-workers", type=int, default=0, help="peer processes (0 = all cores)")
  bp.add_argument("--scenes", type=int, default=16, help="distinct apartments over the batch")
  bp.add_argument("--repeats", type=int, default=3, help="timed calls per point")
  bp.add_argument("--warmup", type=int, default=1, help="untimed calls after compiling")
  bp.add_argument("--seed", type=int, default=0, help="seed of the agent and goal cells")
  bp.add_argument("--csv", default=None, help="append rows to this CSV")
  bp.add_argument("--json", action="store_true", help="print machine-readable results")
  bp.set_defaults(fn=_bench("planner"))
  bm = bsub.add_parser("mapper", help="frames/s + MFU: mapping inference and its train step")
  bm.add_argument("--batch", default="1,16,256", help="comma-separated batch sizes")
  bm.add_argument("--steps", type=int, default=20, help="timed steps per measurement")
  bm.add_argument("--width", type=float, default=1.0, help="model channel multiplier")
  bm.add_argument("--modes", default="geometric,scan-match,neural,train",
                  help="comma-separated subset of geometric,scan-match,neural,train and "
                  "neural-cnn,train-cnn (the pose estimator without scan matching)")
  bm.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"],
                  help="mapper / pose compute dtype")
  bm.add_argument("--csv", default=None, help="append rows to this CSV")
  bm.add_argument("--json", action="store_true", help="print machine-readable results")
  bm.add_argument("--profile", default=None,
                  help="trace each point into this folder and print its device-time breakdown")
  bm.add_argument("--profile-calls", type=int, default=3, help="traced calls per point")
  bm.set_defaults(fn=_bench("mapper"))
  bc = bsub.add_parser("captioner", help="tokens/s + MFU of the XE train step; captions/s "
                       "of greedy and beam decoding")
  bc.add_argument("--batch", default="1,64,1024", help="comma-separated batch sizes (captions)")
  bc.add_argument("--steps", type=int, default=10, help="timed calls per measurement")
  bc.add_argument("--modes", default="train,greedy,beam",
                  help="comma-separated subset of train,greedy,beam")
  bc.add_argument("--size", default="tiny", choices=["tiny", "small", "base"],
                  help="the paper's captioner preset")
  bc.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"],
                  help="compute dtype (parameters stay float32)")
  bc.add_argument("--beam", type=int, default=3, help="beam size of mode beam")
  bc.add_argument("--tokens", type=int, default=49,
                  help="visual tokens N per image (49 = a ViT-B/32 CLIP's 7x7 grid at 224)")
  bc.add_argument("--feature-dim", type=int, default=768, help="visual feature width F")
  bc.add_argument("--max-len", type=int, default=24, help="caption length in tokens")
  bc.add_argument("--vocab", type=int, default=4000, help="vocabulary size")
  bc.add_argument("--d-model", type=int, default=0, help="override the preset's width (0: keep)")
  bc.add_argument("--heads", type=int, default=0, help="override the preset's heads (0: keep)")
  bc.add_argument("--layers", type=int, default=0,
                  help="override the preset's decoder layers (0: keep; the encoder has 3)")
  bc.add_argument("--csv", default=None, help="append rows to this CSV")
  bc.add_argument("--json", action="store_true", help="print machine-readable results")
  bc.add_argument("--profile", default=None,
                  help="trace each point into this folder and print its device-time breakdown")
  bc.add_argument("--profile-calls", type=int, default=3, help="traced calls per point")
  bc.add_argument("--devices", default="",
                  help="scaling mode (bench.scaling): XE train tokens/s on each of these "
                  "device counts, e.g. 1,2,4,8; --batch is then per device, rows go to "
                  "benchmarks/results/scaling.csv (or --csv)")
  bc.set_defaults(fn=_bench("captioner"))

  a, unknown = p.parse_known_args(argv)
  if unknown:
    if getattr(a, "fn", None) not in (_explore, _train_mapper, _train_clip,
                                      _train_captioner, _train_navigator,
                                      _evaluate_episodes, _bench_navigator) or any(
        not u.startswith("--config.") for u in unknown):
      p.error(f"unrecognized arguments: {' '.join(unknown)}")
    a.overrides = unknown
  try:
    if a.command in ("train", "evaluate", "bench") and not getattr(a, "rescore", None):
      # Several processes (hosts) when the coordinator variables ask for it; before any
      # JAX computation (jaxplore.parallel). A --rescore runs no JAX, and imports none.
      from jaxplore import parallel
      parallel.initialize()
    a.fn(a)
  except (ValueError, TypeError) as err:
    print(f"jaxplore {a.command}: error: {err}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
