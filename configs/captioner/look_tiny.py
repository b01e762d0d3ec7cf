"""CPU scale of the captioner that looks (configs/captioner/look.py).

    jaxplore train captioner --config configs/captioner/look_tiny.py \
        --workdir runs/captioner-look-tiny --config.clip_workdir=runs/clip-look-tiny

configs/captioner/tiny.py on configs/clip/look_tiny.py's CLIP and views (both families,
64x64), with SCST's grounding reward weights set (`scst.recall_weight`,
`scst.hallucination_weight`: caption.train.grounded_reward_fn) but SCST off (scst.steps =
0; the tests run 2 steps of it). The lever measurements (benchmarks/README.md, "Captions
that look") run it with d_model 128 and more steps.
Expected time: under a minute on 2 CPU cores. Expected result: the XE loss falls; val
CIDEr-D, precision, recall and CHAIRs are logged but not meaningful at this size.
"""
from jaxplore.train.config import load_base


def get_config():
  c = load_base(__file__, "tiny.py")
  c.clip_workdir = "runs/clip-look-tiny"
  c.max_seconds = 0.0          # wall-clock budget of the loop (0: none)
  c.data.family = "both"
  c.data.views_per_scene = 8
  c.data.train_dir = "data/views-look-tiny/train"
  c.data.val_dir = "data/views-look-tiny/val"
  c.data.test_dir = "data/views-look-tiny/test"
  c.scst.recall_weight = 0.5       # + recall of the relevant objects, per sample
  c.scst.hallucination_weight = 0.5  # - per named object that is not in view
  return c.lock()
