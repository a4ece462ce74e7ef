"""A LeRobot-style policy as the refiner's ``sampler``: ``n`` candidate chunks of one observation.

LeRobot's policies (ACT, Diffusion Policy, pi0 / pi0.5, SmolVLA) share one contract: ``reset()``,
``select_action(batch)`` and ``predict_action_chunk(batch) -> (B, H, A)``, where ``batch`` is a dict of tensors
keyed by LeRobot feature names (``observation.images.<cam>`` as float ``(B, 3, H, W)`` in ``[0, 1]``,
``observation.state`` ``(B, S)``, ``task`` a list of strings) and the output is in the policy's normalized action
space. :func:`lerobot_sampler` turns any such object into ``fn(obs, n) -> (n, H, A)`` for
:class:`dt_gym.wrappers.DTRefineWrapper` (``sampler=``):

* ``preprocess(obs) -> batch`` builds the policy's batch from a dt_gym observation (default:
  :func:`lerobot_batch` with a :class:`~dt_gym.data.lerobot.LeRobotMapping`'s feature names); LeRobot's own
  pre-processor pipeline (normalization) goes here for a real checkpoint;
* flow-matching and diffusion policies whose ``predict_action_chunk`` takes ``noise=`` (pi0, pi0.5, SmolVLA) get
  all ``n`` candidates from ONE batched call: the batch repeated ``n`` times and ``n`` noise draws of
  ``noise_shape`` (default: the policy's ``config.chunk_size`` x ``config.max_action_dim``); other policies are
  called ``n`` times (their own sampling makes the candidates differ);
* ``postprocess(chunk) -> chunk`` maps the output back to the env's action space (LeRobot's post-processor,
  unnormalization, cropping padded action dims).

The noise comes from a generator seeded by ``seed`` and advanced per call, so a run is repeatable.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping

import numpy as np
import torch

__all__ = ["lerobot_sampler", "lerobot_batch"]


def lerobot_batch(obs: Mapping, views: Mapping[str, str], state_key: str = "observation.state",
                  instruction: str | None = None, device: str | torch.device = "cpu") -> dict:
    """A LeRobot batch of one dt_gym observation: each view ``(H, W, 3)`` uint8 as ``(1, 3, H, W)`` float in
    ``[0, 1]`` under its LeRobot name (``views``: dt_gym view -> LeRobot feature), the state ``(1, S)``, ``task``."""
    batch = {}
    for view, key in views.items():
        img = torch.as_tensor(np.asarray(obs[view]))
        if img.dtype != torch.uint8 or img.dim() != 3 or img.shape[-1] != 3:
            raise ValueError(f"lerobot_batch: view {view!r} must be (H, W, 3) uint8, got {tuple(img.shape)} "
                             f"{img.dtype}")
        batch[key] = img.permute(2, 0, 1)[None].to(device, torch.float32) / 255.0
    batch[state_key] = torch.as_tensor(np.asarray(obs["state"]), dtype=torch.float32, device=device)[None]
    if instruction is not None:
        batch["task"] = [instruction]
    return batch


def _takes_noise(policy) -> bool:
    try:
        return "noise" in inspect.signature(policy.predict_action_chunk).parameters
    except (TypeError, ValueError):
        return False


def _repeat(batch: Mapping, n: int) -> dict:
    out = {}
    for k, v in batch.items():
        if torch.is_tensor(v):
            out[k] = v.repeat_interleave(n, 0)
        elif isinstance(v, (list, tuple)):
            out[k] = [x for x in v for _ in range(n)]
        else:
            out[k] = v
    return out


def lerobot_sampler(policy, preprocess: Callable[[Mapping], dict], postprocess: Callable | None = None,
                    noise_shape: tuple[int, int] | None = None, seed: int = 0) -> Callable[[Mapping, int], np.ndarray]:
    """``fn(obs, n) -> (n, H, A)`` candidate chunks of ``policy`` (module docstring)."""
    if not callable(getattr(policy, "predict_action_chunk", None)):
        raise TypeError(f"lerobot_sampler: {type(policy).__name__} has no predict_action_chunk(batch) (LeRobot's "
                        f"policy contract)")
    if not callable(preprocess):
        raise TypeError("lerobot_sampler: preprocess must be a function obs -> batch (e.g. lerobot_batch)")
    batched = _takes_noise(policy)
    if batched and noise_shape is None:
        cfg = getattr(policy, "config", None)
        noise_shape = (getattr(cfg, "chunk_size", None), getattr(cfg, "max_action_dim", None))
        if None in noise_shape:
            raise ValueError("lerobot_sampler: the policy takes noise= but its config has no chunk_size / "
                             "max_action_dim; pass noise_shape=(H, D)")
    generator = torch.Generator().manual_seed(seed)

    def sample(obs: Mapping, n: int) -> np.ndarray:
        batch = preprocess(obs)
        with torch.no_grad():
            if batched:
                noise = torch.randn((n, *noise_shape), generator=generator)
                device = next((v.device for v in batch.values() if torch.is_tensor(v)), torch.device("cpu"))
                chunks = policy.predict_action_chunk(_repeat(batch, n), noise=noise.to(device))
            else:
                chunks = torch.cat([torch.as_tensor(policy.predict_action_chunk(batch)) for _ in range(n)])
        if postprocess is not None:
            chunks = postprocess(chunks)
        chunks = chunks.detach().cpu().numpy() if torch.is_tensor(chunks) else np.asarray(chunks)
        if chunks.ndim != 3 or chunks.shape[0] != n:
            raise ValueError(f"lerobot_sampler: the policy gave chunks of shape {chunks.shape}, expected ({n}, H, A)")
        return chunks.astype(np.float32)

    return sample
