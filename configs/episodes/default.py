"""`jaxplore evaluate episodes`'s defaults: Table 3's rows on 4 small/val apartments.

    jaxplore evaluate episodes                                    # this file: 4 x 1000 steps
    jaxplore evaluate episodes --family large --split test        # Table 4's rows
    jaxplore evaluate episodes --speaker depth:1.5 --speaker novelty --episodes 2 --steps 200
    jaxplore evaluate episodes --config.beam=3                    # --config.KEY=VALUE too

The scripted explorer, the shipped CPU captioner (weights/captioner/, greedy), every speaker
of `eval.episodes.table_speakers` (speakers=() means those) over one rollout per apartment.
Expected time on the shared 2-core CPU (benchmarks/results/episodes.csv): the rollout runs at
~33 env-steps/s on small apartments and ~10 on large ones, plus 1-2 min of compilation;
captioning, nouns and metrics add ~20 s per 4000 views. So this file (4 x 1000 small) takes
about 4 min; the committed 8 x 500 runs took 4.8 min (small/val) and 8.7 min (large/test).
Expected result: the printed table (Loq x 100, Cov, Div, CLIP-S, ED-S, IoU, %AS) and a run
folder with one JSON per episode; benchmarks/results/table34.csv holds the committed rows
(ED-S: always 0.53 / 0.20, best threshold 0.549 small (D >= 1.0) / 0.205 large (A >= 5.0),
novelty 0.33 / 0.086).
"""
import dataclasses

import ml_collections

from jaxplore.eval.episodes import EpisodesEvalConfig


def get_config() -> ml_collections.ConfigDict:
  return ml_collections.ConfigDict(dataclasses.asdict(EpisodesEvalConfig())).lock()
