"""Reinforcement learning pieces the navigator's trainer composes inside one jitted iteration.

Modules (pure functions over pytrees; nothing here knows about the simulator):
  gae  generalised advantage estimation over a [T, B] rollout, with time-limit truncations
       bootstrapped (not treated as terminations).
  ppo  PPOConfig, the clipped PPO loss, the optimiser chain, and the minibatched update
       (epochs x minibatches in nested `lax.scan`, jittable with donated state).
"""
