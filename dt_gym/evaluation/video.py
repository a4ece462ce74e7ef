"""Videos and plots of closed-loop episodes with the planned, predicted and executed trajectories drawn in.

Each video frame shows the head and wrist cameras next to a top-down (x-y) and side (x-z) view of the current
chunk in its chunk-local frame ``B_t``: the policy's planned trajectory, the world model's prediction for the
chunk the refiner chose, and the EE poses actually executed so far.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dt_gym.geometry import base_to_world, to_chunk_local

__all__ = ["trajectory_panel", "plot_trajectories", "EpisodeVideoRecorder"]

COLORS = {"planned": "tab:blue", "predicted": "tab:orange", "executed": "tab:green", "candidates": "0.8"}


def _figure(width_px: int, height_px: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    FigureCanvasAgg(fig)  # off-screen canvas: no global pyplot state, safe in worker processes
    return fig, fig.subplots(1, 2)


def _draw(axes, planned=None, predicted=None, executed=None, candidates=None, title=None):
    for ax, (i, j, lab) in zip(axes, [(0, 1, ("x (m)", "y (m)")), (0, 2, ("x (m)", "z (m)"))]):
        if candidates is not None:
            for c in candidates:
                ax.plot(c[:, i], c[:, j], color=COLORS["candidates"], lw=0.6)
        for name, tr in (("planned", planned), ("predicted", predicted), ("executed", executed)):
            if tr is not None and len(tr):
                ax.plot(tr[:, i], tr[:, j], "-o", ms=2, lw=1.5, color=COLORS[name], label=name)
        ax.set_xlabel(lab[0], fontsize=7)
        ax.set_ylabel(lab[1], fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, loc="best")
    if title:
        axes[0].set_title(title, fontsize=7)


def trajectory_panel(planned=None, predicted=None, executed=None, size=(384, 192), title=None) -> np.ndarray:
    """``(h, w, 3)`` uint8 image of the trajectories (``(H, 7)`` arrays in ``B_t``)."""
    fig, axes = _figure(*size)
    _draw(axes, planned, predicted, executed, title=title)
    fig.tight_layout(pad=0.4)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    return img


def plot_trajectories(path: str | Path, planned=None, predicted=None, executed=None, candidates=None,
                      title: str | None = None) -> Path:
    """Save a PNG comparing planned / predicted / executed trajectories (and optional candidate predictions)."""
    fig, axes = _figure(900, 420)
    _draw(axes, planned, predicted, executed, candidates, title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def _upscale(img: np.ndarray, h: int) -> np.ndarray:
    k = max(1, h // img.shape[0])
    return np.repeat(np.repeat(img, k, 0), k, 1)


class EpisodeVideoRecorder:
    """Record the first ``max_episodes`` episodes of sub-env 0 as MP4 files ``<prefix>_<k>.mp4``.

    Call :meth:`step` after every env step with that env's observation and info, whether the policy replanned
    for it at this step (its chunk was planned from the previous observation) and whether the episode ended.
    """

    def __init__(self, prefix: str | Path, max_episodes: int = 1, fps: int = 10):
        self.prefix, self.max_episodes, self.fps = Path(prefix), max_episodes, fps
        self.prefix.parent.mkdir(parents=True, exist_ok=True)
        self.frames: list[np.ndarray] = []
        self.written: list[Path] = []
        self._anchor = None
        self._plan = self._pred = None
        self._executed: list[np.ndarray] = []
        self._prev_info = None

    @property
    def active(self) -> bool:
        return len(self.written) < self.max_episodes

    def step(self, obs: dict, info: dict, policy, replanned: bool, done: bool) -> None:
        if not self.active:
            return
        if replanned or self._anchor is None:
            prev = self._prev_info if self._prev_info is not None else info
            self._anchor = np.asarray(prev["base_pose"], np.float64)
            plan = policy.last_plan.get(0, {})
            self._plan = plan.get("trajectory")
            diag, rows = policy.last_diagnostics, policy.last_replanned
            self._pred = None
            if diag is not None and diag["predicted"] is not None and 0 in rows:
                k = rows.index(0)
                self._pred = diag["predicted"][k, int(diag["index"][k])]
            self._executed = []
        ee = base_to_world(np.asarray(info["ee_pose_base"], np.float64), np.asarray(info["base_pose"], np.float64))
        self._executed.append(to_chunk_local(ee[None], self._anchor)[0])
        cams = [_upscale(np.asarray(obs[k]), 192) for k in policy.embodiment.image_keys if k in obs]
        panel = trajectory_panel(self._plan, self._pred, np.stack(self._executed), size=(384, 192),
                                 title=f"{policy.variant}  success={bool(info.get('is_success', False))}")
        h = panel.shape[0]
        cams = [np.pad(c[:h], ((0, h - min(h, c.shape[0])), (0, 0), (0, 0))) for c in cams]
        self.frames.append(np.concatenate([*cams, panel], axis=1))
        self._prev_info = info
        if done:
            self._flush()

    def _flush(self) -> None:
        import imageio.v2 as imageio

        if self.frames:
            path = self.prefix.parent / f"{self.prefix.name}_{len(self.written)}.mp4"
            imageio.mimwrite(path, self.frames, fps=self.fps, macro_block_size=1)
            self.written.append(path)
        self.frames, self._anchor, self._prev_info = [], None, None

    def close(self) -> None:
        if self.frames and self.active:
            self._flush()
