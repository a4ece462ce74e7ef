"""``PixelModularPolicy``: camera pixels -> estimated object state -> a state chunk policy, for any env.

Not DreamTrajectory (no trajectory, no world model, no refiner). It is the recipe that made the ARX camera policy
grasp (:class:`~dt_gym.modular_policy.ModularCameraPolicy`), without its dependence on a trained DT encoder: a
user's env that defines ``privileged_state()`` (the object state a camera would have to see) and a scripted expert
with a state-only labeller gets a camera policy from

1. a :class:`~dt_gym.models.state_policy.StateChunkPolicy` on proprioception + the *true* object state, trained on
   clean demos and DART rollouts labelled by the expert;
2. a :class:`~dt_gym.models.pixel_estimator.PixelObjectEstimator` from the views to that object state, trained on
   labelled frames (expert frames, then the policy's own: DAgger for perception), or an ensemble of them.

Every ``execute`` steps it estimates the object state from ``obs[view]`` (the mean over the ensemble: fits from
different seeds err differently, and the state policy is hurt most by an estimate that jumps between replans) and
queues the state policy's chunk for ``[obs["state"], estimate]``. Nothing privileged at run time.

Checkpoint directory (``save_pretrained`` / ``from_pretrained``)::

    pixel_modular.json    {"kind": "pixel_modular_policy", "execute", "outputs", "estimators": K}
    state_policy/         StateChunkPolicy
    estimator/            PixelObjectEstimator (the first of the ensemble)
    estimator_1/ ...      the other K - 1 (K = 1 when "estimators" is absent)
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dt_gym.checkpoint import CheckpointError, read_composite_meta
from dt_gym.chunk_queue import ChunkQueuePolicy
from dt_gym.models.pixel_estimator import PixelObjectEstimator
from dt_gym.models.state_policy import StateChunkPolicy
from dt_gym.safe_io import atomic_write_text

__all__ = ["PixelModularPolicy"]

_KIND = "pixel_modular_policy"


class PixelModularPolicy(ChunkQueuePolicy):
    """Pixel object estimator -> state chunk policy, replanning every ``execute`` steps (module docstring).

    Args:
        estimator: the :class:`PixelObjectEstimator` (its ``outputs`` are the object entries the policy reads), or
            a sequence of them with the same outputs (an ensemble: their estimates are averaged).
        state_policy: the :class:`StateChunkPolicy` (input: ``state_dim`` proprioception + ``len(outputs)``).
        execute: actions run from each chunk before replanning (``1 <= execute <= H``).
    """

    def __init__(self, estimator: PixelObjectEstimator | Sequence[PixelObjectEstimator],
                 state_policy: StateChunkPolicy, execute: int = 8):
        emb = state_policy.embodiment
        members = [estimator] if isinstance(estimator, PixelObjectEstimator) else list(estimator)
        if not members or not all(isinstance(m, PixelObjectEstimator) for m in members):
            raise ValueError("PixelModularPolicy: estimator must be a PixelObjectEstimator or a non-empty sequence "
                             "of them")
        estimator = members[0]
        for i, m in enumerate(members):
            if m.embodiment.name != emb.name:
                raise ValueError(f"PixelModularPolicy: estimator {i} reads the cameras of {m.embodiment.name!r}, "
                                 f"the state policy acts for {emb.name!r}")
            if m.config.outputs != estimator.config.outputs:
                raise ValueError(f"PixelModularPolicy: estimator {i} estimates {list(m.config.outputs)}, "
                                 f"estimator 0 {list(estimator.config.outputs)}")
        want = emb.state_dim + len(estimator.config.outputs)
        if state_policy.config.input_dim != want:
            raise ValueError(f"PixelModularPolicy: the state policy reads {state_policy.config.input_dim} inputs, "
                             f"expected {emb.state_dim} proprioception + {len(estimator.config.outputs)} estimated "
                             f"entries {list(estimator.config.outputs)}")
        if not 1 <= int(execute) <= state_policy.config.horizon:
            raise ValueError(f"execute must be in [1, {state_policy.config.horizon}], got {execute}")
        self.estimators = [m.eval() for m in members]
        self.estimator, self.state_policy = self.estimators[0], state_policy.eval()
        self.execute = int(execute)
        self._init_queue("pixel_modular")

    @property
    def embodiment(self):
        return self.state_policy.embodiment

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.estimator.config.outputs

    @classmethod
    def from_pretrained(cls, directory: str | Path, execute: int | None = None) -> PixelModularPolicy:
        """Load a directory written by :meth:`save_pretrained`."""
        d = Path(directory)
        meta, meta_path = read_composite_meta(d, "pixel_modular.json", _KIND, ("execute",), "pixel modular policy",
                                              "PixelModularPolicy.save_pretrained")
        state_policy = StateChunkPolicy.from_pretrained(d / "state_policy")
        count = meta.get("estimators", 1)
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise CheckpointError(f"pixel modular policy {meta_path}: 'estimators' must be an int >= 1, got {count!r}")
        members = [PixelObjectEstimator.from_pretrained(d / _member_dir(i), embodiment=state_policy.embodiment)
                   for i in range(count)]
        for i, m in enumerate(members):
            if list(m.config.outputs) != list(meta.get("outputs", m.config.outputs)):
                raise CheckpointError(f"pixel modular policy {meta_path}: outputs {meta['outputs']} differ from its "
                                      f"{_member_dir(i)}/'s {list(m.config.outputs)}")
        return cls(members, state_policy, execute=meta["execute"] if execute is None else execute)

    def save_pretrained(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.state_policy.save_pretrained(d / "state_policy")
        for i, m in enumerate(self.estimators):
            m.save_pretrained(d / _member_dir(i))
        atomic_write_text(d / "pixel_modular.json", json.dumps(
            {"kind": _KIND, "execute": self.execute, "outputs": list(self.outputs),
             "estimators": len(self.estimators)}, indent=2))
        return d

    def predict_chunk(self, obs: Mapping) -> np.ndarray:
        """``(B, H, A)`` normalized action chunk(s) for one observation or a batch (no queue involved)."""
        if "state" not in obs:
            raise ValueError(f"PixelModularPolicy: the observation lacks 'state' (has {sorted(obs)})")
        try:
            seen = np.mean([m.estimate(obs) for m in self.estimators], 0, dtype=np.float32)  # one: itself, exactly
        except ValueError as e:
            raise ValueError(f"PixelModularPolicy: {e}") from None
        state = np.asarray(obs["state"], np.float32).reshape(len(seen), -1)
        if state.shape[1] != self.embodiment.state_dim:
            raise ValueError(f"PixelModularPolicy: obs['state'] has {state.shape[1]} entries, "
                             f"{self.embodiment.name!r} has {self.embodiment.state_dim}")
        chunk = self.state_policy.predict_chunk(np.concatenate([state, seen], 1)).numpy()
        self.last_estimate = {o: float(v) for o, v in zip(self.outputs, seen[0])}
        return chunk


def _member_dir(i: int) -> str:
    """Directory of ensemble member ``i`` in a checkpoint (the first keeps the single-estimator name)."""
    return "estimator" if i == 0 else f"estimator_{i}"
