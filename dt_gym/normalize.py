"""Mean/std standardization with training-set statistics that travel inside every checkpoint.

The paper standardizes action and trajectory dimensions independently with training-set statistics (Stage II);
the policy does the same for state, actions and trajectories. :class:`Normalizer` keeps the statistics as
buffers, so ``state_dict`` / safetensors save them with the weights, and :meth:`Normalizer.stats_dict`
gives a JSON copy for humans.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

__all__ = ["Normalizer", "compute_stats"]


def compute_stats(x: np.ndarray, min_std: float = 1e-3) -> dict[str, list[float]]:
    """Per-dimension mean and std over all leading axes of ``x`` (..., D); std floored at ``min_std`` so
    constant channels (a gripper that never moves in a split) do not blow up."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])
    if not np.all(np.isfinite(x)):
        raise ValueError("compute_stats: data contains NaN or inf")
    return {"mean": x.mean(0).tolist(), "std": np.maximum(x.std(0), min_std).tolist()}


class Normalizer(nn.Module):
    """Named ``(x - mean) / std`` transforms.

    Args:
        stats: ``{name: {"mean": [D], "std": [D]}}``.

    Example:
        >>> n = Normalizer({"state": {"mean": [1.0, 2.0], "std": [2.0, 4.0]}})
        >>> n.normalize("state", torch.tensor([3.0, 2.0])).tolist()
        [1.0, 0.0]
    """

    def __init__(self, stats: Mapping[str, Mapping[str, list[float]]]):
        super().__init__()
        self.names = tuple(sorted(stats))
        for name in self.names:
            mean = torch.as_tensor(stats[name]["mean"], dtype=torch.float32)
            std = torch.as_tensor(stats[name]["std"], dtype=torch.float32)
            if mean.shape != std.shape or mean.dim() != 1:
                raise ValueError(f"Normalizer: {name!r} mean/std must be equal-length vectors")
            if not torch.all(std > 0):
                raise ValueError(f"Normalizer: {name!r} has non-positive std")
            self.register_buffer(f"{name}_mean", mean)
            self.register_buffer(f"{name}_std", std)

    def dim(self, name: str) -> int:
        return int(getattr(self, f"{name}_mean").numel())

    def _get(self, name: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if name not in self.names:
            raise KeyError(f"Normalizer has no statistics for {name!r} (has {list(self.names)})")
        mean, std = getattr(self, f"{name}_mean"), getattr(self, f"{name}_std")
        if x.shape[-1] != mean.numel():
            raise ValueError(f"Normalizer: {name!r} expects last dim {mean.numel()}, got {tuple(x.shape)}")
        return mean.to(x.dtype), std.to(x.dtype)

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        mean, std = self._get(name, x)
        return (x - mean) / std

    def unnormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        mean, std = self._get(name, x)
        return x * std + mean

    def stats_dict(self) -> dict[str, dict[str, list[float]]]:
        return {n: {"mean": getattr(self, f"{n}_mean").tolist(), "std": getattr(self, f"{n}_std").tolist()}
                for n in self.names}
