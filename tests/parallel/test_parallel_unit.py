"""jaxplore.parallel on the test process's one device: the mesh, batch checks, placement,
process ranges, the start-up rule; and the one-device identities the sharded jobs rely on
(PPO minibatches drawn from [T, B], the mapper's shuffle from [T, B])."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxplore import checkpoint as ckpt_lib
from jaxplore import parallel
from jaxplore.rl import ppo
from jaxplore.train import mapper_data


def test_mesh_over_the_devices_and_its_shardings():
  mesh = parallel.make_mesh()
  assert mesh.axis_names == ("data",) and parallel.size(mesh) == len(jax.devices()) == 1
  assert parallel.batch_sharding(mesh).spec == jax.sharding.PartitionSpec("data")
  assert parallel.batch_sharding(mesh, axis=1).spec == jax.sharding.PartitionSpec(None, "data")
  assert parallel.replicated(mesh).spec == jax.sharding.PartitionSpec()
  with pytest.raises(ValueError, match=r"devices=2: this host has 1 cpu device"):
    parallel.make_mesh(2)
  with pytest.raises(ValueError, match="devices is empty"):
    parallel.make_mesh([])


def test_check_batch_names_the_setting():
  mesh = parallel.make_mesh()
  parallel.check_batch(3, mesh, "num_envs")   # one device shares any batch
  with pytest.raises(ValueError, match=r"num_envs=0 must be a multiple of the 1 devices.*"
                                       r"set num_envs=1"):
    parallel.check_batch(0, mesh, "num_envs")
  with pytest.raises(ValueError, match="leaves' dimension 0 differ"):
    parallel.shard_batch({"a": jnp.zeros(2), "b": jnp.zeros(3)}, mesh)


@pytest.mark.parametrize("n,k", [(10, 3), (8, 8), (3, 5), (0, 2), (1000, 7)])
def test_process_ranges_are_balanced_blocks_that_cover_the_items(n, k):
  ranges = [parallel.process_range(n, p, k) for p in range(k)]
  # numpy's array_split: the same balanced, contiguous blocks
  expected = [list(b) for b in np.array_split(np.arange(n), k)]
  assert [list(r) for r in ranges] == expected
  assert list(parallel.process_range(n)) == list(range(n))   # one process: everything


def test_distributed_only_when_the_environment_asks():
  assert not parallel.distributed_requested({})
  assert not parallel.distributed_requested({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "1"})
  assert not parallel.distributed_requested({"SLURM_NTASKS": "4"})   # no job: not SLURM
  assert parallel.distributed_requested({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "4"})
  assert parallel.distributed_requested({"OMPI_COMM_WORLD_SIZE": "2"})
  assert parallel.distributed_requested({"JAX_COORDINATOR_ADDRESS": "h:1234"})
  assert parallel.initialize({}) is False   # nothing asked: a no-op
  with pytest.raises(ValueError, match="JAX_NUM_PROCESSES='two' must be an integer"):
    parallel.initialize({"JAX_COORDINATOR_ADDRESS": "localhost:1", "JAX_NUM_PROCESSES": "two"})


def test_placement_on_one_device_keeps_the_values():
  mesh = parallel.make_mesh()
  tree = {"x": jnp.arange(6.0).reshape(3, 2), "k": jax.random.split(jax.random.key(1), 3),
          "s": jnp.float32(2.0)}
  placed = parallel.shard_batch(tree, mesh)
  assert placed["x"].sharding == parallel.batch_sharding(mesh)
  assert placed["s"].sharding == parallel.replicated(mesh)   # no batch axis: replicated
  np.testing.assert_array_equal(placed["x"], tree["x"])
  np.testing.assert_array_equal(jax.random.key_data(placed["k"]), jax.random.key_data(tree["k"]))
  assert parallel.place(placed, parallel.batch_shardings(placed, mesh))["x"] is placed["x"]
  rep = parallel.replicate(tree, mesh)
  assert all(x.sharding == parallel.replicated(mesh) for x in jax.tree.leaves(rep))
  assert parallel.constrain(tree, None) is tree
  local = {"x": np.arange(8.0).reshape(4, 2)}
  np.testing.assert_array_equal(parallel.host_local_batch(local, mesh, 4)["x"], local["x"])
  assert parallel.gather_hosts(local, 4) is local   # one process: its block is everything
  np.testing.assert_array_equal(parallel.to_host(placed)["x"], np.asarray(tree["x"]))
  assert parallel.primary_first(lambda: 5, "x") == 5 and parallel.is_primary()


def test_restore_into_a_target_sharding(tmp_path):
  mesh = parallel.make_mesh()
  state = {"w": jnp.arange(4.0), "carry": jnp.ones((2, 3)), "empty": jnp.zeros((2, 0))}
  ck = ckpt_lib.Checkpointer(str(tmp_path))
  ck.save(1, state, {"kind": "t"})
  sh = {"w": parallel.replicated(mesh), "carry": parallel.batch_sharding(mesh),
        "empty": parallel.batch_sharding(mesh)}
  out = ck.restore(parallel.with_shardings(jax.eval_shape(lambda: state), sh))
  for k in state:
    assert out[k].sharding == sh[k], k
    np.testing.assert_array_equal(out[k], state[k])
  plain = ck.restore(jax.eval_shape(lambda: state))   # no sharding: as before meshes
  assert not isinstance(plain["w"].sharding, jax.sharding.NamedSharding)
  ck.close()


class _MLP(nnx.Module):
  def __init__(self, k, a, *, rngs):
    self.h = nnx.Linear(k, 16, rngs=rngs)
    self.pi = nnx.Linear(16, a, rngs=rngs)
    self.v = nnx.Linear(16, 1, rngs=rngs)

  def __call__(self, obs):
    h = jnp.tanh(self.h(obs))
    return self.pi(h), self.v(h)[..., 0]


def test_ppo_minibatches_from_a_time_by_env_batch_equal_the_flattened_ones():
  t, b, k, a = 6, 4, 5, 3
  rng = np.random.default_rng(0)
  batch = ppo.Batch(obs=jnp.asarray(rng.normal(size=(t, b, k)), jnp.float32),
                    action=jnp.asarray(rng.integers(0, a, (t, b)), jnp.int32),
                    logp=jnp.asarray(-rng.uniform(0.5, 2, (t, b)), jnp.float32),
                    value=jnp.asarray(rng.normal(size=(t, b)), jnp.float32),
                    advantage=jnp.asarray(rng.normal(size=(t, b)), jnp.float32),
                    returns=jnp.asarray(rng.normal(size=(t, b)), jnp.float32))
  graphdef, params = nnx.split(_MLP(k, a, rngs=nnx.Rngs(0)))
  cfg = ppo.PPOConfig(epochs=2, minibatches=3)
  tx = ppo.make_optimizer(cfg)
  # XLA's default CPU emitters, which users run: bit equality is a property of one compiler,
  # and the suite's older emitters (tests/conftest.py) order a reduction of these two
  # layouts differently.
  update = jax.jit(ppo.ppo_update, static_argnames=("graphdef", "cfg", "tx"),
                   compiler_options={"xla_cpu_use_fusion_emitters": True})
  key = jax.random.key(4)
  p1, o1, m1 = update(params, tx.init(params), batch, key, graphdef=graphdef, cfg=cfg, tx=tx)
  p2, o2, m2 = update(params, tx.init(params), ppo.flatten_rollout(batch), key,
                      graphdef=graphdef, cfg=cfg, tx=tx)
  for x, y in zip(jax.tree.leaves((p1, o1, m1)), jax.tree.leaves((p2, o2, m2))):
    np.testing.assert_array_equal(x, y)   # bit for bit: the same samples, the same order
  with pytest.raises(ValueError, match="N=24 must be a multiple of PPOConfig.minibatches=5"):
    ppo.ppo_update(params, tx.init(params), batch, key, graphdef, ppo.PPOConfig(minibatches=5),
                   tx)


def test_mapper_shuffle_gathers_the_time_major_rows():
  t, b = 3, 4
  samples = {"x": jnp.arange(t * b * 2, dtype=jnp.float32).reshape(t, b, 2),
             "y": jnp.arange(t * b).reshape(t, b)}
  key = jax.random.key(2)
  out = mapper_data.flatten_and_shuffle(samples, key)
  perm = np.asarray(jax.random.permutation(key, t * b))
  for name, x in samples.items():   # the reshape-then-permute it replaces
    np.testing.assert_array_equal(out[name], np.asarray(x).reshape((t * b,) + x.shape[2:])[perm])
  flat = mapper_data.flatten_and_shuffle(samples, None)
  np.testing.assert_array_equal(flat["y"], np.arange(t * b))
