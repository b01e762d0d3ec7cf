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


def test_append_csv_takes_the_union_of_row_keys_and_widens_an_old_header(tmp_path):
  import csv
  path = str(tmp_path / "rows.csv")
  common.append_csv(path, [dict(mode="env", fps=1.0), dict(mode="eval", fps=2.0, stage=0.5)])
  common.append_csv(path, [dict(mode="env", fps=3.0)])                 # a subset: appended
  common.append_csv(path, [dict(mode="train", fps=4.0, x_ans=9.0)])    # a new key: widened
  with open(path, newline="") as f:
    reader = csv.DictReader(f)
    rows = list(reader)
  assert reader.fieldnames == ["mode", "fps", "stage", "x_ans"]
  assert [r["mode"] for r in rows] == ["env", "eval", "env", "train"]
  assert rows[0]["stage"] == "" and rows[1]["stage"] == "0.5" and rows[3]["x_ans"] == "9.0"


def test_comma_list_keeps_order_and_drops_empty_names():
  assert common.comma_list("env,eval,,train,") == ["env", "eval", "train"]
  assert common.comma_list("") == []
