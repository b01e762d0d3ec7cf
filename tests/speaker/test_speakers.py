"""Speaker policies on hand-made observations, spec parsing, activation and its calibration."""
import functools
import types as pytypes

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore import speaker as S
from jaxplore.caption import clip as clip_lib
from jaxplore.scenes import catalog

CHAIR, BED, SOFA = (catalog.CATEGORY_ID[n] for n in ("chair", "bed", "couch"))
BEDROOM, KITCHEN = catalog.ROOM_ID["bedroom"], catalog.ROOM_ID["kitchen"]


def make_input(depth=2.0, fractions=(), room=-1, activation=0.0, side=4):
  """A SpeakerInput: constant depth (or a given [H, W] array), instances 1.. with
  (category, fraction) pairs; instance 0 is 'no object'."""
  cats = np.zeros(8, np.int32)
  frac = np.zeros(8, np.float32)
  for k, (c, f) in enumerate(fractions):
    cats[k + 1], frac[k + 1] = c, f
  d = np.full((side, side), depth, np.float32) if np.isscalar(depth) else np.asarray(
      depth, np.float32)
  return S.SpeakerInput(depth=jnp.asarray(d), visible_fraction=jnp.asarray(frac),
                        instance_category=jnp.asarray(cats), room=jnp.int32(room),
                        activation=jnp.float32(activation))


def stack(inputs):
  return jax.tree.map(lambda *x: jnp.stack(x), *inputs)


def fire_pattern(speaker, inputs):
  spoke, state = jax.jit(lambda x: S.speak_over(speaker, x, jax.random.key(0)))(stack(inputs))
  return [bool(b) for b in spoke], state


def test_always_fires_every_step():
  pattern, state = fire_pattern(S.parse_speaker("always"), [make_input(0.0)] * 5)
  assert pattern == [True] * 5
  assert int(state.spoken) == 5 and int(state.steps) == 5 and int(state.last_spoken) == 4


def test_depth_threshold_and_no_return_pixels():
  sp = S.parse_speaker("depth:1.5")
  assert sp == S.Depth(min_depth=1.5)
  half_zero = np.zeros((4, 4), np.float32)
  half_zero[:2] = 2.0                       # mean of the return pixels is 2.0 m
  frames = [make_input(1.49), make_input(1.5), make_input(1.51), make_input(half_zero),
            make_input(0.0)]
  pattern, state = fire_pattern(sp, frames)
  assert pattern == [False, True, True, True, False]
  assert int(state.spoken) == 3 and int(state.last_spoken) == 3
  # The no-return rule: zeros are left out of the mean; an all-zero frame has mean 0 m.
  assert float(S.mean_depth(jnp.asarray(half_zero))) == pytest.approx(2.0)
  assert float(S.mean_depth(jnp.zeros((3, 3)))) == 0.0
  assert fire_pattern(S.parse_speaker("depth:0"), [make_input(0.0)])[0] == [True]


def test_objects_counts_relevant_instances():
  f10 = float(np.float32(1) / np.float32(10))     # what 10 % of the pixels gives in float32
  views = [
      make_input(fractions=[]),                                     # nothing
      make_input(fractions=[(CHAIR, 0.099)]),                       # below 10 %
      make_input(fractions=[(CHAIR, f10)]),                         # exactly 10 %
      make_input(fractions=[(CHAIR, 0.3), (CHAIR, 0.2)]),           # two chairs: two objects
      make_input(fractions=[(CHAIR, 0.3), (BED, 0.2), (SOFA, 0.11)]),
      make_input(fractions=[(0, 0.5), (catalog.CATEGORY_ID["door frame"], 0.4)]),  # no object
  ]
  expect = {1: [False, False, True, True, True, False],
            2: [False, False, False, True, True, False],
            3: [False, False, False, False, True, False]}
  for o, want in expect.items():
    assert fire_pattern(S.parse_speaker(f"objects:{o}"), views)[0] == want, o
  loose = S.parse_speaker("objects:min_objects=1,fraction=0.05")
  assert fire_pattern(loose, [make_input(fractions=[(CHAIR, 0.06)])])[0] == [True]


