"""`jaxplore explore`'s defaults: small/val/0 for 300 steps; agent auto (weights/navigator/
if it holds a checkpoint, else the scripted explorer).

    jaxplore explore                                   # this file
    jaxplore explore --steps 1000 --family large       # flags override it
    jaxplore explore --config.mapper_checkpoint=none   # so do --config.KEY=VALUE
    jaxplore explore --agent frontier                  # frontier goals + the planner

Expected time: about a minute on 2 CPU cores, most of it compiling (benchmarks/README.md).
Expected result: a report folder (report.html, episode.json) with the maps, trajectories,
frames and captions of the episode.
"""
import dataclasses

import ml_collections

from jaxplore.explore import ExploreConfig


def get_config() -> ml_collections.ConfigDict:
  return ml_collections.ConfigDict(dataclasses.asdict(ExploreConfig())).lock()
