"""Mapping: depth projection, the neural mapper, pose estimation, registration, map metrics.

Modules (all functions are written for ONE agent; batch them with `jax.vmap`; the pose
algebra of Eq. 1 is `jaxplore.geometry`):
  projection    depth image -> egocentric local map (geometric, no parameters).
  registration  local map -> global map (warp + moving-average fusion in a window),
                ground-truth local maps and ground-truth global maps from the scene grid.
  mapper        Flax NNX mapper: RGB + depth -> L x L x 2 occupancy-anticipation logits.
  pose          Flax NNX pose estimator: corrected odometry from a reference map and l_t
                (scan-matching cost volume + soft-argmax, learned residual on top).
  metrics       IoU, Acc (m²), AS (m², %) of a global map against the ground truth.
  train         one jitted train step for the mapper and the pose estimator.
  load          the trained mapper and pose estimator from a checkpoint (no training code).
"""
