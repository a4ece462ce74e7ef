"""``RefinementContext``: the per-env state of refining a stream of chunks, in one place.

The policy object (:class:`dt_gym.policy.DreamTrajectoryPolicy`) and both refine wrappers
(:class:`dt_gym.wrappers.DTRefineWrapper`, :class:`dt_gym.wrappers.vector.DTRefineWrapper`) refine through this
class, so they agree on:

* which observation entries the world model reads (the embodiment's ``image_keys`` + ``state``) and resizing the
  cameras to the world model's resolution;
* the previous executed action of every env and whether it belongs to the current episode (the smoothness join
  of ``S_smooth``);
* the oracle binding (``selection="oracle"``; the anchor ``B_t`` is the env's current base pose);
* each env's episode seed and replan index, from which every random draw of a replan derives
  (:mod:`dt_gym.seeding`): an episode's outcome does not depend on which episodes run beside it;
* ONE diagnostics schema (:data:`dt_gym.refine.refiner.DIAGNOSTIC_KEYS`), batched over the refined envs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from dt_gym.models.encoders import image_hw, resize_images
from dt_gym.refine.oracle import bind_oracle
from dt_gym.refine.refiner import RefineResult, TrajectoryRefiner
from dt_gym.seeding import derive_seed, replan_generators

__all__ = ["RefinementContext", "batch_observation"]


def batch_observation(obs: Mapping, keys: Sequence[str], batched: bool, device: torch.device | None = None,
                      optional: Sequence[str] = ()) -> dict[str, torch.Tensor]:
    """The entries ``keys`` (and those of ``optional`` that are present) of an env observation as ``(B, ...)``
    tensors on ``device`` (``batched=False`` adds the batch axis); a missing key raises ``ValueError`` naming it."""
    if not isinstance(obs, Mapping):
        raise TypeError(f"observation must be a dict, got {type(obs).__name__}")
    missing = [k for k in keys if k not in obs]
    if missing:
        raise ValueError(f"observation is missing {missing} (has {sorted(obs)})")
    out = {}
    for k in (*keys, *(k for k in optional if k in obs and k not in keys)):
        t = obs[k] if torch.is_tensor(obs[k]) else torch.as_tensor(np.asarray(obs[k]))
        out[k] = (t if batched else t[None]).to(device)
    return out


class RefinementContext:
    """Per-env refinement state for a growing set of env indices ``0 .. n - 1``.

    Args:
        refiner: the :class:`TrajectoryRefiner` (its ``device`` is where observations and chunks go).
        image_keys: camera views the world model reads (``Embodiment.image_keys``).
        action_dim: ``A``, for the previous-action buffer.
        oracle: anything :func:`dt_gym.refine.oracle.bind_oracle` accepts (needed for ``selection="oracle"``).
    """

    def __init__(self, refiner: TrajectoryRefiner, image_keys: Sequence[str], action_dim: int, oracle=None):
        self.refiner = refiner
        self.image_keys = tuple(image_keys)
        self.action_dim = int(action_dim)
        self.oracle = bind_oracle(oracle)
        size = getattr(getattr(refiner.world_model, "config", None), "image_size", None)
        self.image_size = None if size is None else image_hw(size)
        # a world model with an image resolution reads the cameras; others (FK, the oracle) get them if present
        self.keys = (*self.image_keys, "state") if self.image_size is not None else ("state",)
        self._prev = np.zeros((0, self.action_dim), np.float32)
        self._valid = np.zeros(0, bool)
        self._remainder: dict[int, np.ndarray] = {}  # env -> the previous chunk's unexecuted actions (R, A)
        self._episode: dict[int, list[int]] = {}  # env -> [episode seed, replans made in this episode]
        self._unseeded: dict[int, int] = {}  # env -> episodes begun without a seed (their seeds are derived)
        self._default_base: int | None = None  # after reset(seed=s): env i's next episode has seed s + i

    @property
    def device(self) -> torch.device:
        return self.refiner.device

    def set_oracle(self, oracle) -> None:
        """(Re)bind the oracle, e.g. to the sub-envs of a vector env built after the policy."""
        self.oracle = bind_oracle(oracle)

    def _grow(self, n: int) -> None:
        if n > len(self._valid):
            extra = n - len(self._valid)
            self._prev = np.concatenate([self._prev, np.zeros((extra, self.action_dim), np.float32)])
            self._valid = np.concatenate([self._valid, np.zeros(extra, bool)])

    # ------------------------------------------------------------------ per-env state
    def reset(self, env_index: int | Sequence[int] | None = None, seed: int | Sequence[int] | None = None) -> None:
        """Start new episodes: forget the previous action and chunk of every env, or of the given env(s), and
        begin their episode streams.

        ``seed`` is the new episodes' seed (the one the env was reset with: one int per env index, or one int for
        all, env ``i`` of ``reset(seed=s)`` getting ``s + i`` as gymnasium's vector envs do). Without it an env's
        episode seed derives from its index and how many episodes it has begun, so a run is still repeatable.
        """
        if env_index is None:
            self._valid[:] = False
            self._remainder.clear()
            known = sorted(set(self._episode) | set(range(len(self._valid))))
            if seed is not None:  # env i's episode is seed + i, for the envs known now and any seen later
                self._default_base = int(seed)
                self._episode.clear()
            for i in known:
                self.begin_episode(i)
            return
        idx = np.atleast_1d(np.asarray(env_index, dtype=int))
        self._grow(int(idx.max()) + 1 if idx.size else 0)
        self._valid[idx] = False
        seeds = [None] * len(idx) if seed is None else np.broadcast_to(np.asarray(seed), idx.shape).tolist()
        for i, s in zip(idx.tolist(), seeds):
            self._remainder.pop(i, None)
            self.begin_episode(i, s)

    # ------------------------------------------------------------------ per-episode random streams
    def begin_episode(self, env_index: int, seed: int | None = None) -> None:
        """Env ``env_index`` starts an episode with ``seed`` (its replan index back to 0)."""
        i = int(env_index)
        if seed is None:
            if self._default_base is not None and i not in self._episode:
                seed = self._default_base + i  # the first episode after reset(seed=s)
            else:
                k = self._unseeded.get(i, 0)
                self._unseeded[i] = k + 1
                seed = derive_seed("unseeded episode", i, k)
        if isinstance(seed, bool) or int(seed) != seed or seed < 0:
            raise ValueError(f"episode seed must be an int >= 0, got {seed!r}")
        self._episode[i] = [int(seed), 0]

    def replan_keys(self, env_indices: Sequence[int]) -> list[tuple[int, int]]:
        """``(episode seed, replan index)`` of the next replan of each env (an env never reset gets a derived
        episode seed)."""
        keys = []
        for i in env_indices:
            if int(i) not in self._episode:
                self.begin_episode(int(i))
            keys.append(tuple(self._episode[int(i)]))
        return keys

    def advance(self, env_indices: Sequence[int]) -> None:
        """Count one replan of each env (call once per replan, after its draws)."""
        for i in env_indices:
            self.replan_keys([i])
            self._episode[int(i)][1] += 1

    def generators(self, env_indices: Sequence[int], run_seed: int | None, stream: str) -> list | None:
        """One generator per env for this replan's draws of ``stream`` (``None`` if ``run_seed`` is ``None``:
        nondeterministic, the refiner's own unseeded generator)."""
        if run_seed is None:
            return None
        return replan_generators(run_seed, self.replan_keys(env_indices), stream, self.device)

    def record_executed(self, env_indices: Sequence[int], last_actions, valid=None) -> None:
        """Remember each env's last executed action ``(len(env_indices), A)``; ``valid`` ``(n,)`` bool marks envs
        whose episode goes on (default: all), the others get no smoothness join at their next chunk."""
        idx = np.asarray(env_indices, dtype=int)
        if idx.size == 0:
            return
        self._grow(int(idx.max()) + 1)
        acts = np.asarray(last_actions, np.float32).reshape(len(idx), self.action_dim)
        self._prev[idx] = acts
        self._valid[idx] = True if valid is None else np.asarray(valid, bool).reshape(len(idx))

    def record_chunk(self, env_indices: Sequence[int], chunks, executed, valid=None) -> None:
        """Remember what each env's chunk ``(n, H, A)`` leaves unexecuted after ``executed`` ``(n,)`` steps (the
        coherence score compares the next chunk with it); ``valid=False`` rows (an episode that ended) forget it."""
        chunks = chunks.detach().cpu().numpy() if torch.is_tensor(chunks) else np.asarray(chunks)
        executed = np.broadcast_to(np.asarray(executed, int), (len(env_indices),))
        ok = np.ones(len(env_indices), bool) if valid is None else np.asarray(valid, bool).reshape(-1)
        for k, i in enumerate(env_indices):
            rest = chunks[k, int(executed[k]):]
            if ok[k] and len(rest):
                self._remainder[int(i)] = rest.astype(np.float32)
            else:
                self._remainder.pop(int(i), None)

    def remainders(self, env_indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(remainder (n, R, A), mask (n, R))`` of the given envs, padded to the longest one (R may be 0)."""
        rests = [self._remainder.get(int(i)) for i in env_indices]
        R = max((len(r) for r in rests if r is not None), default=0)
        out = np.zeros((len(rests), R, self.action_dim), np.float32)
        mask = np.zeros((len(rests), R), bool)
        for k, r in enumerate(rests):
            if r is not None:
                out[k, :len(r)], mask[k, :len(r)] = r, True
        return out, mask

    def previous(self, env_indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(prev_action (n, A), prev_valid (n,))`` of the given envs."""
        idx = np.asarray(env_indices, dtype=int)
        self._grow(int(idx.max()) + 1 if idx.size else 0)
        return self._prev[idx], self._valid[idx]

    # ------------------------------------------------------------------ refinement
    def model_observation(self, obs: Mapping, batched: bool = True) -> dict[str, torch.Tensor]:
        """The world model's view of an observation: its keys as ``(B, ...)`` tensors on :attr:`device`, camera
        images resized to its resolution (area interpolation) when the env renders another one."""
        out = batch_observation(obs, self.keys, batched, self.device, optional=self.image_keys)
        if self.image_size is not None:
            for k in self.image_keys:
                out[k] = resize_images(out[k], self.image_size)
        return out

    def refine(self, obs: Mapping, actions, plan=None, env_indices: Sequence[int] | None = None, sampler=None
               ) -> RefineResult:
        """Refine ``(B, H, A)`` chunks of the envs ``env_indices`` (default ``0 .. B - 1``).

        ``obs`` is the batched world-model observation (:meth:`model_observation`), ``plan`` ``(B, H, 7)`` in
        ``B_t`` or ``None``, ``sampler`` a :class:`~dt_gym.refine.sampler.ChunkSampler` bound to this batch (for
        policy-drawn candidates). The previous actions, chunk remainders and the oracle of those envs are looked
        up here, and every random draw comes from those envs' own episode streams (the ``"refiner"`` stream of
        their current replan; call :meth:`advance` once the replan is done).
        """
        actions = torch.as_tensor(np.asarray(actions) if not torch.is_tensor(actions) else actions)
        B = actions.shape[0]
        idx = list(range(B)) if env_indices is None else [int(i) for i in env_indices]
        if len(idx) != B:
            raise ValueError(f"refine: {len(idx)} env indices for a batch of {B} chunks")
        prev, valid = self.previous(idx)
        oracle = None
        if self.refiner.config.selection == "oracle":
            if self.oracle is None:
                raise ValueError("selection='oracle' needs an oracle: pass oracle=env (or a list of envs, one per "
                                 "env index) to the policy or wrapper")

            def oracle(cand: torch.Tensor) -> torch.Tensor:
                c = cand.detach().cpu().numpy()
                return torch.as_tensor(np.stack([self.oracle(i, c[k]) for k, i in enumerate(idx)]))

        rest, rest_mask = self.remainders(idx) if self.refiner.config.w_coherence > 0 else (None, None)
        gens = self.generators(idx, self.refiner.config.seed, "refiner")
        k = self.refiner.config.refine_replans
        # the chunk effect is at an episode's first decisions (docs/results.md): later ones can run as proposed
        active = None if k == 0 else [replan < k for _, replan in self.replan_keys(idx)]
        return self.refiner.refine(obs, actions, plan, prev_action=prev, prev_valid=valid, oracle=oracle,
                                   sampler=sampler, remainder=rest, remainder_mask=rest_mask, generators=gens,
                                   active=active)
