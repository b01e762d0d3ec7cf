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
