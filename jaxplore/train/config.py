"""Config files (`get_config()` in a Python file) and `--config.a.b=value` overrides.

    cfg = load_config("configs/mapper/tiny.py", ["--config.optim.learning_rate=3e-4"])

Config files derive from one base per family (`load_base`: configs/mapper/default.py,
configs/clip/default.py, configs/captioner/clip_tiny.py) and override what differs.

No absl flags: the file is imported with importlib and its `get_config()` called; each
override must name an existing key (an unknown key is refused with the valid keys at that
level) and its value is parsed to the type of the current value (int, float, bool, str,
tuple/list via Python literal syntax; None-valued keys take any literal).
"""
from __future__ import annotations

import ast
import importlib.util
import os
from typing import Sequence

import ml_collections


def load_config_file(path: str) -> ml_collections.ConfigDict:
  """Imports `path` and returns its get_config() (a ConfigDict)."""
  if not os.path.isfile(path):
    raise ValueError(f"config file {path!r} does not exist (e.g. configs/mapper/tiny.py)")
  spec = importlib.util.spec_from_file_location("_jaxplore_config", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_config"):
    raise ValueError(f"config file {path!r} has no get_config() function")
  cfg = module.get_config()
  if not isinstance(cfg, ml_collections.ConfigDict):
    raise ValueError(f"{path}: get_config() must return an ml_collections.ConfigDict")
  return cfg


def load_base(config_file: str, name: str) -> ml_collections.ConfigDict:
  """get_config() of the config file `name` next to `config_file`, unlocked to override.

      def get_config():              # in configs/mapper/tiny.py
        c = load_base(__file__, "default.py")
        c.total_steps = 8
        return c.lock()

  Config files are loaded by path, not imported as a package, so a config finds its base by
  its own `__file__`: this works from any working directory.
  """
  here = os.path.dirname(os.path.abspath(config_file))
  return load_config_file(os.path.join(here, name)).unlock()


def _parse(name: str, text: str, current):
  if isinstance(current, bool):
    low = text.lower()
    if low in ("true", "1", "yes"):
      return True
    if low in ("false", "0", "no"):
      return False
    raise ValueError(f"--config.{name}={text!r}: expected a bool (true/false)")
  if isinstance(current, int):
    try:
      return int(text)
    except ValueError:
      raise ValueError(f"--config.{name}={text!r}: expected an int") from None
  if isinstance(current, float):
    try:
      return float(text)
    except ValueError:
      raise ValueError(f"--config.{name}={text!r}: expected a float") from None
  if isinstance(current, str):
    return text
  try:
    value = ast.literal_eval(text)
  except (ValueError, SyntaxError):
    if current is None:
      return text
    raise ValueError(f"--config.{name}={text!r}: expected a Python literal of type "
                     f"{type(current).__name__}") from None
  if isinstance(current, (tuple, list)):
    if not isinstance(value, (tuple, list)):
      raise ValueError(f"--config.{name}={text!r}: expected a tuple, e.g. (32,64)")
    return type(current)(value)
  return value


def apply_overrides(cfg: ml_collections.ConfigDict,
                    overrides: Sequence[str]) -> ml_collections.ConfigDict:
  """Applies `--config.a.b=value` strings to `cfg` in place (and returns it)."""
  for item in overrides:
    if not item.startswith("--config.") or "=" not in item:
      raise ValueError(f"override {item!r} must look like --config.key=value")
    name, text = item[len("--config."):].split("=", 1)
    parts = name.split(".")
    node = cfg
    for i, part in enumerate(parts):
      if not isinstance(node, ml_collections.ConfigDict) or part not in node:
        where = ".".join(parts[:i]) or "<top level>"
        keys = sorted(node.keys()) if isinstance(node, ml_collections.ConfigDict) else []
        raise ValueError(f"unknown config key --config.{name}: {where} has no key {part!r}; "
                         f"valid keys there: {', '.join(keys)}")
      if i < len(parts) - 1:
        node = node[part]
    current = node[parts[-1]]
    if isinstance(current, ml_collections.ConfigDict):
      raise ValueError(f"--config.{name} is a group; set one of its keys: "
                       f"{', '.join(sorted(current.keys()))}")
    value = _parse(name, text, current)
    with node.unlocked():
      node[parts[-1]] = value
  return cfg


def load_config(path: str, overrides: Sequence[str] = ()) -> ml_collections.ConfigDict:
  """get_config() of `path` with `overrides` applied; the result is locked."""
  cfg = apply_overrides(load_config_file(path), overrides)
  cfg.lock()
  return cfg
