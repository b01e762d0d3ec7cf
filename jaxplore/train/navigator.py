"""`jaxplore train navigator`: PPO for the global and the local policy, end to end on device.

    jaxplore train navigator --config configs/navigator/impact_grid.py [--workdir DIR]

One training call = one PPO iteration = ONE jitted function with the state donated:
  1. B envs start an episode each (`episode_length` steps, 500 for training), apartment
     (step * B + i) mod num_scenes of the family's train split, a new start pose each time;
  2. the rollout: episode_length / goal_every windows (`lax.scan`); a window is the
     navigator's `decide` (global policy -> goal, planner) then `goal_every` agent steps
     (`nav.rollout`: local policy, env, mapper + pose estimator, the agent reward hook with
     the exploration reward and the local reward) in one inner `lax.scan`;
  3. GAE (`rl.gae`) for the local policy over the T = episode_length steps and for the
     global policy over the W = T / goal_every windows; the global reward of a window is
     `reward.scale` x the sum of its per-step exploration rewards; the episode's end is a
     time limit (truncation: the values of the final state, computed in the same call, are
     the bootstrap; never a termination);
  4. PPO (`rl.ppo.ppo_update`): epochs x minibatches for both policies (lr 2.5e-4, the
     paper's); the curiosity reward's forward / inverse models take one Adam step on the
     iteration's transitions (`rewards.curiosity`).
The mapper and pose estimator are frozen (`mapping.checkpoint`, `weights/mapper/` by default,
or the geometric pipelines). Every key derives from (seed, step), and the state holds
everything that carries over (policies, optimisers, reward learners), so a killed run
resumes to the same parameters. The host loop is `train.loop.run`.

Frames: one iteration is B x episode_length env frames; `train/frames_per_s` is logged.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore import rewards as rewards_lib
from jaxplore.mapping import pipelines, registration
from jaxplore.nav import frontier as frontier_lib
from jaxplore.nav import navigator as nav_lib
from jaxplore.nav import planner as planner_lib
from jaxplore.nav import policies, rollout
from jaxplore.rl import gae as gae_lib
from jaxplore.rl import ppo
from jaxplore.rewards import curiosity
from jaxplore.scenes import generate
from jaxplore.sim.camera import CameraConfig
from jaxplore.sim.env import EnvConfig, LocoBotEnv, NoiseConfig
from jaxplore.train import loop

# ------------------------------------------------------------------------------------------
# Config -> parts.


def navigator_config(c: ml_collections.ConfigDict, goal_source="policy",
                     local_control="policy") -> nav_lib.NavigatorConfig:
  """The NavigatorConfig of a run config's `navigator` group.

  Optional keys (absent: the `LocalPolicyConfig` / `PlannerConfig` defaults): angle_bins,
  distance_bins, time_bins, embed_dim, hidden (the local policy's goal encoding and width;
  configs/navigator/cpu.py uses coarse bins so that a short run can learn), local_window
  (the local-goal field's side, cells).
  """
  n = c.navigator
  more = lambda names: {k: n[k] for k in names if k in n}
  planner = planner_lib.PlannerConfig(crop=n.crop, local_goal_distance=n.local_goal_distance,
                                      max_iterations=n.max_iterations,
                                      **more(("local_window",)))
  local = policies.LocalPolicyConfig(
      view_size=n.view_size, compute_dtype=n.dtype,
      **more(("angle_bins", "distance_bins", "time_bins", "embed_dim", "hidden")))
  return nav_lib.NavigatorConfig(
      goal_source=goal_source, local_control=local_control, goal_every=n.goal_every,
      global_policy=policies.GlobalPolicyConfig(grid=n.grid, compute_dtype=n.dtype),
      local_policy=local,
      planner=planner, frontier=frontier_lib.FrontierConfig(planner=planner),
      reach_distance=n.reach_distance, reach_bonus=n.reach_bonus,
      collision_penalty=n.collision_penalty)


def ppo_config(g: ml_collections.ConfigDict) -> ppo.PPOConfig:
  return ppo.PPOConfig(learning_rate=g.learning_rate, epochs=g.epochs,
                       minibatches=g.minibatches, entropy_coef=g.entropy_coef,
                       clip_eps=g.clip_eps, gamma=g.gamma, gae_lambda=g.gae_lambda,
                       value_coef=g.value_coef, max_grad_norm=g.max_grad_norm,
                       **{k: g[k] for k in ("clip_value_loss", "normalize_advantages",
                                            "unroll") if k in g})


@dataclasses.dataclass(frozen=True)
class Parts:
  """Everything static of a run, built once from the config (errors name the key)."""
  env: Any
  camera: Any
  pipeline: pipelines.Pipeline
  nav: nav_lib.Navigator
  reward: rewards_lib.Reward
  local_ppo: ppo.PPOConfig
  global_ppo: ppo.PPOConfig
  num_envs: int
  episode_length: int
  windows: int
  reward_scale: float


def build(config: ml_collections.ConfigDict) -> tuple[Parts, dict]:
  """(Parts, fresh policy params) of a config; validates it."""
  c = config
  if c.num_envs < 1:
    raise ValueError(f"num_envs={c.num_envs} must be >= 1")
  if c.episode_length < 1 or c.episode_length % c.navigator.goal_every:
    raise ValueError(f"episode_length={c.episode_length} must be a positive multiple of "
                     f"navigator.goal_every={c.navigator.goal_every} (one global step per "
                     "window)")
  for name, n in (("ppo_local", c.num_envs * c.episode_length),
                  ("ppo_global", c.num_envs * (c.episode_length // c.navigator.goal_every))):
    k = c[name].minibatches
    if k < 1 or n % k or n // k < 2:
      raise ValueError(f"{name}.minibatches={k} must divide the iteration's {n} samples "
                       f"(num_envs x {'steps' if name == 'ppo_local' else 'windows'}) with "
                       ">= 2 samples each")
  n_scenes = generate.num_scenes(c.family, "train")
  if not 1 <= c.num_scenes <= n_scenes:
    raise ValueError(f"num_scenes={c.num_scenes} must be in 1..{n_scenes} ({c.family}/train)")
  camera = CameraConfig() if not c.camera_size else CameraConfig(width=c.camera_size,
                                                                  rows=c.camera_size)
  env = LocoBotEnv(EnvConfig(camera=camera, noise=NoiseConfig(scale=c.noise_scale)))
  # Runs from before the setting stored uint8 maps.
  gm = registration.global_map_config(c.family, storage=c.get("map_storage", "uint8"))
  pipeline = pipelines.select_mapping(c.mapping_checkpoint, env.config.camera,
                                      global_map=gm)
  reward = rewards_lib.make_reward(c.reward.name, c.reward.get("config") or None)
  nav, params = nav_lib.init_params(navigator_config(c), gm.size, jax.random.key(c.seed, impl="rbg"))
  return Parts(env=env, camera=env.config.camera, pipeline=pipeline, nav=nav, reward=reward,
               local_ppo=ppo_config(c.ppo_local), global_ppo=ppo_config(c.ppo_global),
               num_envs=c.num_envs, episode_length=c.episode_length,
               windows=c.episode_length // c.navigator.goal_every,
               reward_scale=float(c.reward.scale)), params


def scene_pool(family: str, count: int):
  """The first `count` train apartments of the family, stacked (device arrays).

  With several processes each generates its block of them (`parallel.process_range`) and
  every host gets the whole pool (`parallel.gather_hosts`): envs draw from all of it.
  """
  local = generate.generate_batch(family, "train", parallel.process_range(count))
  return jax.tree.map(jnp.asarray, parallel.gather_hosts(local, count))


# ------------------------------------------------------------------------------------------
# The agent and its window.


def sensors_like(camera) -> dict:
  """Shapes of the observation's rgb and depth (what the navigator's state is built for)."""
  return {"rgb": jax.ShapeDtypeStruct((camera.rows, camera.width, 3), jnp.uint8),
          "depth": jax.ShapeDtypeStruct((camera.rows, camera.width), jnp.float32)}


def make_agent(parts: Parts, nav_params: dict, reward_params: Any, deterministic=False,
               nav: nav_lib.Navigator | None = None) -> rollout.Agent:
  """The navigating agent (inside jit: the policies close over the traced params)."""
  nav = nav or parts.nav
  sensors = sensors_like(parts.camera)
  p = parts.pipeline
  return rollout.Agent(
      env=parts.env, policy=nav_lib.make_policy(nav, nav_params, deterministic),
      policy_init=lambda: nav_lib.init_state(nav, sensors),
      mapping=rollout.Mapping(p.cfg, p.map_fn, p.pose_fn),
      reward=nav_lib.make_reward_hook(nav, parts.reward, reward_params, p.cfg))


def _record(prev: rollout.AgentState, new: rollout.AgentState) -> dict:
  p = new.policy
  out = dict(obs=p.local_obs, action=p.local_action, logp=p.local_logp, value=p.local_value,
             rewards=new.rewards, area=new.env.metrics["area_seen_m2"],
             collided=new.env.collided)
  inner = new.reward_state.inner
  if isinstance(inner, curiosity.CuriosityState):
    out["curiosity_x"] = inner.prev_x
  return out


def _to_time_major(x: jax.Array) -> jax.Array:
  """[W, B, K, ...] window outputs -> [W * K, B, ...]."""
  w, b, k = x.shape[:3]
  return jnp.swapaxes(x, 1, 2).reshape((w * k, b) + x.shape[3:])


def window_rewards(rewards: jax.Array, windows: int, scale: float) -> jax.Array:
  """[W, B] global rewards: scale x the sum of each window's per-step rewards.

  rewards: [T, B] time-major per-step rewards (`_to_time_major`: step t belongs to window
  t // (T / W)); windows: W, a divisor of T.
  """
  t, b = rewards.shape
  return scale * rewards.reshape(windows, t // windows, b).sum(axis=1)


def make_collect(parts: Parts, pool, seed: int, mesh=None):
  """collect(state, step) -> the iteration's rollout (module docstring, steps 1-2): a dict of
  the final AgentStates 'final' [B], the windows' global samples 'global' [W, B, ...], the
  per-step outputs 'steps' [T, B, ...], the first curiosity frame, the bootstrap values
  'v_local' / 'v_global' [B] and the update keys. Pure; jit it (the bench times it alone).

  mesh: a 'data' mesh (`jaxplore.parallel`): the env batch B is sharded over its devices
  (B a multiple of their count); the keys and apartments of env i do not depend on it."""
  nav = parts.nav
  shard = functools.partial(parallel.constrain, mesh=mesh)
  b, W = parts.num_envs, parts.windows
  n_pool = jax.tree.leaves(pool)[0].shape[0]
  base_key = jax.random.key(seed)
  map_params = parts.pipeline.params

  def collect(state, step):
    key = jax.random.fold_in(base_key, step)
    k_env, k_agent, k_local, k_global = jax.random.split(key, 4)
    idx = (step * b + jnp.arange(b)) % n_pool
    scenes = shard(jax.tree.map(lambda x: x[idx], pool))
    nav_params = {"global": state["global"], "local": state["local"]}
    agent = make_agent(parts, nav_params, state["reward"])
    reset = rollout.batched(functools.partial(rollout.reset, agent), shared=(3,))
    s = shard(reset(shard(jax.random.split(k_env, b)), shard(jax.random.split(k_agent, b)),
                    scenes, map_params))
    first_x = getattr(s.reward_state.inner, "prev_x", None)

    def window(s, _):
      s, sample, outs = nav_lib.run_window(agent, nav, nav_params, shard(s), map_params,
                                           _record)
      return shard(s), shard((sample, outs))

    s, (g, outs) = jax.lax.scan(window, s, None, length=W)
    g = shard(g, axis=1)                                 # [W, B, ...]
    outs = shard(jax.tree.map(_to_time_major, outs), axis=1)   # [T, B, ...]
    final_obs = jax.vmap(rollout.observation)(s)
    v_local = jax.vmap(lambda ns, o: nav_lib.local_value(nav, nav_params, ns, o))(s.policy,
                                                                                 final_obs)
    v_global = jax.vmap(lambda ns, o: nav_lib.global_value(nav, nav_params, ns, o))(
        s.policy, final_obs)
    return dict(final=s, global_=g, steps=outs, first_x=first_x, v_local=v_local,
                v_global=v_global, k_local=k_local, k_global=k_global)

  return collect


def make_iteration(parts: Parts, pool, seed: int, mesh=None):
  """iteration(state, step) -> (state, loss, params finite, metrics): one PPO iteration
  (module docstring), jitted with the state donated.

  state = {'step', 'global', 'global_opt', 'local', 'local_opt', 'reward', 'reward_opt'}.

  mesh: a 'data' mesh (`jaxplore.parallel`; None: jax's default device). The envs, their
  rollout and each PPO minibatch are sharded over its devices, the state and the outputs
  replicated: XLA averages the gradients across devices. The same samples make the same
  minibatches on any device count, so the numbers agree within float tolerance (exactly
  on one device).
  """
  nav = parts.nav
  b, T, W = parts.num_envs, parts.episode_length, parts.windows
  if mesh is not None:
    parallel.check_batch(b, mesh, "num_envs")
    pool = parallel.replicate(pool, mesh)
  tx_l, tx_g = ppo.make_optimizer(parts.local_ppo), ppo.make_optimizer(parts.global_ppo)
  collect = make_collect(parts, pool, seed, mesh)
  shard = functools.partial(parallel.constrain, mesh=mesh)

  def iteration(state, step):
    c = collect(state, step)
    s, g, outs, first_x = c["final"], c["global_"], c["steps"], c["first_x"]
    v_local, v_global, k_local, k_global = c["v_local"], c["v_global"], c["k_local"], c["k_global"]

    # Local: T steps, the episode's end is a time limit.
    last_t = (jnp.arange(T) == T - 1)[:, None] & jnp.ones((1, b), bool)
    r_local = outs["rewards"]["local"]
    adv_l, ret_l = gae_lib.gae(r_local, outs["value"], last_t, last_t, v_local,
                               parts.local_ppo.gamma, parts.local_ppo.gae_lambda,
                               truncation_values=jnp.broadcast_to(v_local, (T, b)))
    # Global: W windows; a window's reward is the scaled sum of its exploration rewards.
    r_expl = outs["rewards"]["exploration"]
    r_global = window_rewards(r_expl, W, parts.reward_scale)
    last_w = (jnp.arange(W) == W - 1)[:, None] & jnp.ones((1, b), bool)
    adv_g, ret_g = gae_lib.gae(r_global, g["value"], last_w, last_w, v_global,
                               parts.global_ppo.gamma, parts.global_ppo.gae_lambda,
                               truncation_values=jnp.broadcast_to(v_global, (W, b)))

    # [T, B] and [W, B] batches as collected: ppo_update's minibatch j is the row j of the
    # flattened batch, without a reshape that would move the B-sharded samples.
    local_batch = ppo.Batch(
        obs=outs["obs"], action=outs["action"], logp=outs["logp"], value=outs["value"],
        advantage=adv_l, returns=ret_l)
    local, local_opt, m_l = ppo.ppo_update(state["local"], state["local_opt"], local_batch,
                                           k_local, nav.local_graph, parts.local_ppo, tx_l,
                                           constrain=shard)
    global_batch = ppo.Batch(
        obs=g["obs"], action=g["action"], logp=g["logp"], value=g["value"],
        advantage=adv_g, returns=ret_g)
    glob, global_opt, m_g = ppo.ppo_update(state["global"], state["global_opt"],
                                           global_batch, k_global, nav.global_graph,
                                           parts.global_ppo, tx_g, constrain=shard)
    new = dict(state, step=state["step"] + 1, local=local, local_opt=local_opt,
               **{"global": glob}, global_opt=global_opt)
    metrics = {f"local/{k}": v for k, v in m_l.items()}
    metrics.update({f"global/{k}": v for k, v in m_g.items()})
    if parts.reward.update is not None:
      frames = jnp.concatenate([first_x[None], outs["curiosity_x"]], axis=0)
      batch = curiosity.make_batch(frames, outs["action"])
      rp, ro, m_r = parts.reward.update(state["reward"], state["reward_opt"], batch)
      new.update(reward=rp, reward_opt=ro)
      metrics.update({f"reward/{k}": v for k, v in m_r.items()})
    for k, v in outs["rewards"].items():
      metrics[k if k.startswith("reward/") else f"reward/{k}"] = jnp.mean(v)
    metrics.update({
        "reward/global_window": jnp.mean(r_global),
        "episode/area_seen_m2": jnp.mean(outs["area"][-1]),
        "episode/collisions": jnp.mean(jnp.sum(outs["collided"], axis=0)),
        "episode/goal_distance_m": jnp.mean(s.policy.plan.distance),
    })
    loss = m_l["loss"] + m_g["loss"]
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in
                                jax.tree.leaves((local, glob))]))
    return new, loss, finite, metrics

  if mesh is None:
    return jax.jit(iteration, donate_argnums=0)
  rep = parallel.replicated(mesh)
  return jax.jit(iteration, donate_argnums=0, in_shardings=(rep, rep), out_shardings=rep)


def init_state(parts: Parts, params: dict, seed: int) -> dict:
  tx_l, tx_g = ppo.make_optimizer(parts.local_ppo), ppo.make_optimizer(parts.global_ppo)
  rp, ro = parts.reward.init_learner(jax.random.fold_in(jax.random.key(seed), 99))
  return {"step": jnp.int32(0), "global": params["global"],
          "global_opt": tx_g.init(params["global"]), "local": params["local"],
          "local_opt": tx_l.init(params["local"]), "reward": rp, "reward_opt": ro}


def sidecar(config: ml_collections.ConfigDict, parts: Parts) -> dict:
  return {"kind": nav_lib.KIND, "navigator": ckpt_lib.config_to_json(parts.nav.cfg),
          "map_size": parts.nav.map_size, "family": config.family,
          "reward": config.reward.name, "mapping_checkpoint": config.mapping_checkpoint}


def model_configs(config: ml_collections.ConfigDict) -> dict:
  return {"navigator": ckpt_lib.config_to_json(navigator_config(config))}


def train(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Trains (or resumes) the navigator's two policies; returns the loop's summary.

  Raises:
    FloatingPointError: a non-finite loss or parameters (the last good checkpoint is kept).
    checkpoint.CheckpointMismatchError / StorageError: see `train.loop`.
  """
  ckpt_lib.check_writable(workdir)
  parts, params = build(config)
  mesh = parallel.make_mesh()   # every device (of every process): the envs are sharded
  parallel.check_batch(parts.num_envs, mesh, "num_envs")
  pool = scene_pool(config.family, config.num_scenes)
  iteration = make_iteration(parts, pool, config.seed, mesh)
  frames = parts.num_envs * parts.episode_length
  total = max(1, -(-int(config.total_frames) // frames))

  def train_call(state, step):
    state, loss, finite, metrics = iteration(state, jnp.int32(step))
    metrics = dict(metrics)
    return loop.Step(state=state, loss=jnp.reshape(loss, (1,)), params_finite=finite,
                     metrics=metrics, show="episode/area_seen_m2")

  summary = loop.run(loop.Job(
      name="navigator", workdir=workdir, config=config, total_steps=total,
      log_every=config.log_every, eval_every=config.eval_every,
      checkpoint_every=config.checkpoint_every,
      init=lambda: init_state(parts, params, config.seed), train=train_call,
      step_of=lambda s: int(s["step"]), sidecar=lambda s: sidecar(config, parts),
      models=model_configs, max_seconds=float(config.get("max_seconds", 0.0)),
      max_to_keep=config.max_to_keep, tensorboard=config.tensorboard, progress=progress,
      shardings=lambda s: parallel.replicated(mesh),
      advice="lower ppo_global.learning_rate / ppo_local.learning_rate or "
             "ppo_*.max_grad_norm"))
  summary["frames_per_iteration"] = frames
  # Programs the jitted iteration compiled in this run: 1 unless something retraced it (a
  # changed shape, dtype or static value between iterations), which costs a full compile.
  summary["iteration_compiles"] = iteration._cache_size()
  return summary
