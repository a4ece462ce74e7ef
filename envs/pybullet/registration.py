"""Registration of the pybullet-backed dt_gym ids (filled in by the pybullet env module)."""

PYBULLET_ENV_IDS: list[str] = []


def register_pybullet_envs() -> None:
    """Register the pybullet ids with gymnasium (idempotent)."""
