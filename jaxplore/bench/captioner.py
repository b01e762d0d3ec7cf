"""`jaxplore bench captioner`: tokens/s, captions/s and MFU of the captioner.

Modes (each row one batch size B):
  train   `caption.train.xe_train_step` (forward + backward + LAMB under the Noam schedule,
          donated), B captions of `max_len` target tokens per step;
  greedy  `caption.decode.greedy_decode` with the KV cache, B captions per call;
  beam    `caption.decode.beam_search` (`--beam` K beams), B captions per call.
The model is the `--size` preset (`caption.captioner.SIZES`; `--d-model/--heads/--layers`
override it, for tests) on random grid features [B, N, F] (default 7 x 7 = 49 tokens of 768,
a ViT-B/32 CLIP at 224 px); randomly initialised weights, since speed does not depend on the
values. Compilation (`jit.lower(...).compile()`) is timed apart, one warm-up call follows,
then `--steps` timed calls end in `block_until_ready`.

Every caption is decoded to the full `max_len` tokens: the config's [EOS] id is set outside
the vocabulary, so no sequence ever ends and the while-loop always runs `max_len` steps (the
worst case; a trained model stops when all B captions of a batch have ended). Training
captions have no [PAD] either, so a step has B * max_len target tokens.

FLOPs are XLA's count of the lowered program (`common.xla_flops`: the GPU-compiled module
hides matmuls in cuBLAS calls). Train: the step. Decoding: cost analysis counts a while-loop
body once, so a call's FLOPs are those of the prefill (encoder + cross-attention K/V) plus
`max_len` times those of one `extend`
step at B (greedy) or B * K (beam) rows (top-k and the cache gather of beam search are not
counted). MFU = achieved FLOP/s / the device's dense bf16 peak (`common.PEAK_BF16`); null on
a device not in the table (CPU included), with the reason in `mfu_note`.

`--profile DIR`: after a point is timed, `--profile-calls` more calls run under the JAX
profiler (`bench.profile`); its device-time breakdown (busy fraction, matmul share, longest
kernels) is printed and appended to DIR/kernels.csv, the trace kept under DIR/<mode>-b<B>/.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
from flax import nnx

from jaxplore.bench import common
from jaxplore.bench import profile as profile_lib
from jaxplore.bench import scaling
from jaxplore.caption import captioner as cap_lib
from jaxplore.caption import decode as decode_lib
from jaxplore.caption import train as ctrain

MODES = ("train", "greedy", "beam")


def make_model(size: str, vocab: int, feature_dim: int, max_len: int, dtype: str,
               d_model: int = 0, heads: int = 0, layers: int = 0):
  """(graphdef, params, cfg) of a randomly initialised preset captioner.

  Args:
    size: 'tiny' | 'small' | 'base' (`cap_lib.SIZES`).
    vocab: V, output vocabulary. feature_dim: F. max_len: positional table = decode length.
    dtype: compute dtype ('float32' | 'bfloat16'); parameters are float32.
    d_model, heads, layers: non-zero values override the preset (decoder layers; the
      encoder keeps its 3 layers).
  """
  if size not in cap_lib.SIZES:
    raise ValueError(f"--size {size!r}: choose one of {', '.join(cap_lib.SIZES)}")
  cfg = cap_lib.captioner_config(size, vocab, feature_dim, max_len=max_len, dtype=dtype,
                                 eos_id=vocab)  # an [EOS] never emitted: full-length decodes
  over = {k: v for k, v in (("d_model", d_model), ("num_heads", heads),
                            ("dec_layers", layers)) if v}
  cfg = dataclasses.replace(cfg, **over)
  if cfg.d_model % cfg.num_heads:
    raise ValueError(f"d_model {cfg.d_model} is not divisible by {cfg.num_heads} heads")
  graphdef, params = nnx.split(cap_lib.make_captioner(cfg))
  return graphdef, params, cfg


def _inputs(cfg: cap_lib.CaptionerConfig, batch: int, tokens: int, key):
  """Random features float32 [B, N, F] and captions int32 [B, max_len + 1] ([BOS] w..)."""
  kf, kt = jax.random.split(key)
  feats = jax.random.normal(kf, (batch, tokens, cfg.feature_dim), jnp.float32)
  words = jax.random.randint(kt, (batch, cfg.max_len), 3, cfg.vocab_size, jnp.int32)
  caps = jnp.concatenate([jnp.full((batch, 1), cfg.bos_id, jnp.int32), words], axis=1)
  return feats, caps


def _compile(jitted, *args, **static):
  """(compiled, compile seconds, XLA FLOPs of the lowered program)."""
  t0 = time.perf_counter()
  lowered = jitted.lower(*args, **static)
  compiled = lowered.compile()
  return compiled, time.perf_counter() - t0, common.xla_flops(lowered)


def measure_train(graphdef, params, cfg, batch: int, steps: int, tokens: int,
                  profile=None) -> dict:
  """One row: the jitted XE step at B captions (params are copied: the step donates).

  profile: None, or `profile(run)` (`profile.point_profiler`) given one more step.
  """
  tx = ctrain.make_xe_optimizer(ctrain.XEConfig(), cfg.d_model)
  params = jax.tree.map(jnp.copy, params)
  opt_state = tx.init(params)
  feats, caps = _inputs(cfg, batch, tokens, jax.random.key(1))
  b = ctrain.CaptionBatch(feats, caps)
  compiled, compile_s, flops = _compile(ctrain.xe_train_step, graphdef, tx, params,
                                       opt_state, b)
  params, opt_state, m = compiled(params, opt_state, b)  # warm-up; donated state threads on
  jax.block_until_ready(m)
  t = time.perf_counter()
  for _ in range(steps):
    params, opt_state, m = compiled(params, opt_state, b)
  jax.block_until_ready((params, opt_state, m))
  sec = (time.perf_counter() - t) / steps
  if profile is not None:
    def one_step():
      nonlocal params, opt_state
      params, opt_state, out = compiled(params, opt_state, b)
      return out
    profile(one_step)
  if not math.isfinite(float(m["loss"])):
    raise FloatingPointError(f"train step at batch {batch}: non-finite loss {m['loss']}")
  if int(m["tokens"]) != batch * cfg.max_len:
    raise AssertionError(f"{int(m['tokens'])} target tokens, expected {batch * cfg.max_len}")
  return _row("train", cfg, batch, 1, steps, tokens, sec, compile_s, flops)


def _decode_flops(graphdef, params, cfg, feats, rows_per_image: int) -> float | None:
  """prefill + max_len x one extend step (XLA counts), for one decode call."""
  def prefill(p, f):
    model = nnx.merge(graphdef, p)
    memory, mask = model.encode(f)
    memory = jnp.repeat(memory, rows_per_image, axis=0)
    mask = jnp.repeat(mask, rows_per_image, axis=0)
    return model.prefill(memory, mask, cfg.max_len)

  def extend(p, token, t, cache):
    return nnx.merge(graphdef, p).extend(token, t, cache)

  f_pre = common.xla_flops(jax.jit(prefill).lower(params, feats))
  cache = jax.eval_shape(prefill, params, feats)
  token = jax.ShapeDtypeStruct((feats.shape[0] * rows_per_image,), jnp.int32)
  f_ext = common.xla_flops(jax.jit(extend).lower(params, token,
                                                 jax.ShapeDtypeStruct((), jnp.int32), cache))
  if f_pre is None or f_ext is None:
    return None
  return f_pre + cfg.max_len * f_ext


def measure_decode(mode: str, graphdef, params, cfg, batch: int, steps: int, tokens: int,
                   beam: int, profile=None) -> dict:
  """One row: captions/s of greedy decoding or beam search at B images per call."""
  feats, _ = _inputs(cfg, batch, tokens, jax.random.key(2))
  if mode == "greedy":
    compiled, compile_s, _ = _compile(decode_lib.greedy_decode, graphdef, params, feats,
                                      max_len=cfg.max_len)
    k = 1
  else:
    compiled, compile_s, _ = _compile(decode_lib.beam_search, graphdef, params, feats,
                                      max_len=cfg.max_len, beam_size=beam)
    k = beam
  flops = _decode_flops(graphdef, params, cfg, feats, k)
  out = compiled(params, feats)  # warm-up
  jax.block_until_ready(out)
  t = time.perf_counter()
  for _ in range(steps):
    out = compiled(params, feats)
  jax.block_until_ready(out)
  sec = (time.perf_counter() - t) / steps
  if profile is not None:
    profile(lambda: compiled(params, feats))
  if int((out[0] != cfg.pad_id).sum(-1).min()) != cfg.max_len:
    raise AssertionError("a caption ended before max_len: the timing is not the full decode")
  return _row(mode, cfg, batch, k, steps, tokens, sec, compile_s, flops)


def _row(mode, cfg, batch, beam, steps, tokens, sec_per_step, compile_s, flops) -> dict:
  device = jax.devices()[0].device_kind
  achieved = flops / sec_per_step if flops is not None else None
  peak, mfu, note = common.mfu(achieved, device, cfg.dtype)
  return dict(impl="jax", mode=mode, size=_size_name(cfg), d_model=cfg.d_model,
              heads=cfg.num_heads, dec_layers=cfg.dec_layers, enc_layers=cfg.enc_layers,
              vocab=cfg.vocab_size, feature_tokens=tokens, feature_dim=cfg.feature_dim,
              max_len=cfg.max_len, beam=beam, batch=batch, steps=steps, dtype=cfg.dtype,
              captions_per_s=batch / sec_per_step,
              tokens_per_s=batch * cfg.max_len / sec_per_step,
              step_ms=1e3 * sec_per_step, compile_s=compile_s, flops_per_step=flops,
              achieved_flops_per_s=achieved, peak_flops_per_s=peak, mfu=mfu, mfu_note=note,
              device=device)


def _size_name(cfg) -> str:
  """The preset's name, or 'custom' where --d-model/--heads/--layers changed it."""
  for name, (layers, d, h) in cap_lib.SIZES.items():
    if (cfg.dec_layers, cfg.d_model, cfg.num_heads) == (layers, d, h):
      return name
  return "custom"


