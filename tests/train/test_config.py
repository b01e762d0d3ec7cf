"""Config files and --config.key=value overrides."""
import pytest

from jaxplore.train import config as config_lib

TINY = "configs/mapper/tiny.py"


def test_overrides_are_typed_and_applied():
  cfg = config_lib.load_config(TINY, ["--config.optim.learning_rate=3e-4",
                                      "--config.data.num_envs=3",
                                      "--config.tensorboard=false",
                                      "--config.mapper.unet_channels=(16,32)",
                                      "--config.optim.max_grad_norm=inf"])
  assert cfg.optim.learning_rate == 3e-4 and isinstance(cfg.data.num_envs, int)
  assert cfg.data.num_envs == 3 and cfg.tensorboard is False
  assert cfg.mapper.unet_channels == (16, 32)
  assert cfg.optim.max_grad_norm == float("inf")
  with pytest.raises(AttributeError):  # the result is locked: no new keys by accident
    cfg.new_key = 1


def test_unknown_key_fails_clearly():
  with pytest.raises(ValueError, match=r"unknown config key --config.foo.*valid keys there"):
    config_lib.load_config(TINY, ["--config.foo=1"])
  with pytest.raises(ValueError, match=r"optim has no key 'lr'.*learning_rate"):
    config_lib.load_config(TINY, ["--config.optim.lr=1"])


def test_bad_values_fail_clearly():
  with pytest.raises(ValueError, match="expected an int"):
    config_lib.load_config(TINY, ["--config.data.num_envs=2.5"])
  with pytest.raises(ValueError, match="expected a bool"):
    config_lib.load_config(TINY, ["--config.tensorboard=maybe"])
  with pytest.raises(ValueError, match="is a group"):
    config_lib.load_config(TINY, ["--config.optim=1"])
  with pytest.raises(ValueError, match="must look like"):
    config_lib.load_config(TINY, ["--config.seed"])
  with pytest.raises(ValueError, match="does not exist"):
    config_lib.load_config("configs/mapper/nope.py")


def test_cli_refuses_unknown_override(capsys):
  from jaxplore import cli
  assert cli.main(["train", "mapper", "--config", TINY, "--config.foo=1"]) == 2
  assert "unknown config key --config.foo" in capsys.readouterr().err


def test_default_config_builds():
  from jaxplore.train import mapper
  parts = mapper.build_configs(config_lib.load_config("configs/mapper/default.py"))
  assert parts["mapper"].local.size == 101 and parts["updates_per_rollout"] == 16
  with pytest.raises(ValueError, match="batch_size=3 must divide"):
    mapper.build_configs(config_lib.load_config(TINY, ["--config.batch_size=3"]))


def _decode(v):
  """The tagged JSON of config_values.json -> Python values (tuples and floats exact)."""
  if isinstance(v, dict):
    if "__configdict__" in v:
      return {k: _decode(x) for k, x in v["__configdict__"]}
    if "__tuple__" in v:
      return tuple(_decode(x) for x in v["__tuple__"])
    if "__list__" in v:
      return [_decode(x) for x in v["__list__"]]
    if "__float__" in v:
      return float(v["__float__"])
  return v


def _typed(x):
  """A config as nested dicts of (type name, value): 1 and 1.0, (1,) and [1] differ."""
  import ml_collections
  if isinstance(x, (dict, ml_collections.ConfigDict)):
    return {k: _typed(x[k]) for k in x.keys()}
  if isinstance(x, (tuple, list)):
    return (type(x).__name__, [_typed(v) for v in x])
  return (type(x).__name__, x)


def test_configs_derive_from_a_base_with_the_values_they_had(tmp_path, monkeypatch):
  # config_values.json holds every config file's values as they were before the files
  # derived from one base per family; loading must not depend on the working directory.
  import json
  import os
  here = os.path.dirname(os.path.abspath(__file__))
  root = os.path.dirname(os.path.dirname(here))
  with open(os.path.join(here, "config_values.json")) as f:
    recorded = json.load(f)
  monkeypatch.chdir(tmp_path)
  for rel, values in recorded.items():
    cfg = config_lib.load_config_file(os.path.join(root, rel))
    assert cfg.is_locked, rel
    assert _typed(cfg) == _typed(_decode(values)), rel
  for family, base in (("mapper", "default.py"), ("clip", "default.py"),
                       ("captioner", "clip_tiny.py")):
    for name in os.listdir(os.path.join(root, "configs", family)):
      if name.endswith(".py") and name != base:   # derived, not copied
        with open(os.path.join(root, "configs", family, name)) as f:
          assert "load_base(__file__" in f.read(), (family, name)
