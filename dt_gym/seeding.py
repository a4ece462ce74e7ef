"""Per-episode random streams: every draw an episode makes derives from (run seed, episode seed, replan index).

A generator shared by the sub-envs of a vector env makes an episode's noise depend on which episodes happened
to run beside it (with ``--num-envs 2`` the per-episode outcomes of a 10-episode run changed in 4 of 10 episodes
against one env at a time). Here each replan of each episode gets its own ``torch.Generator``, seeded from a hash
of ``(run seed, episode seed, replan index, stream)`` (NumPy's ``SeedSequence``, which mixes every word into the
state, so nearby seeds give unrelated streams). An episode then draws the same noise alone, in a vector env of
any size, in any order, or on another machine.

Streams keep independent consumers independent: ``"policy"`` (the proposal's flow-matching noise, then the extra
policy samples of the refiner's candidate set, in that order) and ``"refiner"`` (perturbations, CEM rounds, the
random and softmax rules), so changing the number of candidates never changes the proposal.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["derive_seed", "replan_generator", "replan_generators", "STREAMS", "randn", "randint", "multinomial"]

STREAMS = ("policy", "refiner", "env", "expert", "continuation")


def _word(part) -> int:
    if isinstance(part, str):
        return zlib.crc32(part.encode())  # stable across processes (unlike hash())
    if isinstance(part, (bool, np.bool_)) or not isinstance(part, (int, np.integer)):
        raise TypeError(f"derive_seed: parts must be ints or strings, got {part!r}")
    if part < 0:
        raise ValueError(f"derive_seed: parts must be >= 0, got {part}")
    return int(part)


def derive_seed(*parts: int | str) -> int:
    """A 63-bit seed that depends on every part (ints >= 0 of any size, or strings), the same on every machine."""
    words = []
    for p in parts:
        w = _word(p)
        while True:  # SeedSequence takes 32-bit words: split big ints
            words.append(w & 0xFFFFFFFF)
            w >>= 32
            if not w:
                break
        words.append(len(words))  # a separator, so (1, 23) and (12, 3) differ
    state = np.random.SeedSequence(words).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def replan_generator(run_seed: int, episode_seed: int, replan: int, stream: str,
                     device: torch.device | str = "cpu") -> torch.Generator:
    """The generator of one replan of one episode for ``stream`` (see the module docstring)."""
    if stream not in STREAMS:
        raise ValueError(f"replan_generator: unknown stream {stream!r}; choose from {STREAMS}")
    return torch.Generator(device=device).manual_seed(derive_seed(run_seed, episode_seed, replan, stream))


def replan_generators(run_seed: int, keys: Sequence[tuple[int, int]], stream: str,
                      device: torch.device | str = "cpu") -> list[torch.Generator]:
    """One generator per ``(episode seed, replan index)`` of ``keys`` (a batch of rows)."""
    return [replan_generator(run_seed, e, r, stream, device) for e, r in keys]


Generators = "torch.Generator | Sequence[torch.Generator] | None"  # one for the batch, or one per row


def _rows(shape: Sequence[int], generators: Sequence[torch.Generator]) -> tuple[int, ...]:
    G = len(generators)
    if not shape or shape[0] % G:
        raise ValueError(f"per-row draws: leading size of {tuple(shape)} is not a multiple of {G} generators")
    return (shape[0] // G, *shape[1:])


def randn(shape: Sequence[int], generator: Generators = None, dtype: torch.dtype = torch.float32,
          device: torch.device | str | None = None) -> torch.Tensor:
    """``torch.randn(shape)``; with a list of ``G`` generators, row block ``g`` (``shape[0] / G`` rows each) is
    drawn from generator ``g`` alone, so a row's values do not depend on the other rows of the batch."""
    if generator is None or isinstance(generator, torch.Generator):
        dev = device if device is not None else (generator.device if generator is not None else None)
        return torch.randn(tuple(shape), generator=generator, dtype=dtype, device=dev)
    per = _rows(shape, generator)
    out = torch.cat([torch.randn(per, generator=g, dtype=dtype, device=g.device) for g in generator])
    return out if device is None else out.to(device)


def randint(low: int, high: int, shape: Sequence[int], generator: Generators = None,
            device: torch.device | str | None = None) -> torch.Tensor:
    """``torch.randint``; per row block with a list of generators (see :func:`randn`)."""
    if generator is None or isinstance(generator, torch.Generator):
        dev = device if device is not None else (generator.device if generator is not None else None)
        return torch.randint(low, high, tuple(shape), generator=generator, device=dev)
    per = _rows(shape, generator)
    out = torch.cat([torch.randint(low, high, per, generator=g, device=g.device) for g in generator])
    return out if device is None else out.to(device)


def multinomial(probs: torch.Tensor, generator: Generators = None) -> torch.Tensor:
    """One draw per row of ``(B, N)`` probabilities -> ``(B,)``; per row with a list of generators."""
    if generator is None or isinstance(generator, torch.Generator):
        return torch.multinomial(probs, 1, generator=generator)[:, 0]
    if len(generator) != probs.shape[0]:
        raise ValueError(f"multinomial: {len(generator)} generators for {probs.shape[0]} rows")
    return torch.stack([torch.multinomial(p.to(g.device), 1, generator=g)[0].to(probs.device)
                        for p, g in zip(probs, generator)])