DTYPES = ("float32", "bfloat16")
# The preset overrides: 0 keeps the preset's value, and is left out of the CSV's command.
PRESET_OVERRIDES = ("d_model", "heads", "layers")


@dataclasses.dataclass(frozen=True)
class Options:
  """The flags of `jaxplore bench captioner` (same names and defaults).

  Attributes:
    batch: comma-separated batch sizes, captions per call (per device with `devices`).
    steps: timed calls per measurement.
    modes: comma-separated subset of MODES (train, greedy, beam).
    size: the paper's captioner preset, 'tiny', 'small' or 'base' (caption.captioner.SIZES).
    dtype: compute dtype, 'float32' or 'bfloat16' (parameters stay float32).
    beam: beam size K of mode beam, >= 2.
    tokens: visual tokens N per image (49 = a ViT-B/32 CLIP's 7x7 grid at 224 px).
    feature_dim: visual feature width F.
    max_len: caption length, tokens.
    vocab: vocabulary size V, >= 4.
    d_model: override the preset's width (0: keep).
    heads: override the preset's attention heads (0: keep).
    layers: override the preset's decoder layers (0: keep; the encoder has 3).
    csv: append the rows to this CSV file (None: no file; the scaling mode's default).
    json: print the rows as JSON.
    profile: trace each point into this folder and print its device-time breakdown
      (None: no trace).
    profile_calls: traced calls per point (>= 1 with profile).
    devices: '' (one device), or the scaling mode's comma-separated device counts,
      e.g. '1,2,4,8' (`bench.scaling`: XE train tokens/s on each).
  """
  batch: str = "1,64,1024"
  steps: int = 10
  modes: str = "train,greedy,beam"
  size: str = "tiny"
  dtype: str = "float32"
  beam: int = 3
  tokens: int = 49
  feature_dim: int = 768
  max_len: int = 24
  vocab: int = 4000
  d_model: int = 0
  heads: int = 0
  layers: int = 0
  csv: str | None = None
  json: bool = False
  profile: str | None = None
  profile_calls: int = 3
  devices: str = ""

  def __post_init__(self):
    common.batch_sizes(self.batch, example="1,64,1024")
    if self.steps < 1:
      raise ValueError(f"--steps={self.steps} must be >= 1")
    if self.profile and self.profile_calls < 1:
      raise ValueError(f"--profile-calls={self.profile_calls} must be >= 1")
    if self.beam < 2:
      raise ValueError(f"--beam={self.beam} must be >= 2 (mode greedy is beam 1)")
    if self.tokens < 1 or self.feature_dim < 1 or self.max_len < 1 or self.vocab < 4:
      raise ValueError("--tokens, --feature-dim, --max-len must be >= 1 and --vocab >= 4")
    if self.size not in cap_lib.SIZES:
      raise ValueError(f"--size {self.size!r}: choose one of {', '.join(cap_lib.SIZES)}")
    if self.dtype not in DTYPES:
      raise ValueError(f"--dtype={self.dtype!r} must be one of {', '.join(DTYPES)}")
    for flag, v in (("d-model", self.d_model), ("heads", self.heads), ("layers", self.layers)):
      if v < 0:
        raise ValueError(f"--{flag}={v} must be >= 0 (0: keep the preset's)")
    bad = [m for m in self.mode_list if m not in MODES]
    if bad:
      raise ValueError(f"--modes: unknown {bad}; choose from {','.join(MODES)}")
    if self.devices:
      scaling.parse_devices(self.devices)

  @property
  def batches(self) -> list[int]:
    """The batch sizes of `batch`, [int]."""
    return common.batch_sizes(self.batch)

  @property
  def mode_list(self) -> list[str]:
    """The modes of `modes`, in the order given."""
    return common.comma_list(self.modes)