def test_activation_speaker_threshold():
  sp = S.parse_speaker("activation:0.25")
  assert sp.needs_activation and not S.parse_speaker("depth:1.0").needs_activation
  views = [make_input(activation=a) for a in (0.2499, 0.25, 3.0, -1.0)]
  assert fire_pattern(sp, views)[0] == [False, True, True, False]


def test_novelty_speaks_on_unmentioned_landmarks():
  views = [
      make_input(fractions=[(CHAIR, 0.2)], room=BEDROOM),                 # new: chair, bedroom
      make_input(fractions=[(CHAIR, 0.3)], room=BEDROOM),                 # nothing new
      make_input(fractions=[(CHAIR, 0.3), (BED, 0.05)], room=BEDROOM),    # bed not relevant
      make_input(fractions=[(CHAIR, 0.3), (BED, 0.2)], room=BEDROOM),     # new: bed
      make_input(fractions=[], room=KITCHEN),                             # new room, empty view
      make_input(fractions=[(CHAIR, 0.4)], room=KITCHEN),                 # new room with a chair
      make_input(fractions=[(BED, 0.4), (CHAIR, 0.2)], room=KITCHEN),     # nothing new
      make_input(fractions=[(SOFA, 0.4)], room=-1, depth=0.5),            # new: sofa
  ]
  relevant_only = "novelty:fraction=0.1"            # nameable = relevant (>= 10 %) here
  pattern, state = fire_pattern(S.parse_speaker(relevant_only), views)
  assert pattern == [True, False, False, True, False, True, False, True]
  said = set(np.flatnonzero(np.asarray(state.said_categories)).tolist())
  assert said == {CHAIR, BED, SOFA}
  assert set(np.flatnonzero(np.asarray(state.said_rooms)).tolist()) == {BEDROOM, KITCHEN}
  # Rooms off: the kitchen view with the already-said chair stays quiet.
  no_rooms = S.parse_speaker(relevant_only + ",rooms=0")
  assert fire_pattern(no_rooms, views)[0] == [True, False, False, True, False, False, False,
                                              True]
  # Depth gate: the last (0.5 m) view is too close.
  gated = S.parse_speaker(relevant_only + ",min_new=1,min_depth=1.0")
  assert fire_pattern(gated, views)[0] == [True, False, False, True, False, True, False, False]
  # Two new categories at once needed: only the chair-and-bed view has them.
  two = S.parse_speaker(relevant_only + ",min_new=2,rooms=false")
  assert fire_pattern(two, views)[0] == [False, False, False, True, False, False, False, False]


def test_novelty_default_names_what_a_caption_would():
  sp = S.parse_speaker("novelty")
  assert (sp.fraction, sp.max_mentions) == (0.015, 3)   # the described views' settings
  lamp, plant, tv = (catalog.CATEGORY_ID[n] for n in ("lamp", "potted plant", "tv"))
  five = [(CHAIR, 0.3), (BED, 0.2), (SOFA, 0.1), (lamp, 0.05), (plant, 0.02)]
  views = [
      make_input(fractions=[(CHAIR, 0.014)]),        # too small to be named
      make_input(fractions=five),                    # names chair, bed, sofa (top 3)
      make_input(fractions=five),                    # same view: nothing new
      make_input(fractions=[(lamp, 0.05), (plant, 0.02), (CHAIR, 0.3)]),  # lamp, plant new
      make_input(fractions=[(tv, 0.01), (tv, 0.01)]),  # two small TVs: each under 1.5 %
  ]
  pattern, state = fire_pattern(sp, views)
  assert pattern == [False, True, False, True, False]
  said = set(np.flatnonzero(np.asarray(state.said_categories)).tolist())
  assert said == {CHAIR, BED, SOFA, lamp, plant}
  area = S.base.category_area(make_input(fractions=[(CHAIR, 0.2), (CHAIR, 0.1), (BED, 0.01)]),
                              0.015)
  assert float(area[CHAIR]) == pytest.approx(0.3) and float(area[BED]) == 0.0


