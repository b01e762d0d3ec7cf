"""Orbax checkpoints: save -> drop everything -> restore; shape mismatch; model rebuild."""
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.mapping import mapper, pose, projection, train
from jaxplore import checkpoint as ckpt_lib
from jaxplore.mapping.load import load_mapping_models

CAM = projection.CameraConfig(rows=32, width=32)
LOCAL = projection.LocalMapConfig(size=21)


def _cfgs(width=0.125):
  return (mapper.MapperConfig(width=width, unet_channels=(32, 64, 128), camera=CAM, local=LOCAL),
          pose.PoseConfig(width=0.25, hidden=32, local=LOCAL))


def _sidecar(m, p):
  return {"mapper": ckpt_lib.config_to_json(m), "pose": ckpt_lib.config_to_json(p)}


def _same(a, b):
  la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
  assert len(la) == len(lb)
  for x, y in zip(la, lb):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_save_drop_restore_and_rebuild(tmp_path):
  m, p = _cfgs()
  _, state = train.create(jax.random.key(0), m, p)
  state = state.replace(step=jnp.int32(3))
  ck = ckpt_lib.Checkpointer(str(tmp_path), max_to_keep=2)
  for s in (1, 2, 3):
    ck.save(s, state.replace(step=jnp.int32(s)), _sidecar(m, p))
  ck.close()
  del ck                                 # "kill": nothing of the writer survives
  assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["2", "3"]

  _, fresh = train.create(jax.random.key(1), m, p)   # different values, same structure
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  assert ck.latest_step() == 3 and ck.all_steps() == [2, 3]
  restored = ck.restore(fresh)
  assert int(restored.step) == 3
  _same(restored.params, state.params)
  _same(restored.opt_state, state.opt_state)
  assert ck.read_sidecar()["mapper"]["width"] == 0.125
  ck.close()

  # The sidecar alone rebuilds the models (no training code, no config file).
  map_fn, pose_fn, params, side = load_mapping_models(str(tmp_path))
  _same(params, state.params)
  rgb = jnp.zeros((32, 32, 3), jnp.uint8)
  depth = jnp.ones((32, 32), jnp.float32)
  assert map_fn(params["mapper"], rgb, depth).shape == (21, 21, 2)
  json.dumps(side)


def test_wrong_shape_fails_with_paths_and_fix(tmp_path):
  m, p = _cfgs(width=0.125)
  _, state = train.create(jax.random.key(0), m, p)
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  ck.save(5, state, _sidecar(m, p))
  m2, p2 = _cfgs(width=0.25)
  _, other = train.create(jax.random.key(0), m2, p2)
  with pytest.raises(ckpt_lib.CheckpointMismatchError) as err:
    ck.restore(other)
  msg = str(err.value)
  assert "does not match the model" in msg
  assert "params/mapper/dec/head/kernel: checkpoint shape (1, 1, 4, 2), model shape " \
         "(1, 1, 8, 2)" in msg
  assert "Fix: build the model with the config the checkpoint was written with" in msg
  assert "sidecar" in msg
  ck.close()


def test_missing_checkpoint(tmp_path):
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  assert ck.latest_step() is None
  with pytest.raises(FileNotFoundError, match="no checkpoint"):
    ck.restore({"a": jnp.zeros(2)})
  ck.close()


def test_data_files_stay_under_the_repo_limit(tmp_path):
  # Shipped weights are checkpoints in git, 16 MB a file at most: OCDBT splits at 8 MB.
  rng = np.random.default_rng(0)  # random: OCDBT compresses constant arrays to nothing
  state = {"a": rng.standard_normal((3, 1000, 1000), np.float32),
           "b": rng.standard_normal((2000, 1000), np.float32)}
  ckpt = ckpt_lib.Checkpointer(str(tmp_path))
  ckpt.save(0, state, {})
  sizes = [os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(tmp_path) for f in fs]
  assert sum(sizes) > 16 * 2**20 and max(sizes) <= 16 * 2**20
  assert np.array_equal(ckpt.restore(state)["b"], state["b"])


def test_loading_a_checkpoint_of_another_kind_names_the_right_workdir(tmp_path):
  from jaxplore.caption.load import WeightsError, load_captioner, load_clip
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  ck.save(1, {"params": {"w": np.zeros(2, np.float32)}}, {"kind": "jaxplore.mapper+pose"})
  ck.close()
  with pytest.raises(WeightsError,
                     match=r"'jaxplore.mapper\+pose' checkpoint, not a CLIP.*jaxplore train clip"):
    load_clip(str(tmp_path))
  with pytest.raises(WeightsError, match=r"not a captioner.*jaxplore train captioner"):
    load_captioner(str(tmp_path))


def test_no_library_module_imports_the_training_jobs():
  # Inference lives with the models (mapping.load, caption.load): only train/, the CLI and
  # the benches (bench/navigator and bench/scaling time the training iteration) import
  # train/, and jaxplore/checkpoint.py imports nothing of jaxplore (ast, not grep: command
  # names such as `jaxplore train mapper` in messages are not imports).
  import ast
  root = os.path.dirname(os.path.dirname(os.path.abspath(ckpt_lib.__file__)))
  offenders = []
  for dirpath, _, files in os.walk(os.path.join(root, "jaxplore")):
    for name in files:
      if not name.endswith(".py"):
        continue
      path = os.path.join(dirpath, name)
      rel = os.path.relpath(path, root)
      tree = ast.parse(open(path).read())
      mods = [f"{n.module}.{a.name}" if n.module == "jaxplore" else n.module or ""
              for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names]
      mods += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
      if rel == os.path.join("jaxplore", "checkpoint.py"):
        offenders += [(rel, m) for m in mods if m.split(".")[0] == "jaxplore"]
      elif not (rel.startswith(os.path.join("jaxplore", "train"))
                or rel.startswith(os.path.join("jaxplore", "bench"))
                or rel == "jaxplore/cli.py"):
        offenders += [(rel, m) for m in mods if m == "jaxplore.train"
                      or m.startswith("jaxplore.train.")]
  assert not offenders, offenders


def test_loading_from_a_mistyped_path_creates_nothing(tmp_path):
  with pytest.raises(FileNotFoundError, match="no checkpoint in"):
    load_mapping_models(str(tmp_path / "typo"))
  assert not (tmp_path / "typo").exists()
