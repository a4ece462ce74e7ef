"""Pre-norm Transformer with explicit keys/values, so a prefix can be encoded once and cached.

Flow-matching sampling calls the network ``K`` times with the same observation prefix and a new noisy suffix.
Because the prefix never attends to the suffix (see :mod:`dt_gym.models.attention`), each layer's prefix keys
and values are the same at every Euler step; :meth:`ExpertTransformer.prefill` computes them once and
:meth:`ExpertTransformer.forward_suffix` reuses them, as openpi's ``sample_actions`` fills its KV cache with
the prefix before the denoising loop. Attention is ``torch.nn.functional.scaled_dot_product_attention`` with a
boolean mask (True = may attend), except when training under CPU bf16 autocast (see :meth:`SelfAttention.attend`).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["KVCache", "GELU_APPROXIMATIONS", "attention_bias", "SelfAttention", "TransformerBlock",
           "ExpertTransformer"]

# nn.GELU's ``approximate``: "none" is the exact (erf) GELU; "tanh" the approximation that policy checkpoints
# without a ``gelu`` config field were trained with (4x slower on this CPU, and no more accurate)
GELU_APPROXIMATIONS = ("none", "tanh")

KVCache = list[tuple[torch.Tensor, torch.Tensor]]  # per layer: keys, values, each (B, heads, N_prefix, head_dim)


def _no_empty_rows(mask: torch.Tensor) -> torch.Tensor:
    """Let fully masked query rows (padded tokens) attend their own position so softmax never sees an all-False
    row (which gives NaN); the outputs at padded positions are never read."""
    nq, nk = mask.shape[-2:]
    empty = ~mask.any(-1, keepdim=True)  # (B, Nq, 1)
    if not bool(empty.any()):
        return mask
    diag = torch.zeros(nq, nk, dtype=torch.bool, device=mask.device)
    diag[torch.arange(nq), torch.arange(nk - nq, nk)] = True  # query i is key (nk - nq + i): suffix-aligned
    return mask | (empty & diag)


def attention_bias(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Boolean ``(B, Nq, Nk)`` mask -> additive ``(B, 1, Nq, Nk)`` bias (0 / -inf) in ``dtype``.

    Same attention as the boolean mask (bit for bit in fp32); made once per sampling call instead of converted by
    ``scaled_dot_product_attention`` at every layer of every Euler step, which costs a quarter of its time at
    these sizes."""
    mask = _no_empty_rows(mask)
    return torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill_(~mask, float("-inf"))[:, None]


class SelfAttention(nn.Module):
    """Multi-head self-attention that can prepend cached keys/values of earlier (prefix) tokens."""

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"SelfAttention: d_model {d_model} is not divisible by num_heads {num_heads}")
        self.num_heads, self.head_dim, self.dropout = num_heads, d_model // num_heads, dropout
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def project_kv(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(B, N, D)`` -> queries, keys, values, each ``(B, heads, N, head_dim)``."""
        B, N, _ = x.shape
        q, k, v = self.qkv(x).view(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        return q, k, v

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Queries ``(B, h, Nq, d)`` over keys/values ``(B, h, Nk, d)`` with ``mask`` ``(B, Nq, Nk)`` bool, or an
        additive bias ``(B, 1, Nq, Nk)`` from :func:`attention_bias`."""
        p = self.dropout if self.training else 0.0
        bias = mask[:, None] if mask.dtype == torch.bool else mask
        if q.device.type == "cpu" and torch.is_grad_enabled() and torch.is_autocast_enabled("cpu"):
            y = _explicit_attention(q, k, v, bias, p)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, dropout_p=p)
        B, _, Nq, _ = y.shape
        return self.out(y.transpose(1, 2).reshape(B, Nq, -1))


def _explicit_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, bias: torch.Tensor,
                        dropout: float) -> torch.Tensor:
    """softmax(q k^T / sqrt(d) + bias) v, written out, for training under CPU bf16 autocast: the math SDPA backend
    (which :func:`dt_gym.models.precision.autocast` picks there, the flash one being slower in bf16) also guards
    against fully masked rows (``isneginf`` + ``all`` + ``where`` over every score), 7-9% of a training step, and
    our masks never have one (:func:`_no_empty_rows`). Same function as SDPA; the softmax runs in fp32."""
    if bias.dtype == torch.bool:
        bias = torch.zeros(bias.shape, dtype=torch.float32, device=bias.device).masked_fill_(~bias, float("-inf"))
    scores = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(q.shape[-1])) + bias.float()
    weights = torch.softmax(scores, dim=-1)
    if dropout > 0:
        weights = F.dropout(weights, dropout)
    return torch.matmul(weights, v)