def test_vmapped_batch_matches_single_and_does_not_recompile():
  sp = S.parse_speaker("novelty")
  a = [make_input(fractions=[(CHAIR, 0.2)], room=BEDROOM), make_input(fractions=[(BED, 0.3)])]
  batch = stack(a)
  states = jax.vmap(lambda _: sp.init())(jnp.arange(2))
  keys = jax.random.split(jax.random.key(1), 2)
  step = jax.jit(jax.vmap(sp.speak))
  spoke, states = step(states, batch, keys)
  assert [bool(x) for x in spoke] == [True, True]
  spoke, states = step(states, batch, keys)
  assert [bool(x) for x in spoke] == [False, False]
  assert step._cache_size() == 1
  assert [int(x) for x in states.spoken] == [1, 1]


def test_speaker_input_from_env_state():
  g = 8
  room_index = -np.ones((g, g), np.int8)
  room_index[:, :4] = 1                           # x < 0.2 m is room slot 1
  scene = pytypes.SimpleNamespace(
      room_index=jnp.asarray(room_index), room_type=jnp.asarray([BEDROOM, KITCHEN], jnp.int32),
      instance_category=jnp.asarray([0, CHAIR, BED], jnp.int32))
  def state(x):
    return pytypes.SimpleNamespace(
        scene=scene, pose=jnp.asarray([x, 0.1, 0.0], jnp.float32),
        obs={"depth": jnp.ones((2, 2), jnp.float32)},
        visible_fraction=jnp.asarray([0.0, 0.2, 0.0], jnp.float32))
  inside = S.speaker_input(state(0.1), activation=0.5)
  assert int(inside.room) == KITCHEN and float(inside.activation) == 0.5
  assert int(S.speaker_input(state(0.3)).room) == -1
  assert S.speaker_input(state(0.3)).activation.dtype == jnp.float32


def test_parse_round_trips_and_paper_presets():
  values = np.linspace(0.0, 1.0, 1001)
  for family in ("small", "large"):
    specs = S.paper_specs(family)
    assert len(specs) == 10 and specs[0] == "always"
    for spec in specs:
      sp = S.parse_speaker(spec, family, activation_values=values)
      assert S.parse_speaker(sp.spec, family) == sp
  assert S.paper_specs("small")[1:4] == ["depth:1.0", "depth:1.5", "depth:2.0"]
  assert S.paper_specs("large")[4:7] == ["objects:1", "objects:3", "objects:5"]
  assert S.parse_speaker(" Depth : 2 ") == S.Depth(2.0)
  q = S.parse_speaker("activation:q0.25", activation_values=values)
  assert q.min_activation == pytest.approx(0.25)
  paper = S.parse_speaker("activation:paper5.0", "large", activation_values=values)
  assert paper.min_activation == pytest.approx(1 - 0.4628)


@pytest.mark.parametrize("spec, match", [
    ("", "NAME"), ("loud", "unknown name 'loud'"), ("depth:abc", "expected a number"),
    ("depth:-1", "min_depth must be >= 0"), ("depth:nan", "finite"),
    ("objects:2.5", "expected an integer"), ("objects:0", ">= 1 object"),
    ("activation", "needs a threshold"), ("activation:q0.5", "pass activation_values"),
    ("novelty:foo=1", "no setting 'foo'"), ("depth:1,2", "KEY=VALUE"),
    ("always:1", "takes no threshold"), ("novelty:rooms=maybe", "expected a boolean"),
    ("depth:min_depth=1,min_depth=2", "given twice"), ("objects:fraction=1.5", r"in \(0, 1\]"),
])
def test_bad_specs_fail_clearly(spec, match):
  with pytest.raises(ValueError, match=match):
    S.parse_speaker(spec)


