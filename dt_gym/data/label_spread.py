"""How far a data set's action labels lie outside a policy's action normalization (a check before fine-tuning).

A policy checkpoint standardizes actions with the per-channel mean and standard deviation of its training demos
and computes its loss in that space. Expert labels of states the demos never visit can command what the demos
barely did: on the ARX LIFT analogue the shipped trajectory-guided policy's base-yaw channel has a standard
deviation of 0.082 (normalized units), and the state-only expert, asked at the states the policy's own rollouts
reach, turns the base at its limit (1.0, 12 standard deviations) for whole drives. Fine-tuning on a round of such
labels collapsed the policy (docs/results.md, "What broke the candidate: a pure first round"), while a round with half
the steps driven by the expert (beta 0.5) stayed close to the demos and improved it. :func:`label_spread`
measures this before any training: the share of windows whose target chunk has an entry beyond
``threshold_sd`` standard deviations, and the mean absolute standardized entry per channel.

Example:
    >>> # spread = label_spread(["round_01/dagger_ArxLift-OpenDrawer.h5"], read_stats(policy_dir)["actions"])
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

__all__ = ["label_spread", "spread_warning", "THRESHOLD_SD", "WARN_SHARE"]

THRESHOLD_SD = 6.0  # standardized |entry| beyond which a window counts as far outside the demos
# Measured shares on ARX OpenDrawer (validation of issue 26's DAgger rounds, shipped policy's normalization):
# low-noise DART episodes 0.27, a beta-0.5 round 0.15, pure rounds of the shipped policy 0.88-0.89 (collapsed).
WARN_SHARE = 0.5


def _window_targets(ep) -> tuple[np.ndarray, np.ndarray]:
    """``(targets (N, H, A), valid (N, H))`` of one episode: the expert's chunk at every labelled state, else the
    executed action of each step (a demonstration's own targets, ``H = 1``)."""
    if ep.labels is not None:
        keep = ep.labels.valid[:, 0]
        return np.asarray(ep.labels.actions[keep], np.float64), np.asarray(ep.labels.valid[keep], bool)
    a = np.asarray(ep.actions, np.float64)[:, None]
    return a, np.ones(a.shape[:2], bool)


def label_spread(files: Iterable[str | Path], action_stats: Mapping[str, Iterable[float]],
                 threshold_sd: float = THRESHOLD_SD, channel_names: Iterable[str] | None = None) -> dict:
    """Spread of the training targets in ``files`` in the standardized space of ``action_stats``.

    Args:
        files: dt_gym episode files (labelled rollouts, DART rounds or plain demonstrations).
        action_stats: ``{"mean": (A,), "std": (A,)}``, a policy's action normalization
            (:func:`dt_gym.checkpoint.read_stats` ``(dir)["actions"]``).
        threshold_sd: a window counts when any valid entry of its target is further than this from the mean,
            in standard deviations.
        channel_names: ``A`` names for ``mean_abs_z`` (default ``"0"``, ``"1"``, ...).

    Returns:
        ``{"threshold_sd", "windows", "beyond", "share", "mean_abs_z": {channel: value}}``; ``share`` is
        ``beyond / windows`` (``None`` without windows).
    """
    from dt_gym.data.hdf5 import EpisodeFile

    mean = np.asarray(action_stats["mean"], np.float64)
    std = np.asarray(action_stats["std"], np.float64)
    if mean.shape != std.shape or mean.ndim != 1:
        raise ValueError(f"label_spread: action mean {mean.shape} and std {std.shape} must be equal (A,) vectors")
    if not np.all(np.isfinite(std)) or np.any(std <= 0):
        raise ValueError(f"label_spread: action std must be finite and > 0, got {std.tolist()}")
    if not threshold_sd > 0:
        raise ValueError(f"label_spread: threshold_sd must be > 0, got {threshold_sd}")
    names = [str(i) for i in range(len(mean))] if channel_names is None else list(channel_names)
    if len(names) != len(mean):
        raise ValueError(f"label_spread: {len(names)} channel names for {len(mean)} action channels")
    windows = beyond = 0
    abs_sum, count = np.zeros(len(mean)), 0
    for path in files:
        with EpisodeFile(path) as f:
            for i in range(len(f)):
                targets, valid = _window_targets(f.episode(i, images=False))
                if targets.shape[-1] != len(mean):
                    raise ValueError(f"label_spread: {path} episode {i} has {targets.shape[-1]} action channels, "
                                     f"the normalization {len(mean)}")
                z = np.abs((targets - mean) / std) * valid[..., None]
                windows += len(z)
                beyond += int(np.count_nonzero((z > threshold_sd).any(axis=(1, 2))))
                abs_sum += z.sum(axis=(0, 1))
                count += int(valid.sum())
    return {"threshold_sd": threshold_sd, "windows": windows, "beyond": beyond,
            "share": round(beyond / windows, 4) if windows else None,
            "mean_abs_z": {n: round(float(s / count), 3) if count else None for n, s in zip(names, abs_sum)}}


def spread_warning(spread: Mapping, what: str, warn_share: float = WARN_SHARE) -> str | None:
    """One line for a run's log when ``spread`` (:func:`label_spread`) is past ``warn_share``, else ``None``."""
    share = spread.get("share")
    if share is None or share <= warn_share:
        return None
    worst = sorted(spread["mean_abs_z"].items(), key=lambda kv: -(kv[1] or 0.0))[:3]
    return (f"{what}: {share:.0%} of {spread['windows']} windows have a target entry beyond "
            f"{spread['threshold_sd']:g} standard deviations of the policy's action normalization (largest mean "
            f"|z|: {', '.join(f'{n} {v:.2f}' for n, v in worst)}); a first round this far from the demos collapsed "
            f"the ARX policy: keep a beta-mixed round before the pure ones (--beta0 0.5, --rounds >= 2)")
