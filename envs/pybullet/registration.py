"""Registration of the PyBullet ARX LIFT ids with gymnasium (string entry points, JSON-only kwargs).

Nothing here imports pybullet: the entry point module is imported only when an env is made.

| id | task | max_episode_steps |
| --- | --- | --- |
| ``dt_gym/ArxLift-PickPlace{Apple,Orange,Pear,Mangosteen}-v0`` | put that fruit in the bowl | 250 |
| ``dt_gym/ArxLift-PickPlace-v0`` | a random fruit per episode | 250 |
| ``dt_gym/ArxLift-OpenDrawer-v0`` | pull the drawer open | 200 |
| ``dt_gym/ArxLift-CloseDrawer-v0`` | push the drawer closed | 200 |

The step limits are about twice the clean expert's longest episode over 100 seeds
(``python -m dt_gym.experiments.expert_success``: pick-and-place <= 120 steps, drawers <= 92 steps), which also
leaves room for the noise-injected experts' perturbations and recoveries (pick-and-place at "high": mean 177
steps).
"""

from __future__ import annotations

__all__ = ["PYBULLET_ENV_IDS", "ENTRY_POINT", "register_pybullet_envs"]

ENTRY_POINT = "dt_gym.envs.pybullet.env:ArxLiftEnv"
_FRUITS = ("apple", "orange", "pear", "mangosteen")  # dt_gym.envs.pybullet.objects.FRUITS, without importing it

# id -> (kwargs, max_episode_steps)
_SPECS: dict[str, tuple[dict, int]] = {
    **{f"dt_gym/ArxLift-PickPlace{f.capitalize()}-v0": ({"task": "pick_place", "fruit": f}, 250) for f in _FRUITS},
    "dt_gym/ArxLift-PickPlace-v0": ({"task": "pick_place", "fruit": None}, 250),
    "dt_gym/ArxLift-OpenDrawer-v0": ({"task": "open_drawer"}, 200),
    "dt_gym/ArxLift-CloseDrawer-v0": ({"task": "close_drawer"}, 200),
}

PYBULLET_ENV_IDS: list[str] = list(_SPECS)


def register_pybullet_envs() -> None:
    """Register the pybullet ids with gymnasium (idempotent: ids already registered are left alone)."""
    from gymnasium.envs.registration import register, registry

    for env_id, (kwargs, max_steps) in _SPECS.items():
        if env_id in registry:
            continue
        register(id=env_id, entry_point=ENTRY_POINT, kwargs=dict(kwargs), max_episode_steps=max_steps)
