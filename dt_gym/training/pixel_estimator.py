"""Fit a :class:`~dt_gym.models.pixel_estimator.PixelObjectEstimator` by MSE on standardized targets.

Validation is on whole held-out episodes (frames of one episode are near-duplicates); the weights of the best
validation loss are kept. The reported error is per output in target units (mean absolute error), so a caller
can say "the cube is placed to within 4 mm".
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from dt_gym.models.pixel_estimator import PixelEstimatorConfig, PixelObjectEstimator
from dt_gym.normalize import compute_stats

__all__ = ["fit_pixel_estimator"]


def _check(images: dict, targets: np.ndarray, episode: np.ndarray, config: PixelEstimatorConfig) -> None:
    n = len(targets)
    if targets.ndim != 2 or targets.shape[1] != len(config.outputs) or episode.shape != (n,):
        raise ValueError(f"fit_pixel_estimator: want targets (N, {len(config.outputs)}) and episode (N,), got "
                         f"{targets.shape}, {episode.shape}")
    for k in config.image_keys:
        img = images.get(k)
        if img is None or img.shape != (n, *config.image_size, 3) or img.dtype != np.uint8:
            got = None if img is None else (img.shape, img.dtype)
            raise ValueError(f"fit_pixel_estimator: view {k!r} must be ({n}, {config.image_size[0]}, "
                             f"{config.image_size[1]}, 3) uint8, got {got}")
    if not np.all(np.isfinite(targets)):
        raise ValueError("fit_pixel_estimator: targets contain NaN or inf")
    if n < 2:
        raise ValueError("fit_pixel_estimator: need at least 2 frames")


def fit_pixel_estimator(images: dict[str, np.ndarray], targets: np.ndarray, episode: np.ndarray,
                        config: PixelEstimatorConfig, embodiment=None, steps: int = 3000, batch_size: int = 64,
                        lr: float = 1e-3, seed: int = 0, val_fraction: float = 0.1, val_every: int = 250,
                        provenance: dict | None = None, progress: bool = True) -> tuple[PixelObjectEstimator, dict]:
    """Train on frames ``images {view: (N, H, W, 3) uint8}`` -> ``targets (N, P)``, ``episode (N,)`` naming each
    frame's episode (the validation split is by episode). Returns ``(model, history)``; ``history`` has the losses
    per ``val_every`` steps, ``best_step`` and ``val_mae`` (per output name, target units, at the best step).
    AdamW with a cosine schedule; deterministic for a ``seed``."""
    from tqdm.auto import trange

    targets, episode = np.asarray(targets, np.float32), np.asarray(episode)
    _check(images, targets, episode, config)
    rng = np.random.default_rng(seed)
    eps = np.unique(episode)
    n_val = max(1, int(round(val_fraction * len(eps)))) if len(eps) > 1 else 0
    val_eps = set(rng.choice(eps, n_val, replace=False).tolist()) if n_val else set()
    is_val = np.isin(episode, list(val_eps))
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    torch.manual_seed(seed)
    model = PixelObjectEstimator(config, {"target": compute_stats(targets[train_idx])}, embodiment, provenance)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    views = {k: torch.from_numpy(images[k]) for k in config.image_keys}
    y_all = torch.from_numpy(targets)
    y_norm = model.normalizer.normalize("target", y_all)

    def predict(idx) -> torch.Tensor:
        return model({k: v[idx] for k, v in views.items()}, normalized=True)

    history = {"step": [], "train_loss": [], "val_loss": [], "train_frames": len(train_idx),
               "val_frames": len(val_idx), "val_episodes": len(val_eps)}
    best, best_state, running = np.inf, None, []
    for step in trange(1, steps + 1, desc="pixel estimator", disable=not progress, mininterval=2):
        idx = torch.from_numpy(rng.choice(train_idx, batch_size))
        loss = ((predict(idx) - y_norm[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if step % val_every == 0 or step == steps:
            idx_eval = val_idx if len(val_idx) else train_idx
            model.eval()
            with torch.no_grad():
                pred = torch.cat([predict(torch.from_numpy(c)) for c in
                                  np.array_split(idx_eval, max(1, len(idx_eval) // 256))])
            model.train()
            val = float(((pred - y_norm[idx_eval]) ** 2).mean())
            history["step"].append(step)
            history["train_loss"].append(float(np.mean(running)))
            history["val_loss"].append(val)
            running = []
            if val < best:
                mae = (model.normalizer.unnormalize("target", pred) - y_all[idx_eval]).abs().mean(0)
                best, best_state, history["best_step"] = val, copy.deepcopy(model.state_dict()), step
                history["val_mae"] = {o: float(m) for o, m in zip(config.outputs, mae)}
    model.load_state_dict(best_state)
    model.eval()
    history["best_val_loss"] = best
    return model, history
