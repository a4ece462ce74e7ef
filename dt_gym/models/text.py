"""Instruction encoding: a word-level tokenizer over the task vocabulary and learned word embeddings.

The paper's VLA reads the instruction with pi0.5's PaliGemma language model. Training from scratch on a handful
of task templates does not need a pretrained language model: a word-level vocabulary built from the training
instructions (and saved in the checkpoint config, so the ids never drift) with learned embeddings is enough.
Any other encoder (e.g. a frozen sentence-embedding model) plugs in through the :class:`TextEncoder` protocol.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from dt_gym.config_checks import check_numbers

__all__ = ["PAD_TOKEN", "UNK_TOKEN", "TextConfig", "TextEncoder", "WordTokenizer", "LearnedTextEncoder",
           "split_words", "build_vocabulary"]

PAD_TOKEN, UNK_TOKEN = "[PAD]", "[UNK]"
_WORD = re.compile(r"[a-z0-9]+")


def split_words(text: str) -> list[str]:
    """Lower-case alphanumeric words of ``text`` (punctuation and whitespace separate words and are dropped)."""
    if not isinstance(text, str):
        raise TypeError(f"instruction must be a str, got {type(text).__name__}")
    return _WORD.findall(text.lower())


def build_vocabulary(texts: Iterable[str]) -> tuple[str, ...]:
    """Sorted unique words of the training instructions (special tokens are added by the tokenizer)."""
    words = sorted({w for t in texts for w in split_words(t)})
    if not words:
        raise ValueError("build_vocabulary: the instructions contain no words")
    return tuple(words)


@dataclass
class TextConfig:
    vocabulary: tuple[str, ...] = ()  # task words from build_vocabulary(train instructions); stored in checkpoints
    max_length: int = 24  # most words an instruction may have; a longer one raises ValueError (no silent cut)
    strict: bool = False  # True: unknown words raise ValueError; False: they map to [UNK]
    encoder: str = "learned"  # "learned": LearnedTextEncoder; "external": a TextEncoder passed to the model

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        self.vocabulary = tuple(self.vocabulary)
        if self.encoder not in ("learned", "external"):
            raise ValueError(f"TextConfig.encoder must be 'learned' or 'external', got {self.encoder!r}")
        if self.max_length < 1:
            raise ValueError(f"TextConfig.max_length must be >= 1, got {self.max_length}")
        bad = [w for w in self.vocabulary if split_words(w) != [w]]
        if bad:
            raise ValueError(f"TextConfig.vocabulary must hold lower-case alphanumeric words, got {bad[:5]}")
        if len(set(self.vocabulary)) != len(self.vocabulary):
            raise ValueError("TextConfig.vocabulary has duplicate words")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["vocabulary"] = list(self.vocabulary)
        return d


@runtime_checkable
class TextEncoder(Protocol):
    """What the policy needs from an instruction encoder.

    Attributes:
        out_dim: width ``D_text`` of the returned tokens (the policy projects it to its own width).

    ``encode(texts)`` takes ``B`` instructions and returns ``(tokens (B, L, D_text) float, pad_mask (B, L)
    bool)``, True for real tokens; ``L >= 1`` may differ between calls. A pooled sentence embedding is
    ``L = 1``. If the encoder is an ``nn.Module`` registered on the policy, its weights are saved with it.
    """

    out_dim: int

    def encode(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]: ...


class WordTokenizer:
    """Words to ids over a fixed vocabulary: ``[PAD] = 0``, ``[UNK] = 1``, then the vocabulary in order.

    Unknown words map to ``[UNK]`` by default (an unseen instruction still runs, with less information); with
    ``strict=True`` they raise ``ValueError`` naming the words.

    Example:
        >>> tok = WordTokenizer(("open", "the", "drawer"), max_length=8)
        >>> ids, mask = tok(["open the drawer", "open it"])
        >>> ids.tolist(), mask.tolist()
        ([[2, 3, 4], [2, 1, 0]], [[True, True, True], [True, True, False]])
    """

    def __init__(self, vocabulary: Sequence[str], max_length: int, strict: bool = False):
        self.vocabulary = tuple(vocabulary)
        if not self.vocabulary:
            raise ValueError("WordTokenizer: empty vocabulary (build it with build_vocabulary(train instructions))")
        self.max_length, self.strict = int(max_length), bool(strict)
        self._ids = {w: i + 2 for i, w in enumerate(self.vocabulary)}

    @property
    def vocab_size(self) -> int:
        return len(self.vocabulary) + 2

    def __call__(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """``B`` instructions -> ids ``(B, L)`` long and pad mask ``(B, L)`` bool, ``L`` = longest (>= 1)."""
        if isinstance(texts, str) or not isinstance(texts, Sequence):
            raise TypeError(f"instructions must be a list of str, got {type(texts).__name__}")
        words = [split_words(t) for t in texts]
        long = [(t, len(w)) for t, w in zip(texts, words) if len(w) > self.max_length]
        if long:
            raise ValueError(f"instruction {long[0][0]!r} has {long[0][1]} words, more than "
                             f"TextConfig.max_length={self.max_length}")
        unknown = sorted({w for ws in words for w in ws if w not in self._ids})
        if unknown and self.strict:
            raise ValueError(f"unknown instruction words {unknown} (not in the {len(self.vocabulary)}-word task "
                             f"vocabulary; strict=True)")
        L = max([1] + [len(w) for w in words])
        ids = torch.zeros(len(texts), L, dtype=torch.long)
        for b, ws in enumerate(words):
            ids[b, : len(ws)] = torch.tensor([self._ids.get(w, 1) for w in ws], dtype=torch.long)
        return ids, ids != 0


class LearnedTextEncoder(nn.Module):
    """:class:`WordTokenizer` + learned word and position embeddings: ``B`` strings -> ``(B, L, dim)``, ``(B, L)``.

    Args:
        cfg: the vocabulary, max length and strictness.
        dim: embedding width (the policy's ``d_model``).
    """

    def __init__(self, cfg: TextConfig, dim: int):
        super().__init__()
        self.tokenizer = WordTokenizer(cfg.vocabulary, cfg.max_length, cfg.strict)
        self.out_dim = dim
        self.word = nn.Embedding(self.tokenizer.vocab_size, dim, padding_idx=0)
        self.position = nn.Parameter(torch.randn(cfg.max_length, dim) * 0.02)

    def encode(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        ids, mask = self.tokenizer(texts)
        ids, mask = ids.to(self.word.weight.device), mask.to(self.word.weight.device)
        return self.word(ids) + self.position[: ids.shape[1]], mask
