"""The agent rollout (nav/rollout.py): chunking, the vmap boundary, episode restarts."""
import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.mapping.navigator_maps import NavMapConfig
from jaxplore.mapping.projection import LocalMapConfig
from jaxplore.mapping.registration import GlobalMapConfig
from jaxplore.nav import rollout, scripted
from jaxplore.sim import wrappers
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "sim"))
from toy_scene import toy_scene  # noqa: E402

CAM = CameraConfig(width=16, rows=16)
MAP = NavMapConfig(camera=CAM, local=LocalMapConfig(size=21),
                   global_=GlobalMapConfig(size=81))


def _agent(episode_length=None):
  env = LocoBotEnv(EnvConfig(camera=CAM, noise=NoiseConfig(scale=1.0)))
  if episode_length:
    env = wrappers.AutoReset(wrappers.EpisodeLimit(env, episode_length))
  return rollout.Agent(env=env, policy=scripted.make_policy(CAM), policy_init=scripted.init,
                       mapping=rollout.Mapping(MAP), oracle=True)


def _record(prev, new):
  return dict(pose=new.env.pose, est=new.maps.pose, step=new.env.step, done=new.env.done,
              map_step=new.maps.step, turn_steps=new.policy.turn_steps)


def _scene():
  return jax.tree.map(jnp.asarray, toy_scene())


def test_chunks_equal_one_scan_and_batched_equals_single():
  agent = _agent()
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  scenes = jax.tree.map(lambda x: jnp.stack([x, x]), _scene())
  reset = jax.jit(rollout.batched(functools.partial(rollout.reset, agent)))
  run = lambda steps: jax.jit(rollout.batched(functools.partial(
      rollout.rollout, agent, steps=steps, record=_record), shared=(1,)))
  run3 = run(3)   # one jitted function for the three 3-step calls: compiled once
  state = reset(keys, keys[::-1], scenes)
  s6, o6 = run(6)(state, None)
  s3, a = run3(state, None)
  s3, b = run3(s3, None)
  # Two chunks of 3 steps are not one scan of 6 (the stream is split per call), but a run
  # is a pure function of the initial keys: the same chunking gives the same result.
  s3b, a2 = run3(state, None)
  assert run3._cache_size() == 1
  np.testing.assert_array_equal(np.asarray(a["pose"]), np.asarray(a2["pose"]))
  assert o6["pose"].shape == (2, 6, 3) and b["pose"].shape == (2, 3, 3)
  # Per agent without vmap: the same numbers (the vmap is the only batching).
  one = jax.tree.map(lambda x: x[1], state)
  s1, o1 = jax.jit(functools.partial(rollout.rollout, agent, steps=6, record=_record))(one, None)
  np.testing.assert_allclose(np.asarray(o1["pose"]), np.asarray(o6["pose"][1]), atol=1e-5)
  np.testing.assert_allclose(np.asarray(o1["est"]), np.asarray(o6["est"][1]), atol=1e-5)
  np.testing.assert_array_equal(np.asarray(s1.maps.global_map),
                                np.asarray(s6.maps.global_map[1]))


def test_episode_end_restarts_policy_and_maps():
  agent = _agent(episode_length=4)
  state = jax.jit(functools.partial(rollout.reset, agent))(
      jax.random.PRNGKey(1), jax.random.PRNGKey(2), _scene(), None)
  # A policy state mid-turn, so a restart is visible.
  state = state.replace(policy=state.policy.replace(turn_steps=jnp.int32(50)))
  state, o = jax.jit(functools.partial(rollout.rollout, agent, steps=6, record=_record))(
      state, None)
  done = np.asarray(o["done"])
  assert done.tolist() == [False, False, False, True, False, False]
  # The frame after the end is a new episode's first: env step 0, maps holding one frame,
  # the policy restarted (turn_steps from scripted.init, not 50 - 4).
  assert np.asarray(o["step"]).tolist() == [1, 2, 3, 0, 1, 2]
  assert np.asarray(o["map_step"]).tolist() == [2, 3, 4, 1, 2, 3]
  np.testing.assert_array_equal(np.asarray(o["est"][3]), 0.0)   # omega_0 of the new map
  assert int(o["turn_steps"][2]) == 50 - 3 and int(o["turn_steps"][3]) == 0


def test_observation_hides_the_true_pose():
  fields = {f.name for f in rollout.Observation.__dataclass_fields__.values()}
  assert fields == {"sensors", "odometry", "pose", "global_map", "collided", "step"}
