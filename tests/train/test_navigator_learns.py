"""PPO learns (issue 18 item 10): a few iterations of `rl.gae` + `rl.ppo.ppo_update` raise the
local policy's reward in a toy apartment, an empty 4 m x 4 m room.

The policy is the navigator's `LocalPolicy` with configs/navigator/cpu.py's encoding, its
input `local_policy_input` (a blank view: the room has nothing to see, so the goal's
distance and angle are all it can use) and its reward `navigator.progress_reward` (in an
empty room the geodesic distance is the straight one). The robot moves as the env's
actions do (forward 0.25 m, turns of 10 degrees; a step that would leave the room is
blocked); a goal 0.75-2 m away is redrawn when reached. A uniform policy earns ~0 a step;
following the goal earns ~0.15. Shapes are small so that compiling and training take well
under a minute on 2 cores.
"""
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxplore.nav import navigator as nav_lib
from jaxplore.nav import policies
from jaxplore.rl import gae as gae_lib
from jaxplore.rl import ppo
from jaxplore.train import config as config_lib
from jaxplore.train import navigator as trainer

CPU = os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, "configs", "navigator",
                   "cpu.py")
HALF = 2.0              # m: the room is [-2, 2]^2
STEP, TURN = 0.25, math.radians(10.0)
B, T, ITERATIONS = 32, 32, 20


def _new_goal(key, pos):
  k1, k2 = jax.random.split(key)
  r = jax.random.uniform(k1, (), minval=0.75, maxval=2.0)
  a = jax.random.uniform(k2, (), minval=-math.pi, maxval=math.pi)
  return jnp.clip(pos + r * jnp.stack([jnp.cos(a), jnp.sin(a)]), -HALF + 0.2, HALF - 0.2)


def _polar(s):
  rel = s["goal"] - s["pos"]
  angle = jnp.arctan2(rel[1], rel[0]) - s["yaw"]
  return jnp.stack([jnp.linalg.norm(rel), jnp.arctan2(jnp.sin(angle), jnp.cos(angle))])


def _env_step(cfg, s, action, key):
  """One toy step: (state, reward) of the navigator's local reward."""
  heading = jnp.stack([jnp.cos(s["yaw"]), jnp.sin(s["yaw"])])
  ahead = s["pos"] + STEP * heading
  inside = jnp.all(jnp.abs(ahead) <= HALF)
  forward = action == 0
  pos = jnp.where(forward & inside, ahead, s["pos"])
  yaw = s["yaw"] + jnp.where(action == 1, TURN, jnp.where(action == 2, -TURN, 0.0))
  d0 = jnp.linalg.norm(s["goal"] - s["pos"])
  d1 = jnp.linalg.norm(s["goal"] - pos)
  r, _ = nav_lib.progress_reward(cfg, (d0, d1), (d0, d1), forward & ~inside,
                                 jnp.bool_(False))
  # A goal inside the reach disc is done with (also one the room's walls clipped there).
  done = d1 <= cfg.reach_distance
  goal = jnp.where(done, _new_goal(key, pos), s["goal"])
  return dict(pos=pos, yaw=yaw, goal=goal, t=jnp.where(done, 0, s["t"] + 1)), r


def _make(cfg):
  local_cfg = cfg.local_policy
  blank_rgb = jnp.zeros((local_cfg.view_size,) * 2 + (3,), jnp.uint8)
  blank_depth = jnp.zeros((local_cfg.view_size,) * 2, jnp.float32)
  graph, params0 = policies.init_policy(
      lambda r: policies.LocalPolicy(local_cfg, rngs=r), jax.random.key(0))
  pcfg = ppo.PPOConfig(learning_rate=2e-3, epochs=4, minibatches=4, entropy_coef=0.01,
                       gamma=0.95, clip_value_loss=False, unroll=True)
  tx = ppo.make_optimizer(pcfg)

  def observe(s):
    return policies.local_policy_input(blank_rgb, blank_depth, _polar(s),
                                       jnp.minimum(s["t"], 24), local_cfg)

  def iteration(params, opt, s, key):
    fn = policies.make_policy_fn(graph, params)

    def step(s, k):
      k_act, k_env = jax.random.split(k)
      obs = jax.vmap(observe)(s)
      action, ps = jax.vmap(fn, in_axes=(None, 0, 0))(
          policies.init_policy_state(), obs, jax.random.split(k_act, B))
      s2, r = jax.vmap(lambda a, b, c: _env_step(cfg, a, b, c))(s, action,
                                                              jax.random.split(k_env, B))
      return s2, dict(obs=obs, action=action, logp=ps.logp, value=ps.value, reward=r)

    k_roll, k_ppo = jax.random.split(key)
    s, out = jax.lax.scan(step, s, jax.random.split(k_roll, T))
    last = jnp.zeros((T, B), bool).at[-1].set(True)
    v_last = jax.vmap(lambda o: nnx_value(graph, params, o))(jax.vmap(observe)(s))
    adv, ret = gae_lib.gae(out["reward"], out["value"], last, last, v_last, pcfg.gamma,
                           pcfg.gae_lambda, truncation_values=jnp.broadcast_to(v_last, (T, B)))
    batch = ppo.Batch(obs=out["obs"], action=out["action"], logp=out["logp"],
                      value=out["value"], advantage=adv, returns=ret)
    params, opt, _ = ppo.ppo_update(params, opt, batch, k_ppo, graph, pcfg, tx)
    return params, opt, s, jnp.mean(out["reward"])

  # Execution, not compiling, is this test's time: XLA's default optimisation level (3) for
  # it (tests/conftest.py lowers the level for the rest of the suite; at 0 this runs ~8x
  # slower).
  fast = jax.jit(iteration, compiler_options={"xla_backend_optimization_level": 3,
                                               "xla_cpu_use_fusion_emitters": True})
  return fast, params0, tx.init(params0)


def nnx_value(graph, params, obs):
  from flax import nnx
  return nnx.merge(graph, params)(obs)[1]


def test_a_few_ppo_iterations_teach_the_local_policy_to_reach_goals():
  cfg = trainer.navigator_config(config_lib.load_config(CPU))
  iteration, params, opt = _make(cfg)
  key = jax.random.key(1)
  k_pos, k_yaw, k_goal, key = jax.random.split(key, 4)
  pos = jax.random.uniform(k_pos, (B, 2), minval=-1.0, maxval=1.0)
  s = dict(pos=pos, yaw=jax.random.uniform(k_yaw, (B,), minval=-math.pi, maxval=math.pi),
           goal=jax.vmap(_new_goal)(jax.random.split(k_goal, B), pos),
           t=jnp.zeros(B, jnp.int32))
  rewards = []
  for i in range(ITERATIONS):
    params, opt, s, r = iteration(params, opt, s, jax.random.fold_in(key, i))
    rewards.append(float(r))
  first, last = np.mean(rewards[:2]), np.mean(rewards[-3:])
  # A uniform policy's steps average ~0 (turns pay nothing, forward steps go anywhere);
  # the learned one walks to its goals.
  assert abs(first) < 0.04, rewards
  assert last > first + 0.05 and last > 0.06, rewards
