"""Registration of the maniskill-backed dt_gym ids (filled in by the maniskill env module)."""

MANISKILL_ENV_IDS: list[str] = []


def register_maniskill_envs() -> None:
    """Register the maniskill ids with gymnasium (idempotent)."""
