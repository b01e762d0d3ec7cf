"""The benches take typed Options: `jaxplore bench NAME` builds them from its flags (same names
and defaults), they validate themselves, and the CSV command is built from their fields."""
import dataclasses
import importlib

import pytest

from jaxplore import cli
from jaxplore.bench import common

BENCHES = ("env", "navigator", "planner", "mapper", "captioner")
NOT_FLAGS = {"command", "target", "fn"}   # the parser's own attributes


def _parse(monkeypatch, name: str, *argv: str):
  """(the parsed Namespace's attributes, the Options bench NAME's main got) of
  `jaxplore bench NAME ARGV` with main replaced (nothing runs)."""
  module = importlib.import_module(f"jaxplore.bench.{name}")
  got = {}
  real = cli._options

  def spy(cls, a):
    got["flags"] = dict(vars(a))
    return real(cls, a)
  monkeypatch.setattr(cli, "_options", spy)
  monkeypatch.setattr(module, "main", lambda opts: got.__setitem__("opts", opts))
  assert cli.main(["bench", name, *argv]) == 0
  return got["flags"], got["opts"]


@pytest.mark.parametrize("name", BENCHES)
def test_options_are_the_flags_with_their_defaults(monkeypatch, name):
  module = importlib.import_module(f"jaxplore.bench.{name}")
  flags, opts = _parse(monkeypatch, name)
  assert type(opts) is module.Options
  assert dataclasses.is_dataclass(opts) and module.Options.__dataclass_params__.frozen
  fields = {f.name for f in dataclasses.fields(module.Options)}
  assert set(flags) - NOT_FLAGS == fields            # exactly the subparser's flags
  assert opts == module.Options()                    # the same defaults
  with pytest.raises(dataclasses.FrozenInstanceError):
    opts.batch = "1"


def test_navigator_takes_config_overrides(monkeypatch):
  _, opts = _parse(monkeypatch, "navigator", "--batch", "8", "--config.ppo.epochs=1",
                   "--config.family=large")
  assert opts.batch == "8"
  assert opts.overrides == ("--config.ppo.epochs=1", "--config.family=large")
  from jaxplore.bench import navigator
  assert navigator.Options(overrides=["--config.a=1"]).overrides == ("--config.a=1",)
  with pytest.raises(ValueError, match="overrides"):
    navigator.Options(overrides=("ppo.epochs=1",))
  with pytest.raises(ValueError, match="overrides"):
    navigator.Options(overrides="--config.a=1")


def test_only_navigator_accepts_config_overrides(capsys):
  with pytest.raises(SystemExit) as exit_:
    cli.main(["bench", "env", "--config.steps=1"])
  assert exit_.value.code == 2
  assert "unrecognized arguments: --config.steps=1" in capsys.readouterr().err


@pytest.mark.parametrize("name, kwargs, flag", [
    ("env", dict(batch="0"), "--batch"),
    ("env", dict(batch="1,x"), "--batch"),
    ("env", dict(steps=0), "--steps"),
    ("env", dict(family="medium"), "--family"),
    ("env", dict(box_budget=-1), "--box-budget"),
    ("env", dict(peer_threads=-1), "--peer-threads"),
    ("navigator", dict(batch=""), "--batch"),
    ("navigator", dict(steps=30), "--steps"),
    ("navigator", dict(modes="env,fly"), "--modes"),
    ("navigator", dict(calls=0), "--calls"),
    ("navigator", dict(devices="0,2"), "--devices"),
    ("navigator", dict(profile="/tmp/p", profile_calls=0), "--profile-calls"),
    ("planner", dict(methods=""), "--methods"),
    ("planner", dict(methods="wavefront,dijkstra"), "--methods"),
    ("planner", dict(family="huge"), "--family"),
    ("planner", dict(repeats=0), "--repeats"),
    ("planner", dict(warmup=-1), "--warmup"),
    ("planner", dict(scenes=0), "--scenes"),
    ("planner", dict(peers="scikit-fmm,dstar"), "--peers"),
    ("planner", dict(peer_workers=-2), "--peer-workers"),
    ("mapper", dict(steps=0), "--steps"),
    ("mapper", dict(width=0.0), "--width"),
    ("mapper", dict(modes="neural,sonar"), "--modes"),
    ("mapper", dict(dtype="float16"), "--dtype"),
    ("mapper", dict(profile="/tmp/p", profile_calls=0), "--profile-calls"),
    ("captioner", dict(beam=1), "--beam"),
    ("captioner", dict(vocab=3), "--vocab"),
    ("captioner", dict(size="huge"), "--size"),
    ("captioner", dict(dtype="int8"), "--dtype"),
    ("captioner", dict(heads=-1), "--heads"),
    ("captioner", dict(modes="train,sample"), "--modes"),
    ("captioner", dict(devices="x"), "--devices"),
])
def test_bad_options_name_the_flag(name, kwargs, flag):
  module = importlib.import_module(f"jaxplore.bench.{name}")
  with pytest.raises(ValueError, match=flag):
    module.Options(**kwargs)


def test_cli_reports_bad_options_as_an_error(capsys):
  assert cli.main(["bench", "planner", "--repeats", "0"]) == 2
  err = capsys.readouterr().err
  assert "jaxplore bench: error: --repeats=0 must be >= 1" in err


def test_options_parse_their_lists():
  from jaxplore.bench import captioner, mapper, navigator, planner
  assert common.batch_sizes(" 1, 64 ,1024,") == [1, 64, 1024]
  assert navigator.Options(batch="8,32", modes="env,train").batches == [8, 32]
  assert navigator.Options(modes="env,train").mode_list == ["env", "train"]
  assert mapper.Options(modes="neural-cnn").mode_list == ["neural-cnn"]
  assert planner.Options(peers="").peer_list == []
  assert planner.Options(methods="sweep,wavefront").method_list == ["sweep", "wavefront"]
  assert captioner.Options(batch="2").batches == [2]


def test_commands_keep_the_recorded_format():
  """The CSV command of each bench's defaults, as the Namespace-built strings were."""
  from jaxplore.bench import captioner, env, planner
  assert common.command("env", env.Options(peers=True, box_budget=64),
                        ("batch", "steps", "family", "peers", "box_budget"), dashes=False) == (
      "jaxplore bench env --batch=1,16,256 --steps=20 --family=small --peers=True "
      "--box_budget=64")
  assert common.command("planner", planner.Options(peers=""), planner.COMMAND_FLAGS,
                        omit=lambda k, v: v in (None, "")) == (
      "jaxplore bench planner --batch=1,64,1024 --crop=256 --family=small "
      "--methods=wavefront --unroll=8 --peer-workers=0 --scenes=16 --repeats=3 --warmup=1 "
      "--seed=0")
  p = captioner.PRESET_OVERRIDES
  assert common.command("captioner", captioner.Options(heads=2), ("batch", "size", *p),
                        omit=lambda k, v: k in p and not v) == (
      "jaxplore bench captioner --batch=1,64,1024 --size=tiny --heads=2")
