"""Every registered id fits dt_gym's env contract (dt_gym.contract), and the checker names what a bad env lacks."""

import gymnasium as gym
import numpy as np
import pytest

import dt_gym
from dt_gym.contract import EnvContractError, check_dt_env, require_dt_env
from dt_gym.envs.maniskill import MSHAB_ENV_IDS
from dt_gym.envs.maniskill.device import render_device_unavailable

ARX = [i for i in dt_gym.ENV_IDS if "ArxLift" in i]
MANISKILL = [i for i in dt_gym.ENV_IDS if i not in ARX and i not in MSHAB_ENV_IDS]


@pytest.mark.parametrize("env_id", ARX)
def test_the_arx_ids_fit_the_contract(env_id):
    env = gym.make(env_id, image_size=32)
    assert check_dt_env(env, check_expert=True, check_state=True) == []
    env.close()


@pytest.mark.maniskill
@pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))
@pytest.mark.parametrize("env_id", MANISKILL)
def test_the_maniskill_ids_fit_the_contract(env_id):
    env = gym.make(env_id, obs_mode="state")
    assert check_dt_env(env, steps=2, check_expert=True, check_state=True, images=False) == []
    env.close()


class _Lacking(gym.Env):
    """An env that misses most of the contract."""

    def __init__(self):
        from dt_gym.embodiment import ARX_LIFT

        self.embodiment = ARX_LIFT
        self.observation_space = gym.spaces.Dict({"head_rgb": gym.spaces.Box(0, 1, (8, 8, 3), np.float32),
                                                  "state": gym.spaces.Box(-1, 1, (25,), np.float32)})
        self.action_space = gym.spaces.Box(-2, 2, (11,), np.float32)


def test_the_checker_names_every_problem():
    problems = check_dt_env(_Lacking())
    text = "; ".join(problems)
    assert "'head_rgb' must be a (H, W, 3) uint8 Box" in text and "'wrist_rgb'" in text
    assert "action space must be Box(-1, 1, (11,))" in text
    with pytest.raises(EnvContractError, match="does not fit dt_gym's env contract"):
        require_dt_env(_Lacking())
    assert check_dt_env(gym.make("CartPole-v1")) == ["no 'embodiment' (an Embodiment) on the env or a wrapper, "
                                                      "got NoneType"]