def test_bad_activation_forms_and_family():
  v = np.arange(10.0)
  with pytest.raises(ValueError, match=r"quantile must lie in \[0, 1\]"):
    S.parse_speaker("activation:q1.5", activation_values=v)
  with pytest.raises(ValueError, match="paper's A is one of"):
    S.parse_speaker("activation:paper4.0", activation_values=v)
  with pytest.raises(ValueError, match="expected q<number>"):
    S.parse_speaker("activation:qx", activation_values=v)
  with pytest.raises(ValueError, match="family='tiny'"):
    S.parse_speaker("always", family="tiny")
  with pytest.raises(ValueError, match="already registered"):
    S.register(S.Depth)


def test_calibration_matches_the_papers_loquacity():
  values = np.random.default_rng(0).normal(0.3, 0.05, 20000)
  for family, loq in S.PAPER_ACTIVATION_LOQ.items():
    table = S.calibrate_activation(values, family)
    assert list(table) == list(S.PAPER_A)
    assert table[4.5] < table[5.0] < table[5.5]
    for a, thr in table.items():
      assert np.mean(values >= thr) == pytest.approx(loq[a] / 100, abs=1e-3)
  with pytest.raises(ValueError, match="family"):
    S.calibrate_activation(values, "gibson")
  with pytest.raises(ValueError, match="at least 2"):
    S.calibrate_activation([1.0], "small")
  with pytest.raises(ValueError, match="not finite"):
    S.calibrate_activation([1.0, np.nan, 2.0], "small")


def random_clip(cfg):
  """(graphdef, state) of a CLIP with random numpy parameters: building it with eval_shape
  skips the eager initialisers, which compile op by op (~30 s on a loaded 2-core machine)."""
  graphdef, state = nnx.split(nnx.eval_shape(lambda: clip_lib.make_clip(cfg)))
  rng = np.random.default_rng(0)

  def fill(path, x):
    name = jax.tree_util.keystr(path)
    if "['var']" in name:                    # BatchNorm running variance
      return jnp.ones(x.shape, x.dtype)
    if "['mean']" in name:                   # BatchNorm running mean
      return jnp.zeros(x.shape, x.dtype)
    return jnp.asarray(rng.normal(0.0, 0.2, x.shape), x.dtype)

  return graphdef, jax.tree.map_with_path(fill, state)


def test_activation_value_is_the_mean_of_the_projected_conv_features():
  cfg = clip_lib.tiny_config("resnet", image_size=32)
  graphdef, state = random_clip(cfg)
  rng = np.random.default_rng(0)
  frames = rng.integers(0, 256, (2, 48, 40, 3), dtype=np.uint8)    # resized to 32 x 32

  # XLA's default CPU emitters (tests/conftest.py sets the older ones for compile speed):
  # the random CLIP's values of the two frames differ by ~1e-8 (a few float32 ulps), and in
  # the suite the older emitters made them equal: no threshold separates equal values.
  @functools.partial(jax.jit, compiler_options={"xla_cpu_use_fusion_emitters": True})
  def both(state, frames):
    values = jax.vmap(S.activation_value, in_axes=(None, None, 0))(graphdef, state, frames)
    # The paper's recipe by hand: the last conv feature map, projected to d by the attention
    # pool, averaged over the d components.
    model = nnx.merge(graphdef, state)
    x = jax.vmap(lambda f: S.activation.preprocess(f, 32))(frames)
    fmap = model.encode_image(x, return_grid=True).feature_map
    pooled = model.vision_model.attnpool(fmap.reshape(2, -1, fmap.shape[-1]))
    return values, pooled

  values, pooled = both(state, jnp.asarray(frames))
  assert values.shape == (2,) and values.dtype == jnp.float32
  np.testing.assert_allclose(values, pooled.mean(-1), rtol=1e-5, atol=1e-6)
  assert pooled.shape[-1] == cfg.projection_dim
  # An activation speaker over these frames fires exactly above its threshold.
  thr = float(values.min() + values.max()) / 2
  views = [make_input(activation=float(v)) for v in values]
  want = [bool(v >= thr) for v in values]
  assert fire_pattern(S.Activation(thr), views)[0] == want and any(want) and not all(want)
