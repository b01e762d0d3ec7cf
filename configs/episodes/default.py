"""`jaxplore evaluate episodes`'s defaults: Table 3's rows on 4 small/val apartments.

    jaxplore evaluate episodes                                    # this file: 4 x 1000 steps
    jaxplore evaluate episodes --family large --split test        # Table 4's rows
    jaxplore evaluate episodes --speaker depth:1.5 --speaker novelty --episodes 2 --steps 200
    jaxplore evaluate episodes --config.beam=3                    # --config.KEY=VALUE too

The scripted explorer, the shipped CPU captioner (weights/captioner/, greedy), every speaker
of `eval.episodes.table_speakers` (speakers=() means those) over one rollout per apartment.
Expected time on the shared 2-core CPU (benchmarks/results/episodes.csv): the rollout runs at
~50 env-steps/s on small apartments and ~13 on large ones, plus about 35 s of compilation;
captioning, nouns and metrics add ~10-20 s per 4000 views. So this file (4 x 1000 small)
takes about 2-3 min; the committed 8 x 500 runs took 2.3 min (small/val) and 6.4 min
(large/test) at 25afe62.
Expected result: the printed table (Loq x 100, Cov, Div, CLIP-S, ED-S, IoU, %AS) and a run
folder with one JSON per episode; benchmarks/results/table34.csv holds the committed rows
(generator v2 apartments, 25afe62: ED-S always 0.577 / 0.282, best threshold policy 0.594
small (D >= 1.0) / 0.282 large (A >= 4.5), novelty 0.442 / 0.132, verified 0.676 / 0.322:
+13.9 % / +14.2 % over the best threshold policy).
"""
import dataclasses

import ml_collections

from jaxplore.eval.episodes import EpisodesEvalConfig


def get_config() -> ml_collections.ConfigDict:
  return ml_collections.ConfigDict(dataclasses.asdict(EpisodesEvalConfig())).lock()
