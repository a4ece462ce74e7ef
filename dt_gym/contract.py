"""The env contract, as code: what an env must provide for dt_gym's policies, refiners, collectors and oracles.

``check_dt_env(env)`` runs an env through a reset and a few steps and returns every way it falls short (``[]``:
it fits); ``require_dt_env(env)`` raises one :class:`EnvContractError` listing them. The contract
(docs/conventions.md, "Environments"):

* ``embodiment``: an :class:`~dt_gym.embodiment.Embodiment` on the env or a wrapper (``env_attr``);
* observation: a ``Dict`` with one ``(H, W, 3)`` uint8 ``Box`` per camera view of the embodiment and ``state``
  ``(S,)`` float32 (``S = embodiment.state_dim``); observations returned are inside that space;
* action: ``Box(-1, 1, (A,), float32)`` with ``A = embodiment.action_dim``;
* ``info`` at reset and every step: ``ee_pose_base`` ``(7,)`` with a unit quaternion, ``base_pose`` ``(3,)``,
  ``is_success`` (bool); at reset also ``instruction`` (a non-empty str);
* optional, checked when present or asked for: ``make_expert(noise, seed)`` returning an object with ``act(obs,
  info)`` (for ``dt-gym collect``), and ``save_state`` / ``restore_state`` (candidate labels, the oracle) that
  replay a step bit for bit.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from dt_gym.embodiment import Embodiment

__all__ = ["DTEnv", "check_dt_env", "require_dt_env", "EnvContractError"]


class EnvContractError(ValueError):
    """An env does not provide what dt_gym needs; the message lists every problem."""


@runtime_checkable
class DTEnv(Protocol):
    """The attributes a dt_gym env has besides Gymnasium's (on the env or a wrapper)."""

    embodiment: Embodiment

    def reset(self, *, seed=None, options=None): ...

    def step(self, action): ...


def _attr(env, name):
    from dt_gym.env_attrs import env_attr

    return env_attr(env, name)


def _check_info(info, where: str, problems: list[str], at_reset: bool) -> None:
    if not isinstance(info, dict):
        problems.append(f"{where}: info must be a dict, got {type(info).__name__}")
        return
    for key, shape in (("ee_pose_base", (7,)), ("base_pose", (3,))):
        if key not in info:
            problems.append(f"{where}: info lacks {key!r}")
            continue
        v = np.asarray(info[key], dtype=float)
        if v.shape != shape or not np.all(np.isfinite(v)):
            problems.append(f"{where}: info[{key!r}] must be finite {shape}, got {v.shape}")
        elif key == "ee_pose_base" and abs(np.linalg.norm(v[3:]) - 1) > 1e-3:
            problems.append(f"{where}: info['ee_pose_base'] has a quaternion of norm {np.linalg.norm(v[3:]):.4f} "
                            f"(expected a unit (w, x, y, z) quaternion)")
    if "is_success" not in info:
        problems.append(f"{where}: info lacks 'is_success'")
    if at_reset and (not isinstance(info.get("instruction"), str) or not info.get("instruction")):
        problems.append(f"{where}: info lacks a non-empty 'instruction' string")


def check_dt_env(env, steps: int = 3, check_expert: bool = False, check_state: bool = False,
                 seed: int = 0, images: bool = True) -> list[str]:
    """Every way ``env`` falls short of the contract (module docstring); ``[]`` if it fits. ``images=False``
    checks a state-only env (``obs_mode="state"``: no camera views, for experts and world-model-free tools)."""
    import gymnasium as gym

    problems: list[str] = []
    emb = _attr(env, "embodiment")
    if not isinstance(emb, Embodiment):
        return [f"no 'embodiment' (an Embodiment) on the env or a wrapper, got {type(emb).__name__}"]
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict):
        return [f"the observation space must be a Dict, got {type(space).__name__}"]
    for view in emb.image_keys if images else ():
        s = space.spaces.get(view)
        if s is None or not isinstance(s, gym.spaces.Box) or s.dtype != np.uint8 or len(s.shape) != 3 or \
                s.shape[-1] != 3:
            problems.append(f"observation space: camera view {view!r} must be a (H, W, 3) uint8 Box, got {s}")
    st = space.spaces.get("state")
    if st is None or not isinstance(st, gym.spaces.Box) or st.dtype != np.float32 or st.shape != (emb.state_dim,):
        problems.append(f"observation space: 'state' must be a ({emb.state_dim},) float32 Box, got {st}")
    act = env.action_space
    if not isinstance(act, gym.spaces.Box) or act.shape != (emb.action_dim,) or not (
            np.allclose(act.low, -1) and np.allclose(act.high, 1)):
        problems.append(f"action space must be Box(-1, 1, ({emb.action_dim},)), got {act}")
    if problems:
        return problems
    obs, info = env.reset(seed=seed)
    if not space.contains(obs):
        bad = [k for k in space.spaces if k not in obs or not space.spaces[k].contains(np.asarray(obs[k]))]
        problems.append(f"reset: the observation is outside the observation space (entries {bad})")
    _check_info(info, "reset", problems, at_reset=True)
    rng = np.random.default_rng(seed)
    for t in range(steps):
        obs, _, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, emb.action_dim).astype(np.float32))
        if not space.contains(obs):
            problems.append(f"step {t}: the observation is outside the observation space")
        _check_info(info, f"step {t}", problems, at_reset=False)
        if term or trunc:
            break
    if check_expert or _attr(env, "make_expert") is not None:
        make = _attr(env, "make_expert")
        if make is None:
            problems.append("no make_expert(noise, seed) (dt-gym collect drives it)")
        else:
            obs, info = env.reset(seed=seed)
            expert = make(noise=None, seed=seed)
            if not callable(getattr(expert, "act", None)):
                problems.append("make_expert() returned an object without act(obs, info)")
            else:
                a = np.asarray(expert.act(obs, info))
                if a.shape != (emb.action_dim,) or not np.all(np.isfinite(a)) or np.abs(a).max() > 1 + 1e-6:
                    problems.append(f"the expert's action must be finite ({emb.action_dim},) in [-1, 1], got "
                                    f"{a.shape}")
    if check_state:
        holder = next((e for e in _chain(env) if callable(getattr(type(e), "save_state", None))), None)
        if holder is None:
            problems.append("no save_state() / restore_state() (candidate labels and the oracle need them)")
        else:
            env.reset(seed=seed)
            state = holder.save_state()
            a = np.zeros(emb.action_dim, np.float32)
            first = holder.step(a)[0]["state"]
            holder.restore_state(state)
            again = holder.step(a)[0]["state"]
            if not np.array_equal(first, again):
                problems.append("restore_state() does not replay a step bit for bit")
    return problems


def _chain(env):
    """The env and every wrapper down to the unwrapped env, outermost first."""
    out, e = [], env
    while True:
        out.append(e)
        if not hasattr(e, "env"):
            return out
        e = e.env


def require_dt_env(env, **kwargs) -> None:
    """Raise :class:`EnvContractError` listing every problem :func:`check_dt_env` finds."""
    problems = check_dt_env(env, **kwargs)
    if problems:
        raise EnvContractError(f"{type(env.unwrapped).__name__} does not fit dt_gym's env contract: "
                               + "; ".join(problems))
