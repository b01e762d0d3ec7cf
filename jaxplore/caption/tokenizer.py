"""A WordPiece caption tokenizer trained on our captions, wrapped for transformers.

No pretrained tokenizer is reachable offline (and `CLIPTokenizer.from_pretrained(<hub name>)`
offline silently returns a 2-token tokenizer), so we train one with `tokenizers` on the
caption strings and always check its size on load.

Special tokens have fixed ids so the models can hard-code them:
  [PAD]=0, [BOS]=1, [EOS]=2, [UNK]=3.
"""
from __future__ import annotations

import os
from typing import Iterable

import numpy as np

PAD, BOS, EOS, UNK = "[PAD]", "[BOS]", "[EOS]", "[UNK]"
SPECIALS = (PAD, BOS, EOS, UNK)
PAD_ID, BOS_ID, EOS_ID, UNK_ID = 0, 1, 2, 3


class TokenizerError(RuntimeError, ValueError):
  """A tokenizer folder is missing, unreadable or holds a tokenizer that is not ours.

  A ValueError too, so the CLI reports it as one line (naming the folder and the fix).
  """


def _offline() -> None:
  # Everything here reads local folders; never let transformers try the hub.
  os.environ.setdefault("HF_HUB_OFFLINE", "1")
  os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


def train_tokenizer(captions: Iterable[str], vocab_size: int = 4000, min_frequency: int = 1):
  """Trains a lower-casing WordPiece tokenizer on caption strings.

  Args:
    captions: caption strings (any case; they are lower-cased and accent-stripped).
    vocab_size: upper bound on the vocabulary, specials included.
    min_frequency: minimum pair frequency for a merge.

  Returns:
    A `transformers.PreTrainedTokenizerFast` whose encodings are ``[BOS] ... [EOS]``.
  """
  _offline()
  from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors
  from tokenizers import trainers

  tok = Tokenizer(models.WordPiece(unk_token=UNK, continuing_subword_prefix="##"))
  tok.normalizer = normalizers.Sequence(
      [normalizers.NFD(), normalizers.Lowercase(), normalizers.StripAccents()])
  # BERT pre-tokenisation splits punctuation off words, like COCO's PTB tokenisation does.
  tok.pre_tokenizer = pre_tokenizers.BertPreTokenizer()
  trainer = trainers.WordPieceTrainer(
      vocab_size=vocab_size, min_frequency=min_frequency, special_tokens=list(SPECIALS),
      continuing_subword_prefix="##")
  tok.train_from_iterator(list(captions), trainer=trainer)
  tok.post_processor = processors.TemplateProcessing(
      single=f"{BOS} $A {EOS}", special_tokens=[(BOS, BOS_ID), (EOS, EOS_ID)])
  tok.decoder = decoders.WordPiece(prefix="##")
  return _wrap(tok)


def _wrap(tok):
  from transformers import PreTrainedTokenizerFast

  fast = PreTrainedTokenizerFast(
      tokenizer_object=tok, pad_token=PAD, bos_token=BOS, eos_token=EOS, unk_token=UNK)
  check_tokenizer(fast)
  return fast


def check_tokenizer(tokenizer, min_size: int = 8) -> None:
  """Raises `TokenizerError` unless `tokenizer` has our specials at their ids and a sane size.

  Args:
    tokenizer: a `PreTrainedTokenizerFast`.
    min_size: smallest acceptable len(tokenizer) (4 specials + a few words).
  """
  n = len(tokenizer)
  if n < min_size:
    raise TokenizerError(
        f"tokenizer has only {n} tokens (< {min_size}); this is what transformers returns "
        "for a hub name offline. Train one with jaxplore.caption.tokenizer.train_tokenizer "
        "and load it from its local folder.")
  ids = tokenizer.convert_tokens_to_ids(list(SPECIALS))
  if ids != [PAD_ID, BOS_ID, EOS_ID, UNK_ID]:
    raise TokenizerError(f"special token ids {dict(zip(SPECIALS, ids))} are not "
                         f"{dict(zip(SPECIALS, range(4)))}: not a jaxplore caption tokenizer")


def save_tokenizer(tokenizer, path: str) -> None:
  """`save_pretrained` into a local folder (tokenizer.json + configs)."""
  tokenizer.save_pretrained(path)


def load_tokenizer(path: str):
  """Loads a tokenizer saved by `save_tokenizer` from a local folder, offline.

  Raises:
    TokenizerError: the folder has no tokenizer.json, it cannot be read, or the tokenizer
      fails `check_tokenizer` (one line naming the folder and the fix).
  """
  _offline()
  from transformers import PreTrainedTokenizerFast

  fix = ("restore the tokenizer/ folder the training run wrote (it is saved next to the "
         "checkpoints), or train one with train_tokenizer and save_tokenizer")
  if not os.path.isfile(os.path.join(path, "tokenizer.json")):
    raise TokenizerError(f"no tokenizer.json in {path!r}. Fix: {fix}")
  try:
    tok = PreTrainedTokenizerFast.from_pretrained(path, local_files_only=True)
  except Exception as err:  # noqa: BLE001 - tokenizers raises bare Exceptions on bad JSON
    reason = " ".join(str(err).split())[:160] or type(err).__name__
    raise TokenizerError(f"cannot read the tokenizer in {path!r} ({reason}); it is damaged. "
                         f"Fix: {fix}") from None
  try:
    check_tokenizer(tok)
  except TokenizerError as err:
    raise TokenizerError(f"{path}: {err}") from None
  return tok


def encode_captions(tokenizer, captions: list[str], max_len: int) -> np.ndarray:
  """Tokenises captions to a padded id matrix.

  Args:
    tokenizer: ours (ids [BOS] w_1 .. w_n [EOS]).
    captions: B strings.
    max_len: L; longer captions are truncated, keeping the final [EOS].

  Returns:
    int32 [B, L] ids, right-padded with PAD_ID=0.
  """
  out = np.full((len(captions), max_len), PAD_ID, np.int32)
  for i, ids in enumerate(tokenizer(list(captions), add_special_tokens=True)["input_ids"]):
    if len(ids) > max_len:
      ids = ids[:max_len - 1] + [EOS_ID]
    out[i, :len(ids)] = ids
  return out


def decode_ids(tokenizer, ids) -> list[str]:
  """Decodes id rows, stopping at the first [EOS] and dropping specials.

  Args:
    tokenizer: ours.
    ids: int [B, L] (with or without a leading [BOS]).

  Returns:
    B caption strings.
  """
  ids = np.asarray(ids)
  out = []
  for row in ids:
    row = [int(t) for t in row]
    if BOS_ID in row[:1]:
      row = row[1:]
    if EOS_ID in row:
      row = row[:row.index(EOS_ID)]
    out.append(tokenizer.decode(row, skip_special_tokens=True,
                                clean_up_tokenization_spaces=True).strip())
  return out
