"""`jaxplore evaluate episodes`'s defaults: Table 3's rows on 4 small/val apartments.

    jaxplore evaluate episodes                                    # this file: 4 x 1000 steps
    jaxplore evaluate episodes --family large --split test        # Table 4's rows
    jaxplore evaluate episodes --speaker depth:1.5 --speaker novelty --episodes 2 --steps 200
    jaxplore evaluate episodes --config.beam=3                    # --config.KEY=VALUE too

The scripted explorer, the shipped CPU captioner (weights/captioner/, greedy), every speaker
of `eval.episodes.table_speakers` (speakers=() means those) over one rollout per apartment.
Expected time on 2 CPU cores: about 2.5 min per 1000 steps of 4 small episodes (rollout
~30 env-steps/s) plus a minute of compilation; large apartments render about 2x slower.
Expected result: the printed table (Loq x 100, Cov, Div, CLIP-S, ED-S, IoU, %AS) and a run
folder with one JSON per episode; benchmarks/results/table34.csv holds the committed rows.
"""
import dataclasses

import ml_collections

from jaxplore.eval.episodes import EpisodesEvalConfig


def get_config() -> ml_collections.ConfigDict:
  return ml_collections.ConfigDict(dataclasses.asdict(EpisodesEvalConfig())).lock()
