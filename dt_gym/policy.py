"""``DreamTrajectoryPolicy``: the user-facing policy object (LeRobot contract + stable-baselines3 ``predict``).

* ``reset()``, ``predict_chunk(obs) -> (actions (B, H, A), trajectory (B, H, 7) | None)``,
  ``predict_action_chunk(obs) -> (B, H, A)`` and ``select_action(obs)`` with a per-env chunk queue that replans
  every ``execute`` steps (LeRobot's ``select_action`` idiom).
* ``predict(observation, state=None, episode_start=None, deterministic=False) -> (actions, state)``: the
  stable-baselines3 ``PolicyPredictor`` protocol, batched (``(n_envs, ...)``) or unbatched, clearing env ``i``'s
  queue where ``episode_start[i]``, so ``evaluate_policy`` runs it on a ``VecEnv`` unchanged.

Variants (the paper's ablation, :attr:`DreamTrajectoryPolicy.variant`):

* ``"action_only"`` - a checkpoint trained with ``trajectory_guidance=False`` (pi0.5-style baseline);
* ``"traj"`` - the trajectory-guided policy, executing its proposed chunk ("DT w/o refiner");
* ``"dt"`` - trajectory-guided + world-model refinement of every chunk (full DreamTrajectory).

Camera images of another resolution than the checkpoint's are resized with area interpolation
(:func:`dt_gym.models.encoders.resize_images`), so a model trained on 64x64 frames runs on a 96x96 env.
Sampled actions are clipped to ``[-1, 1]`` (the policy's own output, like SB3's ``predict``). ``deterministic``
draws the flow-matching noise from a generator reseeded with ``seed`` at every call (flow matching has no mean
action); otherwise from the policy's running generator.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from dt_gym.models.encoders import resize_images
from dt_gym.refine import RefinerConfig, TrajectoryRefiner

__all__ = ["DreamTrajectoryPolicy"]

_OBS_KEYS = ("head_rgb", "wrist_rgb", "state")


class DreamTrajectoryPolicy:
    """A trajectory-guided (or action-only) flow-matching policy, optionally refined by a world model.

    Args:
        model: a :class:`dt_gym.models.policy_model.TrajectoryGuidedPolicyModel`.
        world_model: a trajectory world model (``encode``/``rollout``) for the ``dt`` variant, or ``None``.
        refiner: refinement settings (used when ``world_model`` is given or for the oracle/random baselines).
        execute: actions executed from each chunk before replanning (``1 <= execute <= H``).
        instruction: default language instruction (str, or one per env); ``predict_chunk`` can override it.
        num_inference_steps: Euler steps ``K`` (default: the model's config).
        seed: seed of the sampling generator.
        oracle: for ``RefinerConfig(selection="oracle")``: callable ``(env_index, candidates (N, H, A)) ->
            (N, H, 7)`` true trajectories (see :class:`dt_gym.refine.oracle.SimulatorOracle`).

    Example:
        >>> # policy = DreamTrajectoryPolicy.from_pretrained("ckpt/policy", world_model_dir="ckpt/world_model")
        >>> # action, _ = policy.predict(obs)   # SB3-style; or policy.select_action(obs)
    """

    def __init__(self, model, world_model=None, refiner: RefinerConfig | None = None, execute: int = 8,
                 instruction: str | Sequence[str] | None = None, num_inference_steps: int | None = None,
                 seed: int = 0, oracle=None):
        self.model = model.eval()
        self.config = model.config
        self.embodiment = model.embodiment
        H = self.config.horizon
        if not 1 <= execute <= H:
            raise ValueError(f"DreamTrajectoryPolicy: execute must be in [1, {H}], got {execute}")
        self.execute = execute
        self.world_model = world_model
        if world_model is not None:
            wm_emb = getattr(world_model, "embodiment", None)
            if wm_emb is not None:
                self.embodiment.check_layout(wm_emb.layout(), what="world model")
            wm_h = getattr(getattr(world_model, "config", None), "horizon", H)
            if wm_h != H:
                raise ValueError(f"world model horizon {wm_h} != policy horizon {H}")
        self.refiner_config = refiner or RefinerConfig(selection="world_model" if world_model else "original")
        if self.refiner_config.selection in ("world_model", "oracle") and not self.config.trajectory_guidance:
            raise ValueError("refinement against a planned trajectory needs a trajectory-guided checkpoint; this one "
                             "was trained with trajectory_guidance=False")
        if self.refiner_config.selection == "world_model" and world_model is None:
            raise ValueError("RefinerConfig(selection='world_model') needs world_model=...")
        self.refiner = TrajectoryRefiner(world_model, self.refiner_config)
        self.oracle = oracle
        self.instruction = instruction
        self.num_inference_steps = num_inference_steps
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self._queues: dict[int, deque] = {}
        self._prev: dict[int, np.ndarray] = {}
        self.last_timing: dict[str, float] = {}
        self.last_plan: dict[int, dict] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pretrained(cls, policy_dir: str | Path, world_model_dir: str | Path | None = None,
                        refiner: RefinerConfig | None = None, **kwargs) -> DreamTrajectoryPolicy:
        """Load a policy checkpoint (and a world-model checkpoint for the ``dt`` variant)."""
        from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

        model = TrajectoryGuidedPolicyModel.from_pretrained(policy_dir)
        wm = None
        if world_model_dir is not None:
            from dt_gym.models.world_models import load_world_model

            wm = load_world_model(world_model_dir, embodiment=model.embodiment).eval()
        return cls(model, wm, refiner, **kwargs)

    @property
    def variant(self) -> str:
        if not self.config.trajectory_guidance:
            return "action_only"
        return "traj" if self.refiner_config.selection == "original" else (
            "dt" if self.refiner_config.selection == "world_model" else self.refiner_config.selection)

    # ------------------------------------------------------------------ LeRobot contract
    def reset(self, env_index: int | None = None) -> None:
        """Forget queued actions (all envs, or one). Call on ``env.reset()``."""
        if env_index is None:
            self._queues.clear()
            self._prev.clear()
        else:
            self._queues.pop(env_index, None)
            self._prev.pop(env_index, None)

    def _instructions(self, B: int, instruction) -> list[str]:
        text = self.instruction if instruction is None else instruction
        if text is None:
            raise ValueError("DreamTrajectoryPolicy: no instruction; pass instruction=... (e.g. info['instruction'])")
        texts = [text] * B if isinstance(text, str) else list(text)
        if len(texts) != B:
            raise ValueError(f"DreamTrajectoryPolicy: {len(texts)} instructions for a batch of {B}")
        return texts

    @staticmethod
    def _batch(obs: dict) -> tuple[dict, bool]:
        missing = [k for k in _OBS_KEYS if k not in obs]
        if missing:
            raise ValueError(f"DreamTrajectoryPolicy: observation is missing {missing} (has {sorted(obs)})")
        state = np.asarray(obs["state"])
        batched = state.ndim == 2
        out = {k: torch.as_tensor(np.asarray(obs[k])) for k in _OBS_KEYS}
        if not batched:
            out = {k: v[None] for k, v in out.items()}
        return out, batched

    @staticmethod
    def _fit(batch: dict, size) -> dict:
        """The batch with its camera images resized to ``size`` (a model's input resolution)."""
        return {k: resize_images(v, size) if k in ("head_rgb", "wrist_rgb") else v for k, v in batch.items()}

    @torch.no_grad()
    def predict_chunk(self, obs: dict, instruction=None, deterministic: bool = False,
                      prev_action: np.ndarray | None = None, env_indices: Sequence[int] | None = None):
        """Sample (and refine) chunks: ``(actions (B, H, A), trajectory (B, H, 7) | None)`` as numpy.

        Unbatched observations give unbatched outputs. ``prev_action`` ``(B, A)`` feeds the refiner's smoothness
        join; ``env_indices`` tell the oracle which sub-env each row belongs to.
        """
        batch, batched = self._batch(obs)
        B = batch["state"].shape[0]
        batch["instruction"] = self._instructions(B, instruction)
        gen = torch.Generator().manual_seed(self.seed) if deterministic else self.generator
        t0 = time.perf_counter()
        actions, traj = self.model.sample(self._fit(batch, self.config.image_size), num_steps=self.num_inference_steps,
                                          generator=gen)
        actions = actions.clamp(-1.0, 1.0)
        t1 = time.perf_counter()
        timing = {"policy_ms": 1e3 * (t1 - t0), "world_model_ms": 0.0, "refiner_ms": 0.0}
        diag = None
        if self.refiner_config.selection != "original":
            oracle = None
            if self.refiner_config.selection == "oracle":
                if self.oracle is None:
                    raise ValueError("selection='oracle' needs DreamTrajectoryPolicy(oracle=...)")
                idx = list(env_indices) if env_indices is not None else list(range(B))
                oracle = lambda c: torch.as_tensor(np.stack([self.oracle(i, c[k].numpy()) for k, i in enumerate(idx)]))  # noqa: E731
            prev = None if prev_action is None else torch.as_tensor(np.asarray(prev_action), dtype=torch.float32)
            obs_wm = {k: batch[k] for k in _OBS_KEYS}
            wm_size = getattr(getattr(self.world_model, "config", None), "image_size", None)
            if wm_size is not None:
                obs_wm = self._fit(obs_wm, wm_size)
            res = self.refiner.refine(obs_wm, actions, traj, prev_action=prev, oracle=oracle)
            actions = res.actions
            diag = res
            timing["world_model_ms"] = res.timing_ms["predict"]
            timing["refiner_ms"] = res.timing_ms["total"] - res.timing_ms["predict"]
        self.last_timing = timing
        self.last_refine = diag
        a = actions.numpy()
        tr = None if traj is None else traj.numpy()
        if not batched:
            return a[0], None if tr is None else tr[0]
        return a, tr

    def predict_action_chunk(self, obs: dict, instruction=None) -> np.ndarray:
        """LeRobot-compatible: only the (refined) action chunk."""
        return self.predict_chunk(obs, instruction)[0]

    def select_action(self, obs: dict, instruction=None) -> np.ndarray:
        """Next action ``(A,)`` (or ``(B, A)``), replanning when the queue is empty (every ``execute`` steps)."""
        actions, _ = self.predict(obs, instruction=instruction)
        return actions

    # ------------------------------------------------------------------ stable-baselines3 protocol
    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = False,
                instruction=None):
        """SB3 ``predict``: ``(n_envs, A)`` actions for a batched observation, ``(A,)`` for an unbatched one.

        Envs whose queue is empty replan together in ONE batched policy (and refiner) call. ``state`` is passed
        through unchanged (the queues live in the policy, keyed by env index).
        """
        batch, batched = self._batch(observation)
        n = batch["state"].shape[0]
        if episode_start is not None:
            for i, start in enumerate(np.asarray(episode_start, dtype=bool).reshape(-1)):
                if start:
                    self.reset(i)
        need = [i for i in range(n) if not self._queues.get(i)]
        texts = self._instructions(n, instruction)
        self.last_plan = {}
        if need:
            sub = {k: batch[k][need].numpy() for k in _OBS_KEYS}
            prev = np.stack([self._prev.get(i, np.zeros(self.embodiment.action_dim)) for i in need])
            has_prev = all(i in self._prev for i in need)
            chunks, trajs = self.predict_chunk(sub, [texts[i] for i in need], deterministic,
                                               prev_action=prev if has_prev else None, env_indices=need)
            for k, i in enumerate(need):
                self._queues[i] = deque(chunks[k, :self.execute])
                self.last_plan[i] = {"actions": chunks[k], "trajectory": None if trajs is None else trajs[k]}
        out = np.stack([self._queues[i].popleft() for i in range(n)]).astype(np.float32)
        for i in range(n):
            self._prev[i] = out[i]
        return (out if batched else out[0]), state