class TransformerBlock(nn.Module):
    """Pre-norm block: ``x + Attn(LN(x))``, then ``x + MLP(LN(x))`` (GELU MLP of width ``mlp_ratio * D``;
    ``gelu`` is its ``approximate``, one of :data:`GELU_APPROXIMATIONS`)."""

    def __init__(self, d_model: int, num_heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0,
                 gelu: str = "none"):
        super().__init__()
        if gelu not in GELU_APPROXIMATIONS:
            raise ValueError(f"TransformerBlock: gelu must be one of {GELU_APPROXIMATIONS}, got {gelu!r}")
        self.norm1 = nn.LayerNorm(d_model)
        self.attn = SelfAttention(d_model, num_heads, dropout)
        self.norm2 = nn.LayerNorm(d_model)
        hidden = int(round(mlp_ratio * d_model))
        self.mlp = nn.Sequential(nn.Linear(d_model, hidden), nn.GELU(approximate=gelu), nn.Dropout(dropout),
                                 nn.Linear(hidden, d_model))

    def forward(self, x: torch.Tensor, mask: torch.Tensor,
                past: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Args:
            x: ``(B, N, D)`` tokens of this call.
            mask: ``(B, N, N_past + N)`` bool; keys are the cached tokens followed by ``x``.
            past: cached ``(keys, values)`` of earlier tokens, each ``(B, heads, N_past, head_dim)``.

        Returns:
            ``(B, N, D)`` outputs and this call's own ``(keys, values)`` (without ``past``).
        """
        q, k, v = self.attn.project_kv(self.norm1(x))
        k_all, v_all = (k, v) if past is None else (torch.cat([past[0], k], 2), torch.cat([past[1], v], 2))
        x = x + self.attn.attend(q, k_all, v_all, mask)
        x = x + self.mlp(self.norm2(x))
        return x, (k, v)


class ExpertTransformer(nn.Module):
    """Stack of :class:`TransformerBlock` with a final LayerNorm; full, prefill and cached-suffix passes.

    Args:
        d_model: token width ``D``.
        num_layers: number of blocks.
        num_heads: attention heads (``D`` must be divisible by it).
        mlp_ratio: MLP hidden width as a multiple of ``D``.
        dropout: dropout on attention weights and MLP hidden units (training only).
        gelu: the MLPs' GELU approximation (:data:`GELU_APPROXIMATIONS`).
    """

    def __init__(self, d_model: int, num_layers: int, num_heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0,
                 gelu: str = "none"):
        super().__init__()
        self.blocks = nn.ModuleList(TransformerBlock(d_model, num_heads, mlp_ratio, dropout, gelu)
                                    for _ in range(num_layers))
        self.norm = nn.LayerNorm(d_model)

    @staticmethod
    def _check(x: torch.Tensor, mask: torch.Tensor, n_keys: int, allow_bias: bool = False) -> None:
        B, N = x.shape[:2]
        if allow_bias and mask.dtype.is_floating_point:
            if mask.shape != (B, 1, N, n_keys):
                raise ValueError(f"ExpertTransformer: attention bias must be ({B}, 1, {N}, {n_keys}), got "
                                 f"{tuple(mask.shape)}")
            return
        if mask.dtype != torch.bool or mask.shape != (B, N, n_keys):
            raise ValueError(f"ExpertTransformer: mask must be bool ({B}, {N}, {n_keys}), got "
                             f"{tuple(mask.shape)} {mask.dtype}")

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Full pass: ``x`` ``(B, N, D)`` with ``mask`` ``(B, N, N)`` -> normalized outputs ``(B, N, D)``."""
        self._check(x, mask, x.shape[1])
        mask = _no_empty_rows(mask)
        for block in self.blocks:
            x, _ = block(x, mask)
        return self.norm(x)

    def prefill(self, prefix: torch.Tensor, mask: torch.Tensor) -> KVCache:
        """Encode the prefix once and return every layer's keys/values.

        Args:
            prefix: ``(B, Np, D)`` prefix tokens.
            mask: ``(B, Np, Np)`` bool prefix-to-prefix mask (the prefix must not attend to any later token).

        Returns:
            One ``(keys, values)`` pair per layer, each ``(B, heads, Np, head_dim)``.
        """
        self._check(prefix, mask, prefix.shape[1])
        mask = _no_empty_rows(mask)
        cache: KVCache = []
        x = prefix
        for i, block in enumerate(self.blocks):
            if i == len(self.blocks) - 1:  # the last layer's prefix outputs are never used: keys/values suffice
                _, k, v = block.attn.project_kv(block.norm1(x))
                cache.append((k, v))
                break
            x, kv = block(x, mask)
            cache.append(kv)
        return cache

    def forward_suffix(self, suffix: torch.Tensor, cache: KVCache, mask: torch.Tensor) -> torch.Tensor:
        """Suffix pass over a cached prefix.

        Args:
            suffix: ``(B, Ns, D)`` suffix tokens.
            cache: from :meth:`prefill` (same batch).
            mask: ``(B, Ns, Np + Ns)`` bool, the suffix rows of the full mask, or their
                :func:`attention_bias` ``(B, 1, Ns, Np + Ns)`` (made once for all Euler steps).

        Returns:
            ``(B, Ns, D)`` normalized suffix outputs, equal (to float tolerance) to the suffix rows of
            :meth:`forward` on ``cat([prefix, suffix], 1)``.
        """
        if len(cache) != len(self.blocks):
            raise ValueError(f"ExpertTransformer: cache has {len(cache)} layers, model has {len(self.blocks)}")
        self._check(suffix, mask, cache[0][0].shape[2] + suffix.shape[1], allow_bias=True)
        if mask.dtype == torch.bool:
            mask = _no_empty_rows(mask)
        x = suffix
        for block, past in zip(self.blocks, cache):
            x, _ = block(x, mask, past)
        return self.norm(x)
