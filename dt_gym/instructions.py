"""Language instructions as fixed-width byte arrays, so they can ride in an observation ``Box``
(:class:`dt_gym.wrappers.InstructionObservation` writes them, :class:`dt_gym.policy.DreamTrajectoryPolicy` reads
them). Plain numpy: no Gymnasium needed to decode.
"""

from __future__ import annotations

import numpy as np

__all__ = ["INSTRUCTION_KEY", "encode_instruction", "decode_instruction"]

INSTRUCTION_KEY = "instruction"


def encode_instruction(text: str, max_bytes: int) -> np.ndarray:
    """``text`` as ``(max_bytes,)`` uint8 UTF-8 bytes padded with zeros; too long raises ``ValueError``."""
    data = str(text).encode("utf-8")
    if len(data) > max_bytes:
        raise ValueError(f"instruction {text!r} is {len(data)} UTF-8 bytes, more than max_bytes={max_bytes}; "
                         f"construct InstructionObservation(env, max_bytes={len(data)}) or larger")
    if b"\0" in data:
        raise ValueError(f"instruction {text!r} contains a NUL character, which ends the encoded text")
    out = np.zeros(max_bytes, np.uint8)
    out[:len(data)] = np.frombuffer(data, np.uint8)
    return out


def decode_instruction(encoded) -> str | list[str]:
    """Inverse of :func:`encode_instruction`: ``(L,)`` -> str, ``(n, L)`` -> one str per row."""
    arr = np.asarray(encoded)
    if arr.ndim not in (1, 2) or not np.issubdtype(arr.dtype, np.integer) or arr.min(initial=0) < 0 \
            or arr.max(initial=0) > 255:
        raise ValueError(f"an encoded instruction must be uint8 bytes (L,) or (n, L), got {arr.dtype} {arr.shape}")
    rows = arr.reshape(-1, arr.shape[-1]).astype(np.uint8)
    try:
        texts = [bytes(r).split(b"\0", 1)[0].decode("utf-8") for r in rows]
    except UnicodeDecodeError as e:
        raise ValueError(f"observation 'instruction' is not UTF-8 text ({e})") from None
    return texts[0] if arr.ndim == 1 else texts
