"""Speakers by name: the registry, spec strings (`--speaker NAME[:ARGS]`) and the paper's presets.

Spec grammar (whitespace ignored):
    NAME                     defaults                       always, novelty, verified
    NAME:VALUE               the speaker's main threshold   depth:1.5, objects:2, activation:0.31
    NAME:KEY=VALUE[,...]     named settings                 novelty:min_new=1,min_depth=1.0
  activation also takes, given `activation_values` (our activations over an episode set):
    activation:qP            the P-quantile of them (0 <= P <= 1): fires on ~(1 - P) of views
    activation:paperA        the paper's A (4.5, 5.0, 5.5) mapped by quantile matching
                             (`activation.calibrate_activation` for the family)

Main thresholds: depth min_depth (metres), objects min_objects (instances), activation
min_activation (our encoder's scale), novelty min_new (new categories), verified min_clip_s
(CLIP-S of a spoken draft).

Defaults: a speaker's dataclass defaults, except verified, whose defaults are the family's
preset (`verified.PRESETS`); settings given in the spec override them.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

from jaxplore.speaker import activation as act_lib
from jaxplore.speaker import policies, verified

SPEAKERS: dict[str, type[policies.Speaker]] = {
    cls.name: cls for cls in (policies.Always, policies.Depth, policies.Objects,
                              policies.Activation, policies.Novelty, verified.Verified)}
_MAIN: dict[str, str] = {"depth": "min_depth", "objects": "min_objects",
                         "activation": "min_activation", "novelty": "min_new",
                         "verified": "min_clip_s"}
# Family presets of a speaker's settings (the others use their dataclass defaults).
_PRESETS: dict[str, dict[str, dict[str, object]]] = {"verified": verified.PRESETS}

# The paper's thresholds per family (Sec. IV-B): small <-> Gibson, large <-> MP3D.
PAPER_THRESHOLDS: dict[str, dict[str, tuple[float, ...]]] = {
    "small": {"depth": (1.0, 1.5, 2.0), "objects": (1, 2, 3), "activation": act_lib.PAPER_A},
    "large": {"depth": (1.0, 2.0, 3.0), "objects": (1, 3, 5), "activation": act_lib.PAPER_A},
}


def register(cls: type[policies.Speaker]) -> type[policies.Speaker]:
  """Adds a speaker class (a frozen dataclass of `policies.Speaker` with a unique `name`)."""
  if not cls.name or cls.name in SPEAKERS:
    raise ValueError(f"speaker name {cls.name!r} is empty or already registered")
  SPEAKERS[cls.name] = cls
  return cls


def _check_family(family: str) -> None:
  if family not in PAPER_THRESHOLDS:
    raise ValueError(f"family={family!r}: expected one of {sorted(PAPER_THRESHOLDS)}")


def paper_specs(family: str) -> list[str]:
  """The ten speaker rows of the paper's Table 3 (small) or 4 (large), as spec strings:
  always, three depth, three objects and three activation thresholds (paperA forms, which
  need `activation_values` to parse)."""
  _check_family(family)
  t = PAPER_THRESHOLDS[family]
  return (["always"] + [f"depth:{policies.fmt(d)}" for d in t["depth"]]
          + [f"objects:{o}" for o in t["objects"]]
          + [f"activation:paper{policies.fmt(a)}" for a in t["activation"]])


def _convert(speaker: str, key: str, raw: str, kind) -> object:
  """Parses one setting's text as the field's type, or raises naming it."""
  where = f"speaker {speaker!r} setting {key!r}"
  if kind is bool or kind == "bool":
    low = raw.lower()
    if low in ("1", "true", "yes", "on"):
      return True
    if low in ("0", "false", "no", "off"):
      return False
    raise ValueError(f"{where}: expected a boolean (1/0/true/false), got {raw!r}")
  if kind is int or kind == "int":
    try:
      value = float(raw)
    except ValueError:
      raise ValueError(f"{where}: expected an integer, got {raw!r}") from None
    if not value.is_integer():
      raise ValueError(f"{where}: expected an integer, got {raw!r}")
    return int(value)
  try:
    value = float(raw)
  except ValueError:
    raise ValueError(f"{where}: expected a number, got {raw!r}") from None
  if not math.isfinite(value):
    raise ValueError(f"{where}: expected a finite number, got {raw!r}")
  return value


# Valid ranges, checked after conversion: (predicate, description).
_RANGES: dict[str, tuple[Callable[[object], bool], str]] = {
    "min_depth": (lambda v: v >= 0, ">= 0 metres"),
    "min_objects": (lambda v: v >= 1, ">= 1 object"),
    "min_new": (lambda v: v >= 1, ">= 1 new category"),
    "fraction": (lambda v: 0 < v <= 1, "in (0, 1] of the image"),
    "max_mentions": (lambda v: 1 <= v <= 8, "in 1..8 categories"),
    "min_object": (lambda v: 0 <= v <= 1, "in [0, 1] of the image"),
    "ground_fraction": (lambda v: 0 < v <= 1, "in (0, 1] of the image"),
    "max_ungrounded": (lambda v: v >= 0, ">= 0 landmarks"),
    "min_clip_s": (lambda v: 0 <= v <= 2.5, "in [0, 2.5] (CLIP-S, w = 2.5)"),
    "repeat_clip_s": (lambda v: v >= 0, ">= 0 (CLIP-S; above 2.5: repeats never speak)"),
}


def _activation_threshold(raw: str, family: str, values) -> float | None:
  """The q/paper forms of an activation threshold, or None for a plain number."""
  if raw.startswith("q") or raw.startswith("paper"):
    form = "q" if raw.startswith("q") else "paper"
    if values is None:
      raise ValueError(
          f"speaker 'activation:{raw}' is relative to our encoder's activations: pass "
          "activation_values (the activations of an episode set's views) or give a raw "
          "threshold such as activation:0.25")
    num = raw[len(form):]
    try:
      x = float(num)
    except ValueError:
      raise ValueError(f"speaker 'activation:{raw}': expected {form}<number>, got {raw!r}") \
          from None
    if form == "q":
      if not 0.0 <= x <= 1.0:
        raise ValueError(f"speaker 'activation:{raw}': the quantile must lie in [0, 1]")
      import numpy as np

      v = np.asarray(values, np.float64).reshape(-1)
      if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError("activation_values: expected finite activations, got "
                         f"{v.size} values ({int(np.sum(~np.isfinite(v)))} not finite)")
      return float(np.quantile(v, x))
    table = act_lib.calibrate_activation(values, family)
    if x not in table:
      raise ValueError(f"speaker 'activation:{raw}': the paper's A is one of "
                       f"{list(act_lib.PAPER_A)}, got {x:g}")
    return table[x]
  return None


def parse_speaker(spec: str, family: str = "small",
                  activation_values: Sequence[float] | None = None) -> policies.Speaker:
  """A speaker from its spec string (module docstring).

  Args:
    spec: e.g. 'always', 'depth:1.5', 'objects:2', 'activation:q0.5', 'activation:paper5.0',
      'novelty', 'novelty:min_new=1,min_depth=1.0,rooms=1', 'verified', 'verified:1.8'.
    family: 'small' or 'large' (the paperA activation form and verified's presets).
    activation_values: our activations over an episode set (for the q / paper forms).

  Raises:
    ValueError: naming the spec, what was expected and what was got.
  """
  _check_family(family)
  if not isinstance(spec, str) or not spec.strip():
    raise ValueError(f"speaker spec: expected 'NAME[:ARGS]' with NAME in {sorted(SPEAKERS)}, "
                     f"got {spec!r}")
  text = "".join(spec.split())
  name, _, args = text.partition(":")
  name = name.lower()
  if name not in SPEAKERS:
    raise ValueError(f"speaker {spec!r}: unknown name {name!r}; expected one of "
                     f"{sorted(SPEAKERS)}")
  cls = SPEAKERS[name]
  fields = {f.name: f for f in dataclasses.fields(cls)}
  kwargs: dict[str, object] = {}
  preset = dict(_PRESETS.get(name, {}).get(family, {}))
  if args:
    items = args.split(",")
    if len(items) == 1 and "=" not in items[0]:
      main = _MAIN.get(name)
      if main is None:
        raise ValueError(f"speaker {spec!r}: {name!r} takes no threshold")
      items = [f"{main}={items[0]}"]
    for item in items:
      key, eq, raw = item.partition("=")
      if not eq or not key or not raw:
        raise ValueError(f"speaker {spec!r}: expected KEY=VALUE settings separated by ',', "
                         f"got {item!r}")
      if key not in fields:
        raise ValueError(f"speaker {spec!r}: {name!r} has no setting {key!r}; its settings "
                         f"are {sorted(fields)}")
      if key in kwargs:
        raise ValueError(f"speaker {spec!r}: setting {key!r} given twice")
      value = None
      if name == "activation" and key == "min_activation":
        value = _activation_threshold(raw, family, activation_values)
      if value is None:
        value = _convert(name, key, raw, fields[key].type)
      ok = _RANGES.get(key)
      if ok is not None and not ok[0](value):
        raise ValueError(f"speaker {spec!r}: {key} must be {ok[1]}, got {raw!r}")
      kwargs[key] = value
  elif name == "activation":
    raise ValueError(f"speaker {spec!r}: activation needs a threshold: activation:VALUE, "
                     "activation:qP or activation:paperA")
  return cls(**{**preset, **kwargs})
