"""The env layer's error types, :class:`EnvError` and :class:`LabelUnavailable` (every expert labeller's), and the
checked ``gym.make`` for ids and kwargs that come from users.

Gymnasium reports an unknown id with its own exception family (``gymnasium.error.NameNotFound``, ...), a bad
keyword as a ``TypeError`` from the env's constructor, and a missing backend in whatever way the backend fails.
:func:`make_env` turns each into one :class:`EnvError` naming the id and the fix; the command line prints it as
one line. Importing this module imports nothing heavy (gymnasium loads on first use).
"""

from __future__ import annotations

__all__ = ["EnvError", "LabelUnavailable", "check_env_id", "make_env", "check_env"]


class EnvError(RuntimeError):
    """An env cannot be made: an unknown id, kwargs it does not take, or a backend (or its data) that is missing."""


class LabelUnavailable(RuntimeError):
    """An expert labeller (``env.unwrapped.make_labeller()``) cannot say what the expert would do at this state:
    ``reason`` is a short key callers count (``"fruit_off_table"``, ...); the state is skipped, never guessed."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def check_env_id(env_id: str) -> None:
    """Raise :class:`EnvError` unless ``env_id`` is registered (``dt-gym envs`` lists dt_gym's ids)."""
    import gymnasium as gym  # the dt_gym ids are registered: importing this module ran dt_gym/__init__.py

    if not isinstance(env_id, str):
        raise EnvError(f"an env id must be a string such as 'dt_gym/ArxLift-OpenDrawer-v0', got {env_id!r}")
    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        raise EnvError(f"unknown env id {env_id!r}: {e} (`dt-gym envs` lists the dt_gym ids)") from e


def make_env(env_id: str, env_kwargs: dict | None = None):
    """``gym.make(env_id, **env_kwargs)`` with every user mistake raised as :class:`EnvError` (or the backend's own
    subclass of it, e.g. ``MSHABUnavailableError``); bad kwarg *values* stay the env's ``ValueError``."""
    import gymnasium as gym

    check_env_id(env_id)
    if env_kwargs is None:
        env_kwargs = {}
    if not isinstance(env_kwargs, dict):
        raise EnvError(f"{env_id}: env kwargs must be a dict (a JSON object), got {type(env_kwargs).__name__} "
                       f"{env_kwargs!r}")
    try:
        return gym.make(env_id, **env_kwargs)
    except gym.error.Error as e:
        raise EnvError(f"{env_id}: {e}") from e
    except TypeError as e:
        # an unexpected or missing keyword of the env's constructor (the traceback stays on the exception chain)
        raise EnvError(f"{env_id} does not accept env kwargs {sorted(env_kwargs)}: {e}") from e
    except ImportError as e:  # a simulator backend that is not installed (ManiSkill on a core install)
        raise EnvError(f"{env_id} needs the python package {e.name or str(e)!r}, which is not installed here (the "
                       f"ManiSkill envs: pip install 'dt-gym[maniskill]'; `dt-gym envs` lists what each id needs)"
                       ) from e


def check_env(env_id: str, env_kwargs: dict | None = None) -> None:
    """Make and close the env once, so an unknown id, a bad kwarg or a missing backend fails before any work starts
    (and in this process, not in a vector env's worker)."""
    make_env(env_id, env_kwargs).close()
