"""bench.common.xla_flops: the lowered program's FLOPs, also where the backend has no
lowered cost analysis (CUDA through the PJRT plugin returns None there)."""
import jax
import jax.numpy as jnp
import pytest

from jaxplore.bench import common


def _matmul_lowered():
  a = jnp.ones((64, 32), jnp.float32)
  b = jnp.ones((32, 16), jnp.float32)
  return jax.jit(lambda a, b: a @ b).lower(a, b)


class _NoLoweredCost:
  """A lowered program whose backend gives no lowered cost analysis (returns or raises)."""

  def __init__(self, lowered, raises: bool):
    self._lowered, self._raises = lowered, raises

  def cost_analysis(self):
    if self._raises:
      raise NotImplementedError("Lowered.cost_analysis not implemented on platform 'cuda'")
    return None

  def compiler_ir(self, dialect):
    return self._lowered.compiler_ir(dialect)


def test_xla_flops_counts_a_matmul():
  assert common.xla_flops(_matmul_lowered()) == 2 * 64 * 32 * 16


@pytest.mark.parametrize("raises", [False, True])
def test_xla_flops_falls_back_to_the_cpu_count_of_the_lowered_hlo(raises):
  lowered = _matmul_lowered()
  assert common.xla_flops(_NoLoweredCost(lowered, raises)) == common.xla_flops(lowered)


def test_xla_flops_is_none_where_nothing_counts():
  class Opaque:
    def cost_analysis(self):
      return None
  assert common.xla_flops(Opaque()) is None
