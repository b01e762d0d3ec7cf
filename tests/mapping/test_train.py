"""A few joint training steps of a tiny mapper + pose estimator on CPU."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplore.mapping import mapper, pose, projection, registration, train

CAM = projection.CameraConfig(rows=32, width=32)
LOCAL = projection.LocalMapConfig(size=21)


def _batch(b=4):
  rng = np.random.default_rng(0)
  depth = rng.uniform(0.5, 3.0, (b, 32, 32)).astype(np.float32)
  proj = np.stack([np.asarray(projection.project_depth(d, CAM, LOCAL)) for d in depth])
  gt = np.zeros((b, 21, 21, 2), np.float32)
  gt[:, :, :, 1] = 1.0
  gt[:, 3:6, :, 0] = 1.0         # a wall band ahead: an easy anticipation target
  # Defined on the anticipation region only, as registration.anticipation_target makes it.
  mask = np.stack([np.asarray(projection.anticipation_region(d, CAM, LOCAL)) for d in depth])
  gt = gt * mask[..., None]
  return {
      "rgb": rng.integers(0, 256, (b, 32, 32, 3), dtype=np.uint8),
      "depth": depth,
      "gt_local": gt,
      "gt_mask": mask.astype(np.float32),
      "prev_local": proj,
      "sensor_delta": np.tile(np.array([[0.25, 0.0, 0.0]], np.float32), (b, 1)),
      "true_delta": np.tile(np.array([[0.22, 0.02, 0.03]], np.float32), (b, 1)),
      "pose_valid": np.ones((b,), np.float32),
  }


def test_mapper_shapes_and_unbatched_call():
  from flax import nnx
  cfg = mapper.MapperConfig(width=0.125, unet_channels=(32, 64, 128), camera=CAM,
                            local=LOCAL)
  assert cfg.padded_size == 24
  graphdef, params = mapper.init_mapper(jax.random.key(0), cfg)
  apply = jax.jit(lambda p, rgb, depth: nnx.merge(graphdef, p)(rgb, depth))
  b = _batch(2)
  logits = apply(params, b["rgb"], b["depth"])
  assert logits.shape == (2, 21, 21, 2) and logits.dtype == jnp.float32
  np.testing.assert_allclose(apply(params, b["rgb"][0], b["depth"][0]), logits[0], atol=1e-4)
  # Outside the anticipation region the mapper reports "unknown" (UNKNOWN_LOGIT on both
  # channels), and registered, those cells write nothing.
  region = np.asarray(jax.vmap(projection.anticipation_region, in_axes=(0, None, None))(
      jnp.asarray(b["depth"]), CAM, LOCAL))
  assert 0 < region.sum() < region.size
  logits = np.asarray(logits)
  np.testing.assert_array_equal(logits[~region], mapper.UNKNOWN_LOGIT)
  assert np.all(logits[region] != mapper.UNKNOWN_LOGIT)
  gcfg = registration.GlobalMapConfig(size=41, storage="obst4_expl4")
  m = registration.register_local_map(registration.init_global_map(gcfg),
                                      jax.nn.sigmoid(logits[0]), jnp.zeros(3), LOCAL, gcfg)
  written = np.asarray(registration.decode_map(m)).max(-1) > 0
  c, a = gcfg.centre, LOCAL.centre
  assert written.any() and not written[:, :c].any()   # nothing behind the agent (x < 0)
  assert written.sum() <= region[0].sum()


def test_mapper_loss_hand_value():
  logits = jnp.zeros((1, 2, 2, 2))
  gt = jnp.zeros((1, 2, 2, 2))
  mask = jnp.array([[[1.0, 0.0], [0.0, 0.0]]])
  loss, aux = mapper.mapper_loss(logits, gt, mask)
  np.testing.assert_allclose(aux["occ_bce"], np.log(2), rtol=1e-6)
  np.testing.assert_allclose(loss, 2 * np.log(2), rtol=1e-6)


def test_mapper_loss_occupied_weight_scales_obstacle_cells_only():
  logits = jnp.zeros((1, 2, 2, 2))
  # Cells: (0,0) obstacle (1, 1), (0,1) free (0, 1), (1,0) outside the apartment (1, 0),
  # (1,1) outside the mask.
  gt = jnp.array([[[[1.0, 1.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]]]])
  mask = jnp.array([[[1.0, 1.0], [1.0, 0.0]]])
  _, aux = mapper.mapper_loss(logits, gt, mask, occupied_weight=3.0)
  # Only the apartment's obstacle cell is weighted; the outside cell keeps weight 1.
  np.testing.assert_allclose(aux["occ_bce"], (3 + 1 + 1) * np.log(2) / 3, rtol=1e-6)
  np.testing.assert_allclose(aux["exp_bce"], np.log(2), rtol=1e-6)
  _, aux1 = mapper.mapper_loss(logits, gt, mask)
  np.testing.assert_allclose(aux1["occ_bce"], np.log(2), rtol=1e-6)
  # Hand value with confident logits: BCE(x, y) = softplus(x) - x y.
  logits = jnp.full((1, 2, 2, 2), 2.0)
  _, aux = mapper.mapper_loss(logits, gt, mask)
  sp = np.log1p(np.exp(2.0))
  np.testing.assert_allclose(aux["occ_bce"], ((sp - 2) * 2 + sp) / 3, rtol=1e-6)
  np.testing.assert_allclose(aux["exp_bce"], ((sp - 2) * 2 + sp) / 3, rtol=1e-6)
  with pytest.raises(ValueError, match="occupied_weight"):
    train.TrainConfig(occupied_weight=0.0)


def test_joint_training_lowers_loss_without_recompiling():
  mcfg = mapper.MapperConfig(width=0.125, unet_channels=(32, 64, 128), camera=CAM,
                             local=LOCAL)
  pcfg = pose.PoseConfig(width=0.25, hidden=32, local=LOCAL)
  models, state = train.create(jax.random.key(0), mcfg, pcfg)
  step = train.make_train_step(models)
  batch = jax.tree.map(jnp.asarray, _batch())
  losses, pose_losses = [], []
  for _ in range(12):
    state, m = step(state, batch)
    assert np.isfinite(float(m["loss"]))
    losses.append(float(m["mapper/loss"]))
    pose_losses.append(float(m["pose/loss"]))
  assert int(state.step) == 12
  assert losses[-1] < 0.85 * losses[0], losses
  assert pose_losses[-1] < pose_losses[0], pose_losses
  assert step._cache_size() == 1
  map_fn, pose_fn = train.make_apply(models)
  probs = jax.jit(map_fn)(state.params["mapper"], batch["rgb"], batch["depth"])
  assert probs.shape == (4, 21, 21, 2)
  delta = pose_fn(state.params["pose"], batch["prev_local"], probs, batch["sensor_delta"])
  assert delta.shape == (4, 3)


def test_full_size_shapes():
  """The paper-size models trace with the default configs (shapes only, nothing compiled)."""
  from flax import nnx
  mcfg = mapper.MapperConfig()
  pcfg = pose.PoseConfig()
  assert mcfg.padded_size == 112
  gd, params = nnx.split(nnx.eval_shape(lambda: mapper.Mapper(mcfg, rngs=nnx.Rngs(0))))
  rgb = jax.ShapeDtypeStruct((2, 128, 128, 3), jnp.uint8)
  depth = jax.ShapeDtypeStruct((2, 128, 128), jnp.float32)
  out = jax.eval_shape(lambda p, r, d: nnx.merge(gd, p)(r, d), params, rgb, depth)
  assert out.shape == (2, 101, 101, 2)
  pgd, pparams = nnx.split(nnx.eval_shape(lambda: pose.PoseEstimator(pcfg, rngs=nnx.Rngs(0))))
  lm = jax.ShapeDtypeStruct((2, 101, 101, 2), jnp.float32)
  out = jax.eval_shape(lambda p, a, b, c: nnx.merge(pgd, p)(a, b, c), pparams, lm, lm,
                       jax.ShapeDtypeStruct((2, 3), jnp.float32))
  assert out.shape == (2, 3)
  bf16 = mapper.MapperConfig(dtype="bfloat16")
  gd16, p16 = nnx.split(nnx.eval_shape(lambda: mapper.Mapper(bf16, rngs=nnx.Rngs(0))))
  out = jax.eval_shape(lambda p, r, d: nnx.merge(gd16, p)(r, d), p16, rgb, depth)
  assert out.dtype == jnp.float32   # logits leave in float32 whatever the compute dtype
  n_map = sum(x.size for x in jax.tree.leaves(params))
  assert 11e6 < n_map < 30e6, n_map   # ResNet-18 trunk (11.2M) + UNets
