"""Fit a :class:`~dt_gym.models.state_policy.StateChunkPolicy` by masked MSE on recorded chunks.

Validation is on whole held-out episodes (windows of one episode are near-duplicates: a split by window would
measure memorisation); the weights of the best validation loss are kept (early stopping by selection).
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from dt_gym.models.state_policy import StateChunkPolicy, StatePolicyConfig
from dt_gym.normalize import compute_stats

__all__ = ["fit_state_policy"]


def _check(inputs: np.ndarray, targets: np.ndarray, mask: np.ndarray, episode: np.ndarray) -> None:
    n = len(inputs)
    if inputs.ndim != 2 or targets.ndim != 3 or mask.shape != targets.shape[:2] or episode.shape != (n,) \
            or len(targets) != n:
        raise ValueError(f"fit_state_policy: want inputs (N, D), targets (N, H, A), mask (N, H), episode (N,); got "
                         f"{inputs.shape}, {targets.shape}, {mask.shape}, {episode.shape}")
    for name, x in (("inputs", inputs), ("targets", targets)):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"fit_state_policy: {name} contain NaN or inf")
    if n == 0 or not mask.any():
        raise ValueError("fit_state_policy: no labelled windows")


def fit_state_policy(inputs: np.ndarray, targets: np.ndarray, mask: np.ndarray, episode: np.ndarray,
                     config: StatePolicyConfig | None = None, steps: int = 20_000, batch_size: int = 256,
                     lr: float = 1e-3, seed: int = 0, val_fraction: float = 0.1, val_every: int = 500,
                     progress: bool = True, embodiment=None, input_noise=None) -> tuple[StateChunkPolicy, dict]:
    """Train on windows ``inputs (N, D)`` -> ``targets (N, H, A)`` (normalized actions), where ``mask (N, H)`` marks
    the labelled steps and ``episode (N,)`` names each window's episode (the validation split is by episode).

    Returns ``(model, history)``; ``history`` has ``train_loss`` / ``val_loss`` per ``val_every`` steps, the
    selected ``best_step`` and the split sizes. AdamW with a cosine schedule; deterministic for a ``seed``.
    ``embodiment``: the robot (an :class:`~dt_gym.embodiment.Embodiment`; default: ``config.embodiment``'s).
    ``input_noise``: optional ``(D,)`` std of Gaussian noise added to every training batch's inputs (validation
    stays clean): a policy that will read *estimated* entries learns not to lean on what the estimate gets wrong."""
    inputs, targets = np.asarray(inputs, np.float32), np.asarray(targets, np.float32)
    mask, episode = np.asarray(mask, bool), np.asarray(episode)
    _check(inputs, targets, mask, episode)
    config = config or StatePolicyConfig(input_dim=inputs.shape[1], horizon=targets.shape[1])
    if (config.input_dim, config.horizon) != (inputs.shape[1], targets.shape[1]):
        raise ValueError(f"fit_state_policy: config wants inputs of {config.input_dim} and chunks of "
                         f"{config.horizon}, the data have {inputs.shape[1]} and {targets.shape[1]}")
    rng = np.random.default_rng(seed)
    eps = np.unique(episode)
    n_val = int(round(val_fraction * len(eps))) if len(eps) > 1 else 0
    val_eps = set(rng.choice(eps, n_val, replace=False).tolist()) if n_val else set()
    is_val = np.array([e in val_eps for e in episode.tolist()], bool)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    torch.manual_seed(seed)
    model = StateChunkPolicy(config, {"input": compute_stats(inputs[train_idx])}, embodiment)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    x_all, y_all, m_all = (torch.from_numpy(a) for a in (inputs, targets, mask.astype(np.float32)))
    noise = None
    if input_noise is not None:
        noise = torch.as_tensor(np.asarray(input_noise, np.float32))
        if noise.shape != (inputs.shape[1],) or not torch.isfinite(noise).all() or (noise < 0).any():
            raise ValueError(f"fit_state_policy: input_noise must be ({inputs.shape[1]},) finite stds >= 0, got "
                             f"{tuple(noise.shape)}")
    gen = torch.Generator().manual_seed(seed)

    def loss_of(idx, noisy: bool = False) -> torch.Tensor:
        x = x_all[idx]
        if noisy and noise is not None:
            x = x + noise * torch.randn(x.shape, generator=gen)
        err = ((model(x) - y_all[idx]) ** 2).mean(-1) * m_all[idx]
        return err.sum() / m_all[idx].sum().clamp(min=1)

    history = {"step": [], "train_loss": [], "val_loss": [], "train_windows": len(train_idx),
               "val_windows": len(val_idx), "val_episodes": len(val_eps)}
    best, best_state, running = np.inf, None, []
    from tqdm.auto import trange

    for step in trange(1, steps + 1, desc="state policy", disable=not progress, mininterval=2):
        idx = torch.from_numpy(rng.choice(train_idx, batch_size))
        loss = loss_of(idx, noisy=True)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if step % val_every == 0 or step == steps:
            with torch.no_grad():
                model.eval()
                val = float(np.mean([float(loss_of(torch.from_numpy(c))) for c in
                                     np.array_split(val_idx, max(1, len(val_idx) // 4096))])) if len(val_idx) \
                    else float(np.mean(running))
                model.train()
            history["step"].append(step)
            history["train_loss"].append(float(np.mean(running)))
            history["val_loss"].append(val)
            running = []
            if val < best:
                best, best_state, history["best_step"] = val, copy.deepcopy(model.state_dict()), step
    model.load_state_dict(best_state)
    model.eval()
    history["best_val_loss"] = best
    return model, history
