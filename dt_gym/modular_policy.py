"""``ModularCameraPolicy``: a camera policy that estimates the object state and hands it to a state policy.

Not DreamTrajectory (no trajectory, no world model, no refiner): the answer of the vision-or-data study
(docs/results.md, "A camera policy from these findings") as a policy a user can load and run. Every ``execute``
steps it

1. passes both camera views through a trajectory-guided policy's *frozen* image encoder
   (:func:`~dt_gym.models.object_estimator.camera_features`),
2. estimates the task's object entries of ``privileged_state()`` with that task's
   :class:`~dt_gym.models.object_estimator.ObjectEstimator` (no proprioception),
3. asks the :class:`~dt_gym.models.state_policy.StateChunkPolicy` for a chunk from proprioception + the task one-hot
   + the *estimated* objects (the other entries zero), and queues its first ``execute`` actions.

Nothing privileged at run time: it reads what the image policy reads (``obs["head_rgb"]``, ``obs["wrist_rgb"]``,
``obs["state"]``); camera images of another size than the encoder's are resized with area interpolation. The task
is given (``task=``): which objects to estimate is a per-task choice, not read from the instruction.

Checkpoint directory (``save_pretrained`` / ``from_pretrained``)::

    modular.json          {"kind": "modular_camera_policy", "execute", "tasks", "encoder_sha256"}
    state_policy/         StateChunkPolicy
    estimator_<task>/     ObjectEstimator, one per task

The encoder comes from a checkpoint bundle's trajectory-guided policy (default: the shipped one); its weights'
SHA-256 must equal the estimators' ``encoder_sha256``, so features of another encoder are refused by name.
The shipped checkpoint is ``dt_gym/assets/checkpoints/modular`` (:func:`ModularCameraPolicy.from_pretrained`
with no directory).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from dt_gym.checkpoint import CheckpointError, read_composite_meta
from dt_gym.chunk_queue import ChunkQueuePolicy
from dt_gym.models.encoders import resize_images
from dt_gym.models.object_estimator import ObjectEstimator, feature_rows, file_sha256
from dt_gym.models.state_policy import StateChunkPolicy
from dt_gym.safe_io import atomic_write_text

__all__ = ["ModularCameraPolicy", "TASK_ORDER", "PRIVILEGED_ORDER", "SHIPPED_MODULAR"]

# ArxLiftEnv.privileged_state()'s layout (envs/pybullet/env.py PRIVILEGED_NAMES; not imported: envs sit beside)
TASK_ORDER = ("pick_place", "open_drawer", "close_drawer")
PRIVILEGED_ORDER = ("is_pick_place", "is_open_drawer", "is_close_drawer", "fruit_x", "fruit_y", "fruit_z", "bowl_x",
                    "bowl_y", "bowl_z", "handle_x", "handle_y", "handle_z", "normal_x", "normal_y", "opening")
SHIPPED_MODULAR = "modular"  # dt_gym/assets/checkpoints/<this>
_KIND = "modular_camera_policy"


class ModularCameraPolicy(ChunkQueuePolicy):
    """Frozen camera encoder -> per-task object estimator -> state chunk policy, replanning every ``execute`` steps.

    Args:
        encoder_model: a :class:`~dt_gym.models.policy_model.TrajectoryGuidedPolicyModel` whose image encoder(s)
            give the features (only the encoder runs).
        estimators: ``{task: ObjectEstimator}``.
        state_policy: the :class:`StateChunkPolicy` (input: ``state_dim`` proprioception + 15 object entries).
        execute: actions run from each chunk before replanning (``1 <= execute <= H``).
        task: the default task (one of ``estimators``); ``predict`` / ``predict_chunk`` take ``task=`` too.
        encoder_sha256: digest of the encoder model's weights, checked against every estimator's (skipped if "").
    """

    def __init__(self, encoder_model, estimators: Mapping[str, ObjectEstimator], state_policy: StateChunkPolicy,
                 execute: int = 8, task: str | None = None, encoder_sha256: str = ""):
        if not estimators:
            raise ValueError("ModularCameraPolicy: at least one estimator is needed")
        for name, est in estimators.items():
            if name not in TASK_ORDER or est.config.task != name:
                raise ValueError(f"ModularCameraPolicy: estimator {name!r} (fitted for {est.config.task!r}) is not "
                                 f"one of the tasks {TASK_ORDER}")
            unknown = [o for o in est.config.outputs if o not in PRIVILEGED_ORDER]
            if unknown:
                raise ValueError(f"ModularCameraPolicy: estimator {name!r} outputs unknown entries {unknown}")
            if encoder_sha256 and est.config.encoder_sha256 and est.config.encoder_sha256 != encoder_sha256:
                raise CheckpointError(f"ModularCameraPolicy: estimator {name!r} was fitted on the features of encoder "
                                      f"{est.config.encoder_sha256[:12]}..., this encoder is "
                                      f"{encoder_sha256[:12]}... (another policy checkpoint)")
        state_dim = encoder_model.embodiment.state_dim
        if state_policy.config.input_dim != state_dim + len(PRIVILEGED_ORDER):
            raise ValueError(f"ModularCameraPolicy: the state policy reads {state_policy.config.input_dim} inputs, "
                             f"expected {state_dim} proprioception + {len(PRIVILEGED_ORDER)} object entries")
        if not 1 <= int(execute) <= state_policy.config.horizon:
            raise ValueError(f"execute must be in [1, {state_policy.config.horizon}], got {execute}")
        if task is not None and task not in estimators:
            raise ValueError(f"task {task!r}: no estimator for it (has {sorted(estimators)})")
        self.encoder_model = encoder_model.eval()
        self.estimators = dict(estimators)
        self.state_policy = state_policy.eval()
        self.execute = int(execute)
        self.task = task
        self.encoder_sha256 = encoder_sha256
        self._init_queue("modular")

    @property
    def embodiment(self):
        """The robot whose cameras and actions it uses (its encoder's)."""
        return self.encoder_model.embodiment

    # -- loading --------------------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, directory: str | Path | None = None, bundle=None, task: str | None = None,
                        execute: int | None = None) -> ModularCameraPolicy:
        """Load a directory written by :meth:`save_pretrained` (default: the shipped one); the encoder is the
        trajectory-guided policy of ``bundle`` (default: the shipped bundle)."""
        from dt_gym.bundle import CheckpointBundle, resolve_bundle
        from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

        if directory is None:
            from dt_gym.assets import shipped_bundle

            directory = shipped_bundle(SHIPPED_MODULAR)
        d = Path(directory)
        meta, _ = read_composite_meta(d, "modular.json", _KIND, ("tasks", "execute", "encoder_sha256"),
                                      "modular policy", "ModularCameraPolicy.save_pretrained")
        resolved = bundle if isinstance(bundle, CheckpointBundle) else resolve_bundle(bundle)
        policy_dir = resolved.require("policy_traj", "the modular policy's camera encoder")
        encoder = TrajectoryGuidedPolicyModel.from_pretrained(policy_dir)
        digest = file_sha256(policy_dir / "model.safetensors")
        if digest != meta["encoder_sha256"]:
            raise CheckpointError(f"modular policy {d} was fitted on the encoder {meta['encoder_sha256'][:12]}..., "
                                  f"the bundle's policy {policy_dir} is {digest[:12]}... (pass the bundle it was "
                                  f"fitted with)")
        estimators = {t: ObjectEstimator.from_pretrained(d / f"estimator_{t}") for t in meta["tasks"]}
        state_policy = StateChunkPolicy.from_pretrained(d / "state_policy")
        return cls(encoder, estimators, state_policy, execute=meta["execute"] if execute is None else execute,
                   task=task, encoder_sha256=digest)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``modular.json``, ``state_policy/`` and one ``estimator_<task>/`` per task."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.state_policy.save_pretrained(d / "state_policy")
        for t, est in self.estimators.items():
            est.save_pretrained(d / f"estimator_{t}")
        atomic_write_text(d / "modular.json", json.dumps({
            "kind": _KIND, "execute": self.execute, "tasks": sorted(self.estimators, key=TASK_ORDER.index),
            "encoder_sha256": self.encoder_sha256}, indent=2))
        return d

    # -- acting ---------------------------------------------------------------------------------------------------
    def _task(self, task: str | None) -> str:
        t = task if task is not None else self.task
        if t is None:
            raise ValueError(f"ModularCameraPolicy: no task given (task= one of {sorted(self.estimators)})")
        if t not in self.estimators:
            raise ValueError(f"task {t!r}: no estimator for it (has {sorted(self.estimators)})")
        return t

    def features(self, obs: Mapping) -> np.ndarray:
        """One observation (unbatched) or ``B`` of them -> ``(B, F)`` camera features."""
        size = tuple(self.encoder_model.config.image_size)
        views = {}
        for k in self.encoder_model.embodiment.image_keys:
            img = np.asarray(obs[k]) if k in obs else None
            if img is not None and img.ndim >= 3 and img.shape[-3:-1] != size:
                # another camera size: area interpolation, as DreamTrajectoryPolicy does
                flat = torch.from_numpy(np.ascontiguousarray(img.reshape(-1, *img.shape[-3:])))
                views[k] = resize_images(flat, size).numpy().reshape(*img.shape[:-3], *size, img.shape[-1])
        try:
            return feature_rows(self.encoder_model, {**obs, **views})
        except ValueError as e:
            raise ValueError(f"ModularCameraPolicy: {e}") from None

    def object_state(self, features: np.ndarray, task: str | None = None) -> np.ndarray:
        """``(B, F)`` features -> ``(B, 15)`` object state as the state policy reads it: the task one-hot, the
        estimator's entries, zeros elsewhere."""
        t = self._task(task)
        est = self.estimators[t]
        out = np.zeros((len(features), len(PRIVILEGED_ORDER)), np.float32)
        out[:, TASK_ORDER.index(t)] = 1.0
        out[:, [PRIVILEGED_ORDER.index(o) for o in est.config.outputs]] = est.estimate(features)
        return out

    def predict_chunk(self, obs: Mapping, task: str | None = None) -> np.ndarray:
        """``(B, H, A)`` normalized action chunk(s) for one observation or a batch (no queue involved)."""
        feats = self.features(obs)
        seen = self.object_state(feats, task)
        state = np.asarray(obs["state"], np.float32).reshape(len(feats), -1)
        chunk = self.state_policy.predict_chunk(np.concatenate([state, seen], 1)).numpy()
        est = self.estimators[self._task(task)]
        self.last_estimate = {o: float(seen[0, PRIVILEGED_ORDER.index(o)]) for o in est.config.outputs}
        return chunk
