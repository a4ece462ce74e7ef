"""Relabelled rollouts (DAgger): a policy, mixed with the expert, drives the env, and every visited state is
labelled with the expert's chunk from that state.

At each step the expert's chunk is simulated from a snapshot of the current state (``horizon`` steps of the env's
state-only labeller, ``env.unwrapped.make_labeller()``, through ``step_physics``: no rendering), then the snapshot
is restored, so the rollout never sees the look-ahead. With probability ``beta`` the expert's first action is
executed, else the policy's. The recorded episode keeps what was executed as its ``actions`` (the world model's
honest interaction data) and the expert's chunks as its ``labels`` (the policy's targets,
:mod:`dt_gym.data.labels`): a chunk and its trajectory belong together, as in a demonstration. A state the
labeller cannot label (:class:`~dt_gym.envs.errors.LabelUnavailable`) runs the policy's action, is counted by
reason in the episode's meta, and gets no training window.

Provenance: :func:`provenance` names each episode's source from its meta (``demo``: a clean expert; ``dart``: a
noise-injected expert; ``dagger``: a relabelled rollout), :func:`count_provenance` counts them over files.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np

from dt_gym.data.collect import record_episode
from dt_gym.data.episode import Episode
from dt_gym.data.hdf5 import EpisodeFile
from dt_gym.data.labels import EpisodeLabels
from dt_gym.env_attrs import env_attr
from dt_gym.envs.errors import LabelUnavailable
from dt_gym.experts import ExpertNoise

__all__ = ["expert_chunk", "make_labeller", "relabelled_episode", "ExpertActor", "provenance", "count_provenance"]


def make_labeller(env):
    """The env's state-only expert labeller (``TypeError`` when its env has none)."""
    make = env_attr(env, "make_labeller")
    if make is None:
        raise TypeError(f"{env.unwrapped.__class__.__name__} has no state-only expert labeller (make_labeller)")
    return make()


def _simulator(env):
    """The layer of ``env`` with ``step_physics``: the unwrapped env, else the outermost wrapper that has it."""
    if hasattr(env.unwrapped, "step_physics"):
        return env.unwrapped
    layer = env
    while layer is not None and not hasattr(layer, "step_physics"):
        layer = getattr(layer, "env", None)
    if layer is None:
        raise TypeError(f"{type(env.unwrapped).__name__}: no save_state / step_physics / restore_state to simulate "
                        f"an expert chunk with")
    return layer


