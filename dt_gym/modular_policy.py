"""``ModularCameraPolicy``: a camera policy that estimates the object state and hands it to a state policy.

Not DreamTrajectory (no trajectory, no world model, no refiner): the answer of the vision-or-data study
(docs/results.md, "A camera policy from these findings") as a policy a user can load and run. Every ``execute``
steps it

1. passes both camera views through a trajectory-guided policy's *frozen* image encoder
   (:func:`~dt_gym.models.object_estimator.camera_features`),
2. estimates the task's object entries of ``privileged_state()`` with that task's
   :class:`~dt_gym.models.object_estimator.ObjectEstimator` (no proprioception),
3. asks the task's :class:`~dt_gym.models.state_policy.StateChunkPolicy` (one shared policy, or a task's own) for a
   chunk from proprioception + the task one-hot
   + the *estimated* objects (the other entries zero), and queues its first ``execute`` actions.

Nothing privileged at run time: it reads what the image policy reads (``obs["head_rgb"]``, ``obs["wrist_rgb"]``,
``obs["state"]``); camera images of another size than the encoder's are resized with area interpolation. The task
is given (``task=``): which objects to estimate is a per-task choice, not read from the instruction.

Checkpoint directory (``save_pretrained`` / ``from_pretrained``)::

    modular.json          {"kind": "modular_camera_policy", "execute", "tasks", "encoder_sha256",
                           "task_state_policies": [tasks with their own state policy] (absent: none)}
    state_policy/         StateChunkPolicy, every task's unless it has its own
    state_policy_<task>/  a task's own StateChunkPolicy (only the tasks listed in task_state_policies)
    estimator_<task>/     ObjectEstimator, one per task (an ensemble's first fit)
    estimator_<task>_fit<i>/  the other fits of a task's ensemble, i = 1 .. K-1 ("estimator_fits": {task: K} in
                          modular.json; absent: one fit per task)
    encoder/              the frozen image encoder the estimators were fitted on (dt_gym.models.frozen_encoder)

The encoder is the checkpoint's own ``encoder/`` (cut from the trajectory-guided policy it was fitted with, so a
retrained policy can ship beside it); a checkpoint without one takes a bundle's trajectory-guided policy (default:
the shipped one). Either way the source policy's SHA-256 must equal the estimators' ``encoder_sha256``, so
features of another encoder are refused by name.
The shipped checkpoint is ``dt_gym/assets/checkpoints/modular`` (:func:`ModularCameraPolicy.from_pretrained`
with no directory).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from dt_gym.checkpoint import CheckpointError, read_composite_meta
from dt_gym.chunk_queue import ChunkQueuePolicy
from dt_gym.models.encoders import resize_images
from dt_gym.models.frozen_encoder import load_frozen_encoder, save_frozen_encoder
from dt_gym.models.object_estimator import ObjectEstimator, feature_rows, file_sha256
from dt_gym.models.state_policy import StateChunkPolicy
from dt_gym.safe_io import atomic_write_text

__all__ = ["ModularCameraPolicy", "TASK_ORDER", "TASK_ENVS", "PRIVILEGED_ORDER", "SHIPPED_MODULAR", "estimator_dir",
           "load_estimators", "reference_for_env"]

# ArxLiftEnv.privileged_state()'s layout (envs/pybullet/env.py PRIVILEGED_NAMES; not imported: envs sit beside)
TASK_ORDER = ("pick_place", "open_drawer", "close_drawer")
TASK_ENVS = {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
             "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"}
PRIVILEGED_ORDER = ("is_pick_place", "is_open_drawer", "is_close_drawer", "fruit_x", "fruit_y", "fruit_z", "bowl_x",
                    "bowl_y", "bowl_z", "handle_x", "handle_y", "handle_z", "normal_x", "normal_y", "opening")
SHIPPED_MODULAR = "modular"  # dt_gym/assets/checkpoints/<this>
_KIND = "modular_camera_policy"
ENCODER_DIR = "encoder"  # the checkpoint's own frozen image encoder (optional: else the bundle's policy)


def estimator_dir(task: str, fit: int = 0) -> str:
    """The directory of ``task``'s estimator fit ``fit`` in a checkpoint (the first fit: ``estimator_<task>``)."""
    return f"estimator_{task}" if fit == 0 else f"estimator_{task}_fit{fit}"


