"""A tiny ARX state policy on random windows, for the modular-policy tests (imported by them; pytest puts tests/
on the path, see pyproject's ``pythonpath``)."""

import numpy as np

from dt_gym.models.state_policy import StatePolicyConfig
from dt_gym.training.state_policy import fit_state_policy


def toy_state_policy(rng: np.random.Generator, windows: int = 200, steps: int = 5, seed: int = 0):
    """A :class:`~dt_gym.models.state_policy.StateChunkPolicy` reading 25 proprioception + 15 object entries, fit for
    ``steps`` steps on ``windows`` random windows (10 per episode) drawn from ``rng`` (so the caller's later draws
    stay where they were)."""
    x = rng.normal(size=(windows, 40)).astype(np.float32)
    y = np.tanh(rng.normal(size=(windows, 16, 11))).astype(np.float32)
    sp, _ = fit_state_policy(x, y, np.ones((windows, 16), bool), np.repeat(np.arange(windows // 10), 10),
                             StatePolicyConfig(hidden=32, depth=1), steps=steps, seed=seed, progress=False)
    return sp
