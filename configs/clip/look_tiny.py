"""CPU scale of the CLIP that looks (configs/clip/look.py): the levers at tiny scale.

    jaxplore train clip --config configs/clip/look_tiny.py --workdir runs/clip-look-tiny

configs/clip/tiny.py with the two levers of train/clip.py on: the ground-truth head on the
grid tokens (`supervision`, weight 1) and room-type hard negatives (`hard_negatives`, groups
of 4 views of one room type per batch), on 64x64 views of both apartment families
(data.family = "both": data/views-look-tiny/<split>/parts/{small,large} and their union).
A 3-layer 64-wide ViT with 8-pixel patches (an 8x8 grid, as the 128x128 GPU recipe has with
16-pixel patches). The tests run it for a few steps; `scripts/gpu_captioner.sh`'s CPU smoke
run uses it too. The lever measurements (benchmarks/README.md, "Captions that look") use
it with 4,096 train views and --config.supervision / --config.hard_negatives overrides.
Expected time: under a minute on 2 CPU cores at the file's 16 steps.
Expected result: the losses fall; the head's val precision/recall are logged
(val/object_precision, val/object_recall, val/room_accuracy).
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "tiny.py")
  c.supervision = 1.0          # weight of the head's losses (0: off)
  c.hard_negatives = 4         # views per room-type group in a batch (0: uniform batches)
  c.max_seconds = 0.0          # wall-clock budget of the loop (0: none)
  c.data.family = "both"
  c.data.views_per_scene = 8
  c.data.train_dir = "data/views-look-tiny/train"
  c.data.val_dir = "data/views-look-tiny/val"
  c.model.projection_dim = 64
  c.model.vision.update(dict(hidden_size=64, intermediate_size=256, num_layers=3,
                             num_heads=4, patch_size=8))
  c.model.text.update(dict(hidden_size=64, intermediate_size=256, num_layers=2, num_heads=4))
  return c.lock()