def load_estimators(directory: str | Path, meta: dict) -> dict[str, list[ObjectEstimator]]:
    """Every task's estimator fits of the checkpoint at ``directory`` whose ``modular.json`` is ``meta``."""
    d = Path(directory)
    counts = meta.get("estimator_fits", {})
    if not isinstance(counts, dict) or any(t not in meta["tasks"] or not isinstance(k, int) or isinstance(k, bool)
                                           or k < 1 for t, k in counts.items()):
        raise CheckpointError(f"modular policy {d}/modular.json: estimator_fits must map tasks of {meta['tasks']} "
                              f"to a number of fits >= 1, got {counts!r}")
    out = {}
    for t in meta["tasks"]:
        dirs = [d / estimator_dir(t, i) for i in range(counts.get(t, 1))]
        missing = [p.name for p in dirs if not p.is_dir()]
        if missing:
            raise CheckpointError(f"modular policy {d}: modular.json lists {len(dirs)} estimator fit(s) of {t!r}, "
                                  f"{missing} missing")
        out[t] = [ObjectEstimator.from_pretrained(p) for p in dirs]
    return out


class ModularCameraPolicy(ChunkQueuePolicy):
    """Frozen camera encoder -> per-task object estimator -> state chunk policy, replanning every ``execute`` steps.

    Args:
        encoder_model: a :class:`~dt_gym.models.policy_model.TrajectoryGuidedPolicyModel` whose image encoder(s)
            give the features (only the encoder runs).
        estimators: ``{task: ObjectEstimator}``, or ``{task: [ObjectEstimator, ...]}`` for an ensemble: fits of
            the same outputs whose estimates are averaged (one fit: its estimate exactly). ``self.estimators`` holds
            each task's first fit, ``self.estimator_fits`` every fit.
        state_policy: the :class:`StateChunkPolicy` (input: ``state_dim`` proprioception + 15 object entries) of
            every task not in ``task_state_policies``.
        execute: actions run from each chunk before replanning (``1 <= execute <= H``).
        task: the default task (one of ``estimators``); ``predict`` / ``predict_chunk`` take ``task=`` too.
        encoder_sha256: digest of the encoder model's weights, checked against every estimator's (skipped if "").
        task_state_policies: ``{task: StateChunkPolicy}``, a task's own state policy (``dt-gym exp modular-eval
            --task-state-policy`` tries one; the shipped checkpoint gives CloseDrawer its own, the demos-only recipe
            on 480 clean demos per task, docs/preregistration/modular_shipped_5.md).
    """

    def __init__(self, encoder_model, estimators: Mapping[str, ObjectEstimator | Sequence[ObjectEstimator]],
                 state_policy: StateChunkPolicy, execute: int = 8, task: str | None = None, encoder_sha256: str = "",
                 task_state_policies: Mapping[str, StateChunkPolicy] | None = None):
        if not estimators:
            raise ValueError("ModularCameraPolicy: at least one estimator is needed")
        fits = {t: [e] if isinstance(e, ObjectEstimator) else list(e) for t, e in estimators.items()}
        for name, members in fits.items():
            if not members:
                raise ValueError(f"ModularCameraPolicy: estimator {name!r} is an empty ensemble")
            if any(m.config.outputs != members[0].config.outputs for m in members):
                raise ValueError(f"ModularCameraPolicy: the fits of estimator {name!r} estimate different entries "
                                 f"({sorted({tuple(m.config.outputs) for m in members})})")
        for name, est in ((t, m) for t, members in fits.items() for m in members):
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
        own = dict(task_state_policies or {})
        stray = sorted(t for t in own if t not in fits)
        if stray:
            raise ValueError(f"ModularCameraPolicy: task_state_policies for {stray}, which have no estimator (has "
                             f"{sorted(estimators)})")
        state_dim = encoder_model.embodiment.state_dim
        for name, sp in [("the state policy", state_policy)] + [(f"the {t} state policy", sp) for t, sp in own.items()]:
            if sp.config.input_dim != state_dim + len(PRIVILEGED_ORDER):
                raise ValueError(f"ModularCameraPolicy: {name} reads {sp.config.input_dim} inputs, expected "
                                 f"{state_dim} proprioception + {len(PRIVILEGED_ORDER)} object entries")
            if not 1 <= int(execute) <= sp.config.horizon:
                raise ValueError(f"execute must be in [1, {sp.config.horizon}] ({name}'s horizon), got {execute}")
        if task is not None and task not in fits:
            raise ValueError(f"task {task!r}: no estimator for it (has {sorted(fits)})")
        self.encoder_model = encoder_model.eval()
        self.estimator_fits = {t: [m.eval() for m in members] for t, members in fits.items()}
        self.state_policy = state_policy.eval()
        self.task_state_policies = {t: sp.eval() for t, sp in own.items()}
        self.execute = int(execute)
        self.task = task
        self.encoder_sha256 = encoder_sha256
        self._init_queue("modular")

    @property
    def estimators(self) -> dict[str, ObjectEstimator]:
        """Each task's first estimator fit (its outputs and provenance stand for the ensemble's)."""
        return {t: members[0] for t, members in self.estimator_fits.items()}

    @property
    def embodiment(self):
        """The robot whose cameras and actions it uses (its encoder's)."""
        return self.encoder_model.embodiment

    # -- loading --------------------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, directory: str | Path | None = None, bundle=None, task: str | None = None,
                        execute: int | None = None) -> ModularCameraPolicy:
        """Load a directory written by :meth:`save_pretrained` (default: the shipped one); the encoder is its own
        ``encoder/`` when it has one, else the trajectory-guided policy of ``bundle`` (default: the shipped
        bundle)."""
        from dt_gym.bundle import CheckpointBundle, resolve_bundle
        from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

        if directory is None:
            from dt_gym.assets import shipped_bundle

            directory = shipped_bundle(SHIPPED_MODULAR)
        d = Path(directory)
        meta, _ = read_composite_meta(d, "modular.json", _KIND, ("tasks", "execute", "encoder_sha256"),
                                      "modular policy", "ModularCameraPolicy.save_pretrained")
        if (d / ENCODER_DIR).is_dir():  # its own frozen encoder: whatever trajectory-guided policy ships now
            encoder, digest = load_frozen_encoder(d / ENCODER_DIR)
            if digest != meta["encoder_sha256"]:
                raise CheckpointError(f"modular policy {d}: its {ENCODER_DIR}/ was cut from the policy {digest[:12]}"
                                      f"..., its estimators were fitted on {meta['encoder_sha256'][:12]}...")
        else:
            resolved = bundle if isinstance(bundle, CheckpointBundle) else resolve_bundle(bundle)
            policy_dir = resolved.require("policy_traj", "the modular policy's camera encoder")
            encoder = TrajectoryGuidedPolicyModel.from_pretrained(policy_dir)
            digest = file_sha256(policy_dir / "model.safetensors")
            if digest != meta["encoder_sha256"]:
                raise CheckpointError(f"modular policy {d} was fitted on the encoder {meta['encoder_sha256'][:12]}"
                                      f"..., the bundle's policy {policy_dir} is {digest[:12]}... (pass the bundle "
                                      f"it was fitted with)")
        estimators = load_estimators(d, meta)
        state_policy = StateChunkPolicy.from_pretrained(d / "state_policy")
        own = meta.get("task_state_policies", [])
        if not isinstance(own, list) or any(t not in meta["tasks"] for t in own):
            raise CheckpointError(f"modular policy {d}/modular.json: task_state_policies must list tasks of "
                                  f"{meta['tasks']}, got {own!r}")
        task_state_policies = {t: StateChunkPolicy.from_pretrained(d / f"state_policy_{t}") for t in own}
        return cls(encoder, estimators, state_policy, execute=meta["execute"] if execute is None else execute,
                   task=task, encoder_sha256=digest, task_state_policies=task_state_policies)

    def save_pretrained(self, directory: str | Path, weights_dtype: Mapping[str, str] | None = None,
                        parts: tuple[str, ...] | None = None) -> Path:
        """Write ``modular.json``, ``state_policy/``, ``state_policy_<task>/`` for each task with its own, and one
        ``estimator_<task>/`` per task.

        Args:
            weights_dtype: a part's directory name -> the precision its weights are stored at (e.g.
                ``{"state_policy_close_drawer": "float16"}``; default: the precision a part was loaded at, float32
                for a new one; see :func:`~dt_gym.checkpoint.save_checkpoint`).
            parts: write only these part directories (default: all, ``encoder/`` included: the frozen image
                encoder, :mod:`dt_gym.models.frozen_encoder`); the others must be in ``directory`` already.
                Adding a task's state policy to a copy of a checkpoint so leaves the copied files byte-identical
                (safetensors orders its header freely, so a re-save of the same tensors may change a file digest
                a pre-registration names).
        """
        d = Path(directory)
        every = {"state_policy": self.state_policy, **{f"state_policy_{t}": sp for t, sp in
                                                       self.task_state_policies.items()},
                 **{estimator_dir(t, i): est for t, members in self.estimator_fits.items()
                    for i, est in enumerate(members)}}
        dtypes = dict(weights_dtype or {})
        chosen = (*every, ENCODER_DIR) if parts is None else tuple(parts)
        unknown = sorted((set(dtypes) - set(every)) | (set(chosen) - set(every) - {ENCODER_DIR}))
        if unknown:
            raise ValueError(f"save_pretrained: {unknown} are not parts of this policy (has {sorted(every)})")
        absent = sorted(n for n in every if n not in chosen and not (d / n / "model.safetensors").is_file())
        if absent:
            raise ValueError(f"save_pretrained: {d} lacks {absent}, which parts= leaves out")
        d.mkdir(parents=True, exist_ok=True)
        for name in chosen:
            if name == ENCODER_DIR:
                save_frozen_encoder(self.encoder_model, self.encoder_sha256, d / name)
            else:
                every[name].save_pretrained(d / name, weights_dtype=dtypes.get(name))
        meta = {"kind": _KIND, "execute": self.execute, "tasks": sorted(self.estimators, key=TASK_ORDER.index),
                "encoder_sha256": self.encoder_sha256}
        ensembles = {t: len(m) for t, m in self.estimator_fits.items() if len(m) > 1}
        if ensembles:
            meta["estimator_fits"] = {t: ensembles[t] for t in sorted(ensembles, key=TASK_ORDER.index)}
        if self.task_state_policies:
            meta["task_state_policies"] = sorted(self.task_state_policies, key=TASK_ORDER.index)
        atomic_write_text(d / "modular.json", json.dumps(meta, indent=2))
        return d

    def state_policy_for(self, task: str | None = None) -> StateChunkPolicy:
        """The :class:`StateChunkPolicy` that acts in ``task`` (its own, else the shared one)."""
        return self.task_state_policies.get(self._task(task), self.state_policy)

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
        # an ensemble's mean (averaging fits cut the PickCube estimator's error in half, docs/results.md); the mean
        # of one float32 array is that array exactly, so a single fit replays its committed episodes bit for bit
        seen = np.mean([m.estimate(features) for m in self.estimator_fits[t]], 0, dtype=np.float32)
        out[:, [PRIVILEGED_ORDER.index(o) for o in est.config.outputs]] = seen
        return out

    def predict_chunk(self, obs: Mapping, task: str | None = None) -> np.ndarray:
        """``(B, H, A)`` normalized action chunk(s) for one observation or a batch (no queue involved)."""
        feats = self.features(obs)
        seen = self.object_state(feats, task)
        state = np.asarray(obs["state"], np.float32).reshape(len(feats), -1)
        chunk = self.state_policy_for(task).predict_chunk(np.concatenate([state, seen], 1)).numpy()
        est = self.estimators[self._task(task)]
        self.last_estimate = {o: float(seen[0, PRIVILEGED_ORDER.index(o)]) for o in est.config.outputs}
        return chunk

    def as_reference(self, task: str | None = None):
        """This policy as a refiner's reference (:func:`dt_gym.refine.refiner.attach_reference`): a callable from
        a batched observation (``(B, ...)`` arrays or tensors: both camera views and ``state``) to its ``(B, H, A)``
        chunks for ``task`` (default: this policy's task), which ``RefinerConfig(w_reference > 0)`` scores the
        candidates against."""
        t = self._task(task)

        def reference(obs: Mapping) -> np.ndarray:
            arrays = {k: v.detach().cpu().numpy() if torch.is_tensor(v) else np.asarray(v) for k, v in obs.items()}
            return self.predict_chunk(arrays, task=t)

        reference.task = t
        return reference


def reference_for_env(env_id: str, directory: str | Path | None = None):
    """The modular camera policy (``directory``, default: the shipped checkpoint) of the ARX task ``env_id`` as a
    refiner's reference (:meth:`ModularCameraPolicy.as_reference`); one clear error for an env it has no task
    for."""
    task = {e: t for t, e in TASK_ENVS.items()}.get(env_id)
    if task is None:
        raise ValueError(f"reference_for_env: no modular camera policy for {env_id!r} (it covers "
                         f"{sorted(TASK_ENVS.values())}); attach your own reference with "
                         f"dt_gym.refine.refiner.attach_reference")
    return ModularCameraPolicy.from_pretrained(directory, task=task).as_reference()
