"""The action-queue protocol of a deterministic chunk policy: one chunk per replan, its first ``execute`` actions
queued per env, consumed by ``select_action`` (LeRobot) or ``predict`` (stable-baselines3).

A policy mixes in :class:`ChunkQueuePolicy` and defines ``predict_chunk(obs, *args, **kwargs) -> (B, H, A)`` and
``execute``; extra arguments (a task name) pass through to ``predict_chunk``.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping

import numpy as np

__all__ = ["ChunkQueuePolicy"]


class ChunkQueuePolicy(abc.ABC):
    """``reset`` / ``select_action`` / ``needs_replan`` / ``predict`` / ``predict_action_chunk`` over
    ``predict_chunk`` (module docstring); a subclass calls :meth:`_init_queue` in its ``__init__``."""

    execute: int

    def _init_queue(self, variant: str) -> None:
        """The per-env action queues, and what dt_gym's episode tools (``EpisodeVideoRecorder``) read from a
        policy: its ``variant`` name, no planned trajectory, no refiner diagnostics; ``last_estimate`` (the latest
        replan's object estimate, by entry name) is the subclass's to fill."""
        self._queues: dict[int, list[np.ndarray]] = {}
        self.last_estimate: dict[str, float] | None = None
        self.variant = variant
        self.last_plan: dict = {}
        self.last_diagnostics = None
        self.last_replanned: list[int] = []

    @abc.abstractmethod
    def predict_chunk(self, obs: Mapping, *args, **kwargs) -> np.ndarray:
        """``(B, H, A)`` normalized action chunk(s) for one observation or a batch."""

    def reset(self, env_index: int | None = None, seed: int | None = None) -> None:
        """Forget the queued actions of env ``env_index`` (all envs if ``None``); ``seed`` is accepted for the
        policy protocol (the policy is deterministic)."""
        if env_index is None:
            self._queues.clear()
        else:
            self._queues.pop(int(env_index), None)

    def predict_action_chunk(self, obs: Mapping, *args, **kwargs) -> np.ndarray:
        """LeRobot's name for ``predict_chunk``: ``(B, H, A)``."""
        return self.predict_chunk(obs, *args, **kwargs)

    def select_action(self, obs: Mapping, *args, env_index: int = 0, **kwargs) -> np.ndarray:
        """The next ``(A,)`` action for env ``env_index`` from its queue, replanning when it is empty."""
        queue = self._queues.setdefault(int(env_index), [])
        if not queue:
            queue.extend(self.predict_chunk(obs, *args, **kwargs)[0, :self.execute])
        return queue.pop(0)

    def needs_replan(self, env_index: int = 0) -> bool:
        return not self._queues.get(int(env_index))

    def predict(self, observation: Mapping, state=None, episode_start=None, deterministic: bool = False, **kwargs):
        """stable-baselines3's ``predict``: batched ``(n_envs, ...)`` or unbatched observation -> ``(actions,
        None)``; env ``i``'s queue is cleared where ``episode_start[i]``."""
        batched = np.asarray(observation["state"]).ndim == 2
        n = len(observation["state"]) if batched else 1
        if episode_start is not None:
            for i, start in enumerate(np.atleast_1d(episode_start)):
                if start:
                    self.reset(i)
        actions = []
        for i in range(n):
            obs_i = {k: np.asarray(v)[i] for k, v in observation.items()} if batched else observation
            actions.append(self.select_action(obs_i, env_index=i, **kwargs))
        out = np.stack(actions).astype(np.float32)
        return (out if batched else out[0]), None
