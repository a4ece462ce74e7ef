"""``InstructionObservation``: the episode's language instruction as an observation entry, so it travels with the
data stable-baselines3 (or any observation-only loop) hands a policy.

stable-baselines3's ``evaluate_policy`` and ``VecEnv`` auto-resets pass a policy observations only; an instruction
read once from ``info`` goes stale at the next reset (with a random fruit per episode, most steps would be
conditioned on another episode's instruction). This wrapper adds ``obs["instruction"]``: the UTF-8 bytes of the
current episode's instruction, zero-padded, in a ``Box(0, 255, (max_bytes,), uint8)`` (a plain Box, so
``check_env`` and SB3 accept it). :class:`dt_gym.policy.DreamTrajectoryPolicy` decodes it when present
(:func:`dt_gym.instructions.decode_instruction`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from dt_gym.env_attrs import env_attr
from dt_gym.instructions import INSTRUCTION_KEY, decode_instruction, encode_instruction

__all__ = ["InstructionObservation", "encode_instruction", "decode_instruction", "INSTRUCTION_KEY"]

class InstructionObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Add the current episode's instruction to a ``Dict`` observation as ``obs["instruction"]``.

    The instruction comes from ``info["instruction"]`` at reset (dt_gym's envs report it), else from
    ``env.unwrapped.instruction``.

    Args:
        env: an env with a ``Dict`` observation space.
        max_bytes: length of the encoded instruction (UTF-8 bytes); a longer instruction raises at reset.

    Example:
        >>> import gymnasium as gym, dt_gym
        >>> from dt_gym.wrappers import InstructionObservation
        >>> from dt_gym.wrappers.instruction_observation import decode_instruction
        >>> env = InstructionObservation(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"))
        >>> obs, info = env.reset(seed=0)
        >>> obs["instruction"].shape, decode_instruction(obs["instruction"])
        ((128,), 'open the drawer')

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.Env, max_bytes: int = 128):
        gym.utils.RecordConstructorArgs.__init__(self, max_bytes=max_bytes)
        gym.ObservationWrapper.__init__(self, env)
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1:
            raise ValueError(f"InstructionObservation: max_bytes must be a positive int, got {max_bytes!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise TypeError(f"InstructionObservation needs a Dict observation space, got {type(space).__name__}")
        if INSTRUCTION_KEY in space.spaces:
            raise ValueError(f"the observation already has an {INSTRUCTION_KEY!r} entry")
        self.max_bytes = max_bytes
        self.observation_space = gym.spaces.Dict({**space.spaces, INSTRUCTION_KEY: gym.spaces.Box(
            0, 255, (max_bytes,), np.uint8)})
        self._encoded: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        text = info.get("instruction", env_attr(self.env, "instruction"))
        if text is None:
            raise ValueError("InstructionObservation: the env reported no info['instruction'] at reset and has no "
                             "env.unwrapped.instruction")
        self._encoded = encode_instruction(text, self.max_bytes)
        return self.observation(obs), info

    def observation(self, observation: dict) -> dict:
        if self._encoded is None:
            raise RuntimeError("InstructionObservation: call reset() before step()")
        return {**observation, INSTRUCTION_KEY: self._encoded.copy()}
