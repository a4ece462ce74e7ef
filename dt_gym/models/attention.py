"""Block-marker attention masks (big_vision / openpi rule) and the paper's group-causal layout.

A sequence is described by one integer *block marker* per token: ``0`` continues the current block, ``1``
starts a new one. With ``c = cumsum(markers)``, query ``i`` may attend key ``j`` iff ``c[j] <= c[i]``: tokens
see their own block and every earlier block, never a later one. Examples (rows are queries):

* ``[1 1 1 1]``: causal; ``[0 0 1 1]``: bidirectional prefix then causal suffix (prefix-LM);
* ``[0 0 1 0 0]``: a bidirectional prefix, then one bidirectional block that sees the prefix.

The paper's group-causal mask (Sec. "Trajectory-Guided Action Generation") is
``[0] * n_prefix + [1] * H + [1] * H``: observation/language prefix, H trajectory tokens, H action tokens, each
suffix token its own block, so a trajectory token sees the prefix and trajectory tokens up to its own
position, an action token sees the prefix, the whole trajectory stream and actions up to its own position, and
the prefix sees no suffix token (which is what makes the prefix KV cache exact).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["make_attention_mask", "group_causal_markers", "suffix_labels", "format_mask"]


def make_attention_mask(block_markers: torch.Tensor | Sequence[int],
                        pad_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Boolean attention mask from block markers (openpi ``make_attn_mask`` semantics).

    Args:
        block_markers: ``(N,)`` or ``(B, N)`` integers/bools, 1 where a token starts a new block.
        pad_mask: optional ``(B, N)`` or ``(N,)`` bool, True for real tokens; padded tokens are neither queried
            nor attended (a padded query's row is all False).

    Returns:
        ``(B, N, N)`` bool (``(1, N, N)`` for unbatched inputs without ``pad_mask``); ``mask[b, i, j]`` is True
        iff query ``i`` may attend key ``j``.
    """
    m = torch.as_tensor(block_markers)
    if m.dtype == torch.bool:
        m = m.long()
    if m.dtype.is_floating_point or m.dim() not in (1, 2):
        raise ValueError(f"make_attention_mask: block_markers must be (N,) or (B, N) integers, got "
                         f"{tuple(m.shape)} {m.dtype}")
    if m.dim() == 1:
        m = m[None]
    if torch.any((m != 0) & (m != 1)):
        raise ValueError("make_attention_mask: block_markers must be 0 or 1")
    c = torch.cumsum(m, dim=1)
    mask = c[:, None, :] <= c[:, :, None]  # (B, Nq, Nk): key block index <= query block index
    if pad_mask is not None:
        p = torch.as_tensor(pad_mask, device=mask.device)
        if p.dtype != torch.bool:
            raise ValueError(f"make_attention_mask: pad_mask must be bool, got {p.dtype}")
        if p.dim() == 1:
            p = p[None]
        if p.shape[-1] != m.shape[-1] or p.dim() != 2:
            raise ValueError(f"make_attention_mask: pad_mask shape {tuple(p.shape)} does not match markers "
                             f"{tuple(m.shape)}")
        mask = mask & p[:, None, :] & p[:, :, None]
    return mask


def group_causal_markers(n_prefix: int, horizon: int, trajectory_guidance: bool = True) -> torch.Tensor:
    """Block markers of the paper's group-causal layout ``[prefix | trajectory (H) | actions (H)]``.

    Args:
        n_prefix: number of prefix tokens (images, state, instruction), all bidirectional (marker 0).
        horizon: ``H``, tokens per suffix stream; each suffix token starts its own block (marker 1).
        trajectory_guidance: False drops the trajectory stream (``[prefix | actions (H)]``), the paper's
            "DT w/o trajectory guidance" / pi0.5 action-only layout.

    Returns:
        ``(n_prefix + 2H,)`` (or ``(n_prefix + H,)``) long tensor for :func:`make_attention_mask`.
    """
    if n_prefix < 1 or horizon < 1:
        raise ValueError(f"group_causal_markers: need n_prefix >= 1 and horizon >= 1, got {n_prefix}, {horizon}")
    n_streams = 2 if trajectory_guidance else 1
    return torch.tensor([0] * n_prefix + [1] * (n_streams * horizon), dtype=torch.long)


def suffix_labels(n_prefix: int, horizon: int, trajectory_guidance: bool = True) -> list[str]:
    """Token labels ``p0.., t0.., a0..`` matching :func:`group_causal_markers` (for :func:`format_mask`)."""
    labels = [f"p{i}" for i in range(n_prefix)]
    if trajectory_guidance:
        labels += [f"t{i}" for i in range(horizon)]
    return labels + [f"a{i}" for i in range(horizon)]


def format_mask(mask: torch.Tensor, labels: Sequence[str] | None = None) -> str:
    """Render an ``(N, N)`` (or ``(1, N, N)``) boolean mask as text: rows are queries, ``1`` = may attend.

    Example:
        >>> print(format_mask(make_attention_mask([0, 1, 1]), ["p", "t", "a"]))
          p t a
        p 1 . .
        t 1 1 .
        a 1 1 1
    """
    m = torch.as_tensor(mask)
    if m.dim() == 3 and m.shape[0] == 1:
        m = m[0]
    if m.dim() != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"format_mask: need an (N, N) mask, got {tuple(m.shape)}")
    n = m.shape[0]
    labels = [str(i) for i in range(n)] if labels is None else [str(s) for s in labels]
    if len(labels) != n:
        raise ValueError(f"format_mask: {len(labels)} labels for a {n}x{n} mask")
    w = max(len(s) for s in labels)
    lines = [" " * w + " " + " ".join(s.rjust(w) for s in labels)]
    for i in range(n):
        cells = " ".join(("1" if bool(m[i, j]) else ".").rjust(w) for j in range(n))
        lines.append(labels[i].rjust(w) + " " + cells)
    return "\n".join(lines)