def expert_chunk(env, labeller, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(actions (h, A), ee_pose_base (h, 7), base_pose (h, 3))``: the expert's next ``h <= horizon`` actions from
    the current state and the observations after each, simulated and undone (the env is back where it was).

    Raises :class:`LabelUnavailable` when the current state cannot be labelled; a later unlabelable state ends
    the chunk early. The env's own ``save_state`` / ``step_physics`` / ``restore_state`` are used (dt_gym's envs
    define them unwrapped, :class:`~dt_gym.envs.foreign.ForeignEnvAdapter` on itself)."""
    u = _simulator(env)
    snapshot = u.save_state()
    actions, ee, base = [], [], []
    try:
        for h in range(horizon):
            try:
                a = labeller.label()
            except LabelUnavailable:
                if h == 0:
                    raise
                break
            info = u.step_physics(a)
            actions.append(a)
            ee.append(np.asarray(info["ee_pose_base"], dtype=np.float64))
            base.append(np.asarray(info["base_pose"], dtype=np.float64))
    finally:
        u.restore_state(snapshot)
    return np.stack(actions).astype(np.float32), np.stack(ee), np.stack(base)


class ExpertActor:
    """The env's scripted expert, noise-injected, in the policy's place (DART with clean labels: the noisy expert
    acts, the labeller labels every state it visits). Its episodes run past success until its script ends."""

    def __init__(self, env, noise=None):
        self.env, self.noise, self.seed, self.expert = env, noise, None, None

    def reset(self, seed: int | None = None) -> None:
        self.seed, self.expert = seed, None

    def act(self, obs: dict, info: dict) -> np.ndarray:
        if self.expert is None:  # made on the first step, after the env's reset (it reads the new layout)
            self.expert = env_attr(self.env, "make_expert")(noise=self.noise, seed=self.seed)
        return self.expert.act(obs, info)

    @property
    def done(self) -> bool:
        return self.expert is not None and self.expert.done


def relabelled_episode(env, labeller, policy, seed: int, beta: float, horizon: int, meta: dict | None = None,
                       max_steps: int | None = None, rng: np.random.Generator | None = None,
                       on_step: Callable[[int, dict], None] | None = None) -> Episode:
    """One rollout of ``policy`` mixed with the expert (probability ``beta`` per step), every state labelled.

    ``policy`` needs ``reset(seed=...)`` and ``select_action(obs, instruction=...)`` (a
    :class:`~dt_gym.policy.DreamTrajectoryPolicy`; it is asked every step, so its chunk queue advances as in a
    plain rollout), or is an :class:`ExpertActor`. ``rng`` draws the mixing (default: seeded by ``seed``).
    ``on_step(t, record)`` sees each step's ``{"label": chunk or None, "policy": action, "executed": action,
    "expert": bool}`` (tests use it)."""
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"relabelled_episode: beta must be in [0, 1], got {beta}")
    rng = np.random.default_rng(seed) if rng is None else rng
    policy.reset(seed=seed)
    chunks: list = []
    reasons: Counter = Counter()
    state = {"expert": 0}

    def act(obs, info):
        state.setdefault("instruction", info.get("instruction"))
        try:
            chunk = expert_chunk(env, labeller, horizon)
        except LabelUnavailable as e:
            chunk = None
            reasons[e.reason] += 1
        proposed = (policy.act(obs, info) if isinstance(policy, ExpertActor) else
                    policy.select_action(obs, instruction=state["instruction"]))
        proposed = np.asarray(proposed, dtype=np.float32)
        expert = rng.random() < beta and chunk is not None  # drawn every step: the stream does not depend on labels
        chunks.append(chunk)
        state["expert"] += expert
        executed = chunk[0][0] if expert else proposed
        if on_step is not None:
            on_step(len(chunks) - 1, {"label": chunk, "policy": proposed, "executed": executed, "expert": expert})
        return executed

    scripted = isinstance(policy, ExpertActor)
    ep = record_episode(env, act, seed, done=(lambda: policy.done) if scripted else None, max_steps=max_steps,
                        meta=meta, past_success=scripted)
    ep.labels = EpisodeLabels.from_chunks(chunks, horizon, ep.actions.shape[1])
    ep.meta.update({"labelled": True, "horizon": int(horizon), "labelled_steps": ep.labels.labelled_steps,
                    "unlabelable_steps": int(sum(reasons.values())), "unlabelable_reasons": dict(reasons),
                    "expert_steps": int(state["expert"])})
    return ep.validate(where=f"relabelled episode seed {seed}")


def provenance(meta: dict) -> str:
    """``"demo"`` (clean expert), ``"dart"`` (noise-injected expert), ``"dagger"`` (relabelled rollout), or the
    recorded ``source`` (``"policy"``, ...) of an episode's meta."""
    source = meta.get("source")
    if source == "expert":
        noise = meta.get("noise") or {}
        return "demo" if ExpertNoise(**noise).is_clean else "dart"
    return str(source) if source else "unknown"


def count_provenance(files) -> dict[str, int]:
    """Episodes per :func:`provenance` over episode files (from their sidecars; the HDF5 meta where none)."""
    counts: Counter = Counter()
    for path in files:
        with EpisodeFile(path) as f:
            entries = f.meta.get("episodes")
            if entries is None or len(entries) != len(f):
                entries = [f.episode(i, images=False).meta for i in range(len(f))]
        counts.update(provenance(e) for e in entries)
    return dict(sorted(counts.items()))
