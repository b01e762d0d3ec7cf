"""Tiny CLIP run for CPU tests and smoke runs (64x64 views, a 2-layer ViT).

    jaxplore train clip --config configs/clip/tiny.py --workdir runs/clip-tiny

configs/clip/default.py scaled down: 32 train / 16 val described views at 64x64, generated
into data/views-tiny/ on first use (seconds); 2-layer, 32-wide towers; 16 steps of 16.
Expected time: under a minute on 2 CPU cores, most of it compilation.
Expected result: the contrastive loss goes down over the 16 steps; retrieval recall is
near chance (16 val images: R@1 ~ 1/16): the run exercises the job (data, tokenizer,
training, validation, checkpoints, resume), not the model.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "default.py")
  c.total_steps = 16
  c.batch_size = 16
  c.log_every = 4              # steps per jitted call (one lax.scan)
  c.eval_every = 8
  c.checkpoint_every = 8
  c.vocab_size = 400           # upper bound for the WordPiece trainer
  c.text_len = 24              # token ids per caption, [BOS] and [EOS] included
  c.val_chunk = 16             # images / captions per encoder call in validation

  c.data.size = 64
  c.data.train_dir = "data/views-tiny/train"
  c.data.val_dir = "data/views-tiny/val"
  c.data.train_count = 32
  c.data.val_count = 16

  c.model.projection_dim = 32
  c.model.vision.update(dict(hidden_size=32, intermediate_size=64, num_layers=2, num_heads=4,
                             patch_size=16, width=8, resnet_layers=(1, 1, 1), attn_heads=4))
  c.model.text.update(dict(hidden_size=32, intermediate_size=64, num_layers=2, num_heads=4))

  c.optim.learning_rate = 1e-3
  c.optim.weight_decay = 0.1
  c.optim.warmup_steps = 2
  return c.lock()