def main(opts: Options) -> list[dict]:
  """Runs `jaxplore bench captioner` (the scaling mode with opts.devices); returns the rows
  (also appended to opts.csv)."""
  if opts.devices:   # the scaling mode: 1..N devices, --batch per device
    return scaling.captioner(opts)
  batches, modes = opts.batches, opts.mode_list
  graphdef, params, cfg = make_model(opts.size, opts.vocab, opts.feature_dim, opts.max_len,
                                     opts.dtype, opts.d_model, opts.heads, opts.layers)
  n_params = sum(x.size for x in jax.tree.leaves(params))
  print(f"captioner {_size_name(cfg)}: d {cfg.d_model}, {cfg.num_heads} heads, "
        f"{cfg.enc_layers}+{cfg.dec_layers} layers, {n_params / 1e6:.1f} M parameters, "
        f"{cfg.dtype}; features {opts.tokens} x {cfg.feature_dim}; {cfg.max_len} tokens",
        flush=True)
  def measure(mode, b):
    prof = profile_lib.point_profiler(
        opts.profile, opts.profile_calls, bench="captioner", mode=mode, batch=b,
        config=f"size={_size_name(cfg)} d={cfg.d_model} {cfg.dtype}")
    if mode == "train":
      r = measure_train(graphdef, params, cfg, b, opts.steps, opts.tokens, prof)
    else:
      r = measure_decode(mode, graphdef, params, cfg, b, opts.steps, opts.tokens, opts.beam,
                         prof)
    return dict(r, params=n_params)

  def line(r):
    gf = None if r["flops_per_step"] is None else r["flops_per_step"] / 1e9
    tf = None if r["achieved_flops_per_s"] is None else r["achieved_flops_per_s"] / 1e12
    return (f"{r['mode']:>6} {r['batch']:>5} {r['captions_per_s']:>11,.1f} "
            f"{r['tokens_per_s']:>11,.0f} {r['step_ms']:>9.2f} {r['compile_s']:>9.1f} "
            f"{common.fmt(gf, '10.3f')} {common.fmt(tf, '8.3f')} {common.fmt(r['mfu'], '7.2%')}")

  rows = common.sweep(modes, batches, measure, line,
                      f"{'mode':>6} {'B':>5} {'captions/s':>11} {'tokens/s':>11} {'ms/step':>9} "
                      f"{'compile s':>9} {'GFLOP/step':>10} {'TFLOP/s':>8} {'MFU':>7}")
  command = common.command(
      "captioner", opts, ("batch", "steps", "modes", "size", "dtype", "beam", "tokens",
                          "feature_dim", "max_len", "vocab", *PRESET_OVERRIDES),
      omit=lambda k, v: k in PRESET_OVERRIDES and not v)
  return common.finish(rows, command, opts.csv, opts.json)
