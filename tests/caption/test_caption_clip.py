"""CLIP: parity with transformers' PyTorch CLIPModel, ResNet tower shapes and training,
retrieval recall."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.caption import clip


def _tiny_hf(tmp_path, eos):
  torch = pytest.importorskip(
      "torch", reason="torch (CPU) is needed only for the HF parity test: "
      "pip install torch==2.13.0")
  from transformers import CLIPConfig, CLIPModel

  cfg = CLIPConfig(
      text_config=dict(vocab_size=50, hidden_size=32, intermediate_size=64,
                       num_hidden_layers=2, num_attention_heads=4,
                       max_position_embeddings=16, eos_token_id=eos, bos_token_id=1,
                       pad_token_id=0),
      vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=4, image_size=32, patch_size=8),
      projection_dim=24)
  torch.manual_seed(0)
  hf = CLIPModel(cfg).eval()
  # Non-trivial LayerNorm affine parameters, so a swapped scale/bias would show.
  with torch.no_grad():
    for name, p in hf.named_parameters():
      if "norm" in name:
        p.add_(0.1 * torch.randn_like(p))
  hf.save_pretrained(str(tmp_path))
  return torch, hf


@pytest.mark.parametrize("eos", [49, 2])  # 2 = HF's legacy argmax pooling rule
def test_hf_parity(tmp_path, eos):
  torch, hf = _tiny_hf(tmp_path, eos)
  model, cfg = clip.load_hf_clip(str(tmp_path))
  assert cfg.text.pooling == ("argmax" if eos == 2 else "eos")
  rng = np.random.default_rng(0)
  x = rng.normal(size=(2, 32, 32, 3)).astype(np.float32)
  ids = np.array([[1, 5, 7, 9, 49, 0, 0], [1, 3, 49, 0, 0, 0, 0]])
  with torch.no_grad():
    pix = torch.tensor(x.transpose(0, 3, 1, 2))
    tids = torch.tensor(ids)
    want_img = hf.get_image_features(pixel_values=pix).pooler_output.numpy()
    want_txt = hf.get_text_features(input_ids=tids).pooler_output.numpy()
    out = hf(input_ids=tids, pixel_values=pix)
  np.testing.assert_allclose(model.encode_image(jnp.asarray(x)), want_img, atol=1e-4)
  np.testing.assert_allclose(model.encode_text(jnp.asarray(ids)), want_txt, atol=1e-4)
  img, txt, scale = model(jnp.asarray(x), jnp.asarray(ids))
  np.testing.assert_allclose(scale * txt @ img.T, out.logits_per_text.numpy(), atol=1e-4)
  grid = model.encode_image(jnp.asarray(x), return_grid=True).grid
  assert grid.shape == (2, 16, 32)   # (32/8)² patches, [CLS] dropped


def _toy_pairs(n=4, size=32):
  """n distinct images, each paired with a distinct caption of 3 tokens."""
  rng = np.random.default_rng(0)
  images = rng.normal(size=(n, size, size, 3)).astype(np.float32)
  ids = np.zeros((n, 6), np.int32)
  ids[:, 0] = 1
  ids[:, 1:4] = 4 + rng.permutation(40)[: n * 3].reshape(n, 3)
  ids[:, 4] = 2
  return jnp.asarray(images), jnp.asarray(ids)


def test_resnet_shapes():
  # Abstract model and trace only: shapes without paying for initialisation or compilation.
  model = nnx.eval_shape(lambda: clip.make_clip(clip.tiny_config("resnet", image_size=32)))
  images, ids = _toy_pairs()
  graphdef, state = nnx.split(model)

  def run(state, images, ids):
    m = nnx.merge(graphdef, state)
    return m.encode_image(images, return_grid=True), m.encode_text(ids)

  feats, txt = jax.eval_shape(run, state, images, ids)  # shapes only: no compile
  # 32 px: stem /4 → 8, two strided stages → 2×2 map with width·4·4 = 128 channels.
  assert feats.feature_map.shape == (4, 2, 2, 128)
  assert feats.grid.shape == (4, 4, 128)
  assert feats.embedding.shape == (4, 24) and txt.shape == (4, 24)


@pytest.mark.parametrize("kind", ["resnet", "vit"])
def test_train_step_lowers_loss_and_no_recompile(kind):
  model = clip.make_clip(clip.tiny_config(kind, image_size=32))
  tx = clip.make_clip_optimizer(lr=3e-3, weight_decay=0.0)
  graphdef, params, rest, opt = clip.clip_train_state(model, tx)
  images, ids = _toy_pairs()
  losses = []
  cache0 = clip.clip_train_step._cache_size()
  for _ in range(12):
    params, rest, opt, m = clip.clip_train_step(graphdef, tx, params, rest, opt, images, ids)
    losses.append(float(m["loss"]))
  assert clip.clip_train_step._cache_size() == cache0 + 1   # compiled once, reused
  assert losses[-1] < 0.5 * losses[0], losses
  feats = clip.image_features(graphdef, nnx.merge_state(params, rest), images)
  if kind == "resnet":
    assert feats.feature_map.shape == (4, 2, 2, 128) and feats.grid.shape == (4, 4, 128)
  else:
    assert feats.feature_map is None and feats.grid.shape == (4, 16, 32)
  if kind == "vit":  # (the ResNet's BatchNorm running averages lag after 12 steps)
    img, txt = clip.embed(graphdef, nnx.merge_state(params, rest), images, ids)
    rec = clip.retrieval_recall(np.asarray(img), np.asarray(txt))
    assert rec["i2t_R@1"] == 1.0 and rec["t2i_R@1"] == 1.0
    # CLIP-S with our CLIP: 2.5·max(cos, 0) of the paired embeddings.
    from jaxplore.eval import caption_metrics as cm
    s = cm.clip_s(graphdef, nnx.merge_state(params, rest), images, ids)
    cos = np.sum(np.asarray(img) * np.asarray(txt), -1)
    np.testing.assert_allclose(s, 2.5 * np.maximum(cos, 0), atol=1e-5)


def test_retrieval_recall_hand():
  img = np.eye(3)
  # caption 0 → image 0 exactly; caption 1 closest to image 2; caption 2 → image 2.
  txt = np.array([[1, 0, 0], [0, 0.4, 0.6], [0, 0, 1.0]])
  r = clip.retrieval_recall(img, txt, ks=(1, 2))
  assert r["t2i_R@1"] == pytest.approx(2 / 3) and r["t2i_R@2"] == 1.0
  # image 1's best caption is caption 1? sims of image 1: [0, .4, 0] → yes.
  assert r["i2t_R@1"] == 1.0
  # With 2 captions per image, an image is retrieved if any of its captions ranks top k.
  r2 = clip.retrieval_recall(np.eye(2), np.array([[0, 1.0], [1.0, 0], [0.1, 0.9]]),
                             ks=(1,), txt_to_img=np.array([0, 1, 1]))
  # captions 0 and 1 retrieve the wrong image, caption 2 the right one; both images' best
  # caption belongs to the other image.
  assert r2["i2t_R@1"] == 0.0 and r2["t2i_R@1"] == pytest.approx(1 / 3)


def _edit_hf(src, dst, config=None, tensors=None):
  """A copy of the HF folder `src` in `dst` with config.json keys / tensors edited."""
  import json
  import os
  from safetensors.numpy import load_file, save_file
  os.makedirs(dst, exist_ok=True)
  with open(os.path.join(src, "config.json")) as f:
    cfg = json.load(f)
  for path, v in (config or {}).items():
    node = cfg
    *head, leaf = path.split(".")
    for k in head:
      node = node[k]
    node[leaf] = v
  with open(os.path.join(dst, "config.json"), "w") as f:
    json.dump(cfg, f)
  t = load_file(os.path.join(src, "model.safetensors"))
  for k, v in (tensors or {}).items():
    if v is None:
      t.pop(k)
    else:
      t[k] = v
  save_file(t, os.path.join(dst, "model.safetensors"))
  return dst


def test_hf_loading_errors_name_the_tensor_and_the_config_key(tmp_path):
  _tiny_hf(tmp_path / "hf", 49)
  src = str(tmp_path / "hf")
  extra = _edit_hf(src, str(tmp_path / "extra"), tensors={
      "vision_model.encoder.layers.0.self_attn.gate.weight": np.zeros((4, 4), np.float32)})
  with pytest.raises(ValueError, match=r"'vision_model\.encoder\.layers\.0\.self_attn\.gate"
                                       r"\.weight' has no place in our CLIP"):
    clip.load_hf_clip(extra)
  fewer = _edit_hf(src, str(tmp_path / "fewer"), config={"text_config.num_hidden_layers": 1})
  with pytest.raises(ValueError, match=r"'text_model\.encoder\.layers\.1\..*' is in layer 1, "
                                       r"but config\.json's text_config\.num_hidden_layers is 1"):
    clip.load_hf_clip(fewer)
  more = _edit_hf(src, str(tmp_path / "more"), config={"vision_config.num_hidden_layers": 3})
  with pytest.raises(ValueError, match=r"parameters are not in the checkpoint: "
                                       r"vision_model\.encoder\.layers\.2\..*vision_config\."
                                       r"num_hidden_layers asks for more layers"):
    clip.load_hf_clip(more)
  gone = _edit_hf(src, str(tmp_path / "gone"), tensors={"text_projection.weight": None})
  with pytest.raises(ValueError, match=r"1 of our parameters are not in the checkpoint: "
                                       r"text_projection\.weight"):
    clip.load_hf_clip(gone)
  wide = _edit_hf(src, str(tmp_path / "wide"), config={"vision_config.intermediate_size": 48})
  with pytest.raises(ValueError, match=r"mlp\.fc1\.(weight|bias)' has shape \(64,( 32)?\) but "
                                       r"config\.json builds \(48,( 32)?\): its vision_config\."
                                       r"intermediate_size, vision_config\.hidden_size"):
    clip.load_hf_clip(wide)


def test_hf_logit_scale_is_not_capped_like_transformers(tmp_path):
  # HF's CLIPModel multiplies by exp(logit_scale) without a cap; ours caps at 100 only for
  # our own from-scratch runs (CLIPConfig.logit_scale_max), not for loaded HF weights.
  torch, hf = _tiny_hf(tmp_path / "hf", 49)
  with torch.no_grad():
    hf.logit_scale.fill_(5.0)                      # exp(5) = 148 > 100
  hf.save_pretrained(str(tmp_path / "hf"))
  model, cfg = clip.load_hf_clip(str(tmp_path / "hf"))
  assert cfg.logit_scale_max is None
  x = np.random.default_rng(1).normal(size=(2, 32, 32, 3)).astype(np.float32)
  ids = np.array([[1, 5, 7, 49, 0], [1, 3, 49, 0, 0]])
  with torch.no_grad():
    out = hf(input_ids=torch.tensor(ids), pixel_values=torch.tensor(x.transpose(0, 3, 1, 2)))
  img, txt, scale = model(jnp.asarray(x), jnp.asarray(ids))
  assert float(scale) == pytest.approx(np.exp(5.0), rel=1e-6)
  np.testing.assert_allclose(scale * txt @ img.T, out.logits_per_text.numpy(), atol=1e-3)
  # Our from-scratch CLIP keeps CLIP's cap at 100.
  ours = clip.make_clip(clip.tiny_config())
  ours.logit_scale[...] = jnp.float32(5.0)
  assert float(ours.temperature()) == pytest.approx(100.0, rel=1e-6)


def test_supervised_loss_by_hand():
  # One view, two categories (logits 0 and 2, labels 1 and 0), three rooms (label 2).
  lo, lr = clip.supervised_loss(jnp.array([[0.0, 2.0]]), jnp.array([[0.0, 0.0, 1.0]]),
                                jnp.array([[1.0, 0.0]]), jnp.array([2]))
  want_obj = (np.log(2.0) + np.log1p(np.exp(2.0))) / 2          # -log σ(0), -log(1 - σ(2))
  assert float(lo) == pytest.approx(want_obj, rel=1e-6)
  assert float(lr) == pytest.approx(np.log(2 + np.e) - 1, rel=1e-6)   # -log softmax[2]
  # Unknown rooms (-1) are masked out; all unknown gives 0.
  _, lr = clip.supervised_loss(jnp.zeros((2, 2)), jnp.zeros((2, 3)), jnp.zeros((2, 2)),
                               jnp.array([-1, -1]))
  assert float(lr) == 0.0


def test_supervised_step_learns_the_head_and_no_recompile():
  cfg = clip.tiny_config("vit", image_size=32)
  import dataclasses
  cfg = dataclasses.replace(cfg, object_classes=3, room_classes=2)
  model = clip.make_clip(cfg)
  tx = clip.make_clip_optimizer(lr=3e-3, weight_decay=0.0)
  graphdef, params, rest, opt = clip.clip_train_state(model, tx)
  images, ids = _toy_pairs()
  objects = jnp.array([[1, 0, 0], [0, 1, 1], [1, 1, 0], [0, 0, 1]], jnp.float32)
  rooms = jnp.array([0, 1, -1, 1], jnp.int32)
  first = None
  cache0 = clip.clip_train_step._cache_size()
  for _ in range(15):
    params, rest, opt, m = clip.clip_train_step(graphdef, tx, params, rest, opt, images, ids,
                                                objects, rooms, supervision=1.0)
    first = first or {k: float(v) for k, v in m.items()}
  assert clip.clip_train_step._cache_size() == cache0 + 1
  assert float(m["objects"]) < 0.5 * first["objects"] and float(m["rooms"]) < first["rooms"]
  assert float(m["loss"]) == pytest.approx(
      float(m["contrastive"] + m["objects"] + m["rooms"]), rel=1e-5)
  lo, lr = nnx.merge(graphdef, params, rest).object_logits(
      clip.image_features(graphdef, nnx.merge_state(params, rest), images).grid)
  assert lo.shape == (4, 3) and lr.shape == (4, 2)
  np.testing.assert_array_equal(np.asarray(lo > 0), np.asarray(objects) > 0)
  with pytest.raises(ValueError, match="no object head"):
    clip.make_clip(clip.tiny_config()).object_logits(jnp.zeros((1, 4, 32)))
