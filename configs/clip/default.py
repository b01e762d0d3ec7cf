"""Our CLIP at ViT-B/32 size on 224x224 described views, one GPU.

    jaxplore train clip --config configs/clip/default.py --workdir runs/clip

The base of configs/clip/: configs/clip/tiny.py loads this get_config() and overrides it.
Data: 20,000 train / 1,000 val described views (small apartments, 224x224, 5 captions
each), generated into data/views-224/ on first use (`jaxplore data views`). Model: ViT-B/32
image tower (12 layers, 768 wide) and CLIP's 12-layer 512-wide text transformer, 512-d
embeddings, trained from scratch (no pretrained weights are reachable): AdamW (beta2 0.98,
wd 0.2), lr 5e-4, 1,000 warm-up steps, cosine decay, batch 256.
Expected time: about 22 min of steps on one H100 (15.1 steps/s in the training loop), plus
rendering the 21,000 views: about 32 min on 2 CPU cores (11 views/s), less with more
--workers or a GPU. Expected result: not measured at this budget; 800 steps on 4,000 views
reach val i2t R@1 about 0.05, R@5 about 0.15 (t2i 0.04-0.05 / 0.18-0.19, of 500; chance
0.002 / 0.01; benchmarks/README.md, "Table 2 of the paper on one GPU"). Captions of
different views of one room are near-duplicates, so R@5 is the more telling number.
"""
import ml_collections


def get_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 0
  c.total_steps = 20_000
  c.batch_size = 256
  c.log_every = 100
  c.eval_every = 2_000
  c.checkpoint_every = 2_000
  c.max_to_keep = 3
  c.tensorboard = True
  c.vocab_size = 4000
  c.text_len = 32
  c.val_chunk = 250

  c.data = ml_collections.ConfigDict()
  c.data.family = "small"
  c.data.size = 224
  c.data.seed = 0
  c.data.train_dir = "data/views-224/train"
  c.data.val_dir = "data/views-224/val"
  c.data.train_count = 20_000
  c.data.val_count = 1_000

  c.model = ml_collections.ConfigDict()
  c.model.projection_dim = 512
  c.model.vision = ml_collections.ConfigDict(dict(
      kind="vit", hidden_size=768, intermediate_size=3072, num_layers=12, num_heads=12,
      patch_size=32, width=64, resnet_layers=(3, 4, 6, 3), attn_heads=32))
  c.model.text = ml_collections.ConfigDict(dict(
      hidden_size=512, intermediate_size=2048, num_layers=12, num_heads=8))

  c.optim = ml_collections.ConfigDict()
  c.optim.learning_rate = 5e-4
  c.optim.weight_decay = 0.2
  c.optim.warmup_steps = 1_000
  return c.lock()
