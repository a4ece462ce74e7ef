"""``PixelModularPolicy``: camera pixels -> estimated object state -> a state chunk policy, for any env.

Not DreamTrajectory (no trajectory, no world model, no refiner). It is the recipe that made the ARX camera policy
grasp (:class:`~dt_gym.modular_policy.ModularCameraPolicy`), without its dependence on a trained DT encoder: a
user's env that defines ``privileged_state()`` (the object state a camera would have to see) and a scripted expert
with a state-only labeller gets a camera policy from

1. a :class:`~dt_gym.models.state_policy.StateChunkPolicy` on proprioception + the *true* object state, trained on
   clean demos and DART rollouts labelled by the expert;
2. a :class:`~dt_gym.models.pixel_estimator.PixelObjectEstimator` from the views to that object state, trained on
   labelled frames (expert frames, then the policy's own: DAgger for perception).

Every ``execute`` steps it estimates the object state from ``obs[view]`` and queues the state policy's chunk for
``[obs["state"], estimate]``. Nothing privileged at run time.

Checkpoint directory (``save_pretrained`` / ``from_pretrained``)::

    pixel_modular.json    {"kind": "pixel_modular_policy", "execute", "outputs"}
    state_policy/         StateChunkPolicy
    estimator/            PixelObjectEstimator
"""

from __future__ import annotations

import json
from collections.abc import Mapping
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
        estimator: the :class:`PixelObjectEstimator` (its ``outputs`` are the object entries the policy reads).
        state_policy: the :class:`StateChunkPolicy` (input: ``state_dim`` proprioception + ``len(outputs)``).
        execute: actions run from each chunk before replanning (``1 <= execute <= H``).
    """

    def __init__(self, estimator: PixelObjectEstimator, state_policy: StateChunkPolicy, execute: int = 8):
        emb = state_policy.embodiment
        if estimator.embodiment.name != emb.name:
            raise ValueError(f"PixelModularPolicy: the estimator reads the cameras of {estimator.embodiment.name!r}, "
                             f"the state policy acts for {emb.name!r}")
        want = emb.state_dim + len(estimator.config.outputs)
        if state_policy.config.input_dim != want:
            raise ValueError(f"PixelModularPolicy: the state policy reads {state_policy.config.input_dim} inputs, "
                             f"expected {emb.state_dim} proprioception + {len(estimator.config.outputs)} estimated "
                             f"entries {list(estimator.config.outputs)}")
        if not 1 <= int(execute) <= state_policy.config.horizon:
            raise ValueError(f"execute must be in [1, {state_policy.config.horizon}], got {execute}")
        self.estimator, self.state_policy = estimator.eval(), state_policy.eval()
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
        estimator = PixelObjectEstimator.from_pretrained(d / "estimator", embodiment=state_policy.embodiment)
        if list(estimator.config.outputs) != list(meta.get("outputs", estimator.config.outputs)):
            raise CheckpointError(f"pixel modular policy {meta_path}: outputs {meta['outputs']} differ from its "
                                  f"estimator's {list(estimator.config.outputs)}")
        return cls(estimator, state_policy, execute=meta["execute"] if execute is None else execute)

    def save_pretrained(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.state_policy.save_pretrained(d / "state_policy")
        self.estimator.save_pretrained(d / "estimator")
        atomic_write_text(d / "pixel_modular.json", json.dumps(
            {"kind": _KIND, "execute": self.execute, "outputs": list(self.outputs)}, indent=2))
        return d

    def predict_chunk(self, obs: Mapping) -> np.ndarray:
        """``(B, H, A)`` normalized action chunk(s) for one observation or a batch (no queue involved)."""
        if "state" not in obs:
            raise ValueError(f"PixelModularPolicy: the observation lacks 'state' (has {sorted(obs)})")
        try:
            seen = self.estimator.estimate(obs)
        except ValueError as e:
            raise ValueError(f"PixelModularPolicy: {e}") from None
        state = np.asarray(obs["state"], np.float32).reshape(len(seen), -1)
        if state.shape[1] != self.embodiment.state_dim:
            raise ValueError(f"PixelModularPolicy: obs['state'] has {state.shape[1]} entries, "
                             f"{self.embodiment.name!r} has {self.embodiment.state_dim}")
        chunk = self.state_policy.predict_chunk(np.concatenate([state, seen], 1)).numpy()
        self.last_estimate = {o: float(v) for o, v in zip(self.outputs, seen[0])}
        return chunk
