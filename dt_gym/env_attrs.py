"""Reading dt_gym's optional env attributes (``embodiment``, ``make_expert``, ``instruction``) from an env or any
wrapper around it: dt_gym's own envs define them on the unwrapped env, an adapted third-party env
(:class:`dt_gym.wrappers.ForeignEnvAdapter`) on the adapter wrapper."""

from __future__ import annotations

__all__ = ["env_attr"]


def env_attr(env, name: str, default=None):
    """``env``'s attribute ``name`` from its outermost wrapper that has it down to the unwrapped env
    (Gymnasium's ``get_wrapper_attr``), else ``default``."""
    getter = getattr(env, "get_wrapper_attr", None)
    if getter is not None:
        try:
            return getter(name)
        except AttributeError:
            return default
    return getattr(getattr(env, "unwrapped", env), name, default)
