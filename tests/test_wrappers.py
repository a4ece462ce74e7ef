"""ChunkedActionWrapper and DTRefineWrapper (single and vector) on the real PyBullet env, plus their doctests."""

import doctest
import importlib

import gymnasium as gym
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.embodiment import ARX_LIFT, FETCH, EmbodimentMismatchError
from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel
from dt_gym.refine import RefinerConfig
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
from dt_gym.wrappers import vector as vwrap

ENV = "dt_gym/ArxLift-OpenDrawer-v0"


def chunked(execute=8, **kw):
    return ChunkedActionWrapper(gym.make(ENV, obs_mode="state", **kw), horizon=16, execute=execute)


class CountingFK(AnalyticalFKModel):
    def __init__(self):
        super().__init__(embodiment=ARX_LIFT)
        self.encode_batches = []

    def encode(self, obs):
        self.encode_batches.append(int(obs["state"].shape[0]))
        return super().encode(obs)


@pytest.mark.parametrize("module", ["dt_gym.wrappers.chunked_action", "dt_gym.wrappers.dt_refine",
                                    "dt_gym.wrappers.vector.dt_refine", "dt_gym.wrappers.instruction_observation"])
def test_doctests(module):
    res = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0 and res.failed == 0


def test_chunk_execution_records_chunk_local_poses():
    env = chunked(execute=5)
    obs, info = env.reset(seed=3)
    chunk = np.zeros((16, 11), np.float32)
    chunk[:, 0] = 0.5  # drive forward: the EE moves forward in B_t
    obs, reward, term, trunc, info = env.step(chunk)
    rec = info["chunk"]
    assert rec["steps"] == 5 and rec["actions"].shape == (5, 11) and rec["ee_pose_chunk_local"].shape == (5, 7)
    assert np.allclose(rec["base_pose_start"], np.asarray(info["base_pose"]) * 0 + rec["base_pose_start"])
    x = rec["ee_pose_chunk_local"][:, 0]
    assert np.all(np.diff(x) > 0), "driving forward must move the EE forward in the chunk-local frame"
    # the last executed pose in B_t equals the env's own EE pose mapped through the base motion
    from dt_gym.geometry import base_to_world, to_chunk_local

    last = to_chunk_local(base_to_world(np.asarray(info["ee_pose_base"])[None], np.asarray(info["base_pose"])),
                          rec["base_pose_start"])[0]
    np.testing.assert_allclose(last, rec["ee_pose_chunk_local"][-1], atol=1e-9)
    env.close()


def test_chunk_wrapper_rejects_bad_chunks_and_spaces():
    env = chunked()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(16, 11\)"):
        env.step(np.zeros((8, 11)))
    bad = np.zeros((16, 11))
    bad[2, 3] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(bad)
    with pytest.raises(ValueError, match="execute"):
        ChunkedActionWrapper(gym.make(ENV, obs_mode="state"), horizon=4, execute=8)
    with pytest.raises(TypeError, match="Box"):
        ChunkedActionWrapper(gym.make("CartPole-v1"))
    env.close()


def test_chunk_execution_stops_at_termination():
    class Terminating(gym.Wrapper):
        def step(self, a):
            obs, r, term, trunc, info = self.env.step(a)
            self.n = getattr(self, "n", 0) + 1
            return obs, r, term or self.n == 3, trunc, info

    env = ChunkedActionWrapper(Terminating(gym.make(ENV, obs_mode="state")), 16, 8)
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.zeros((16, 11), np.float32))
    assert term and info["chunk"]["steps"] == 3


def test_refine_wrapper_with_planned_trajectory_dict_action():
    env = DTRefineWrapper(chunked(), CountingFK(), config=RefinerConfig.paper(num_candidates=6, seed=0))
    assert isinstance(env.action_space, gym.spaces.Dict)
    obs, info = env.reset(seed=1)
    chunk = np.zeros((16, 11), np.float32)
    plan = env.world_model.predict({"state": obs["state"][None]}, chunk[None])[0].numpy()
    obs, r, term, trunc, info = env.step({"actions": chunk, "trajectory": plan})
    d = info["dt_refine"]
    assert d["scores"].shape == (6,) and d["predicted"].shape == (6, 16, 7) and d["gain"] >= 0
    assert d["index"] == int(np.argmax(d["scores"]))
    assert env.world_model.encode_batches == [1, 1]  # the test's own predict + one refine call
    with pytest.raises(ValueError, match="'actions' and 'trajectory'"):
        env.step({"actions": chunk})
    far = plan.copy()
    far[:, 3:] *= 3
    with pytest.raises(ValueError, match="unit norm"):
        env.step({"actions": chunk, "trajectory": far})
    with pytest.raises(ValueError, match="no planner"):
        env.step(chunk)
    env.close()


def test_refine_wrapper_checks_before_running():
    with pytest.raises(ValueError, match="ChunkedActionWrapper first"):
        DTRefineWrapper(gym.make(ENV, obs_mode="state"), AnalyticalFKModel(embodiment=ARX_LIFT))
    with pytest.raises(TypeError, match="Box action space"):
        DTRefineWrapper(gym.make("CartPole-v1"), None, config=RefinerConfig.paper(selection="original"))
    fetch_fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment="fetch_mshab"), FETCH)
    with pytest.raises(EmbodimentMismatchError, match="arx_lift_analogue"):
        DTRefineWrapper(chunked(), fetch_fk, planner="fk")
    with pytest.raises(ValueError, match="horizon"):
        DTRefineWrapper(ChunkedActionWrapper(gym.make(ENV, obs_mode="state"), 8, 4),
                        AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk")


def test_refine_wrapper_keeps_models_by_reference():
    wm = AnalyticalFKModel(embodiment=ARX_LIFT)
    env = DTRefineWrapper(chunked(), wm, planner="fk", config=RefinerConfig.paper(num_candidates=4))
    assert env.world_model is wm
    assert env._saved_kwargs["world_model"] is wm  # RecordConstructorArgs must not deep-copy the model
    assert env.spec.additional_wrappers[-1].kwargs["world_model"] is wm
    env.close()


def test_oracle_selection_restores_the_simulator():
    cfg = RefinerConfig.paper(num_candidates=4, selection="oracle", seed=0)
    env = DTRefineWrapper(chunked(), None, planner="fk", config=cfg)
    twin = chunked()
    env.reset(seed=5)
    twin.reset(seed=5)
    chunk = np.zeros((16, 11), np.float32)
    chunk[:, 1] = 0.3
    obs, _, _, _, info = env.step(chunk)
    d = info["dt_refine"]
    assert d["predicted"].shape == (4, 16, 7)
    # the oracle's prediction of the chosen chunk is what then happened, from a restored state
    chosen = info["chunk"]["actions"]
    obs_twin, _, _, _, info_twin = twin.step(np.concatenate([chosen, np.zeros((8, 11), np.float32)]))
    np.testing.assert_array_equal(obs["state"], obs_twin["state"])
    np.testing.assert_allclose(d["predicted"][d["index"]][:8], info["chunk"]["ee_pose_chunk_local"], atol=1e-9)
    env.close()
    twin.close()


def test_vector_wrapper_makes_one_batched_call():
    wm = CountingFK()
    venv = gym.vector.SyncVectorEnv([lambda: chunked()] * 3)
    venv = vwrap.DTRefineWrapper(venv, wm, planner="fk", config=RefinerConfig.paper(num_candidates=5, seed=0))
    obs, info = venv.reset(seed=0)
    wm.encode_batches.clear()
    obs, rew, term, trunc, info = venv.step(np.zeros((3, 16, 11), np.float32))
    assert wm.encode_batches == [3]  # one call for all sub-envs (the planner is the FK model's own predict)
    assert info["dt_refine"]["scores"].shape == (3, 5) and info["dt_refine"]["index"].shape == (3,)
    with pytest.raises(ValueError, match=r"\(3, 16, 11\)"):
        venv.step(np.zeros((2, 16, 11), np.float32))
    venv.close()


def test_random_and_original_selection_need_no_world_model():
    for sel in ("original", "random"):
        env = DTRefineWrapper(chunked(), None, planner="fk",
                              config=RefinerConfig.paper(num_candidates=3, selection=sel))
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.zeros((16, 11), np.float32))
        assert (info["dt_refine"]["index"] == 0) == (sel == "original")
        env.close()


@pytest.mark.parametrize("horizon, execute, error", [(16, 8.5, TypeError), (True, 1, TypeError),
                                                      ("16", 8, TypeError), (16, np.int64(8), None)])
def test_chunk_wrapper_arguments_must_be_ints(horizon, execute, error):
    inner = gym.make(ENV, obs_mode="state")
    if error is None:
        assert ChunkedActionWrapper(inner, horizon, execute).execute == 8
    else:
        with pytest.raises(error, match="must be an int"):
            ChunkedActionWrapper(inner, horizon, execute)
    inner.close()


def test_chunk_wrapper_rejects_non_numeric_chunks_by_name():
    env = chunked()
    env.reset(seed=0)
    with pytest.raises(TypeError, match="numeric array of shape"):
        env.step(np.full((16, 11), "x"))
    with pytest.raises(TypeError, match="numeric array"):
        env.step("abc")  # used to be a numpy ufunc error
    env.close()


def test_out_of_bounds_chunks_fail_before_the_first_step():
    env = chunked()
    env.reset(seed=0)
    before = env.unwrapped.base_pose()
    steps = env.unwrapped.elapsed_steps
    bad = np.zeros((16, 11), np.float32)
    bad[5, 3] = 5.0  # row 5 used to run rows 0-4 and then raise in the env
    with pytest.raises(ValueError, match=r"row 5, channel 3 is 5.0, outside the action space \[-1.0, 1.0\]"):
        env.step(bad)
    bad[5, 3] = 0.0
    bad[12, 0] = -1.5  # not executed (execute=8), still not an action of the space
    with pytest.raises(ValueError, match="row 12"):
        env.step(bad)
    assert env.unwrapped.elapsed_steps == steps
    np.testing.assert_array_equal(env.unwrapped.base_pose(), before)
    ok = np.full((16, 11), 1.0 + 5e-7, np.float32)  # float32 round-off is accepted, as the env accepts it
    assert env.step(ok)[4]["chunk"]["steps"] == 8
    env.close()


def test_an_env_raising_mid_chunk_leaves_the_next_anchor_at_the_true_pose():
    class FailsOnce(gym.Wrapper):
        calls = 0

        def step(self, a):
            FailsOnce.calls += 1
            if FailsOnce.calls == 4:
                raise RuntimeError("simulated env failure")
            return self.env.step(a)

    env = ChunkedActionWrapper(FailsOnce(gym.make(ENV, obs_mode="state")), 16, 8)
    env.reset(seed=0)
    drive = np.zeros((16, 11), np.float32)
    drive[:, 0] = 1.0  # the base moves ~2 cm per step: a stale anchor is off by centimetres
    with pytest.raises(RuntimeError, match="simulated"):
        env.step(drive)  # three actions ran, the fourth raised
    start = env.unwrapped.base_pose()
    _, _, _, _, info = env.step(drive)
    np.testing.assert_allclose(info["chunk"]["base_pose_start"], start, atol=1e-12)
    from dt_gym.geometry import base_to_world, to_chunk_local

    ee = info["chunk"]["ee_pose_base"][0]
    expected = to_chunk_local(base_to_world(ee[None], info["chunk"]["base_pose"][0]), start)[0]
    np.testing.assert_allclose(info["chunk"]["ee_pose_chunk_local"][0], expected, atol=1e-12)
    env.close()


def test_vector_wrapper_on_an_async_env_checks_the_world_model_at_construction():
    """An AsyncVectorEnv has no sub-env in this process: horizon and widths are checked from its single spaces."""
    import functools

    probe = chunked()
    spec = probe.spec  # gym.make(spec) rebuilds the env with its ChunkedActionWrapper(16, 8)
    probe.close()
    # fork: the workers only build PyBullet envs (no torch), and spawn / forkserver would re-import torch in each
    # worker (seconds on a shared 2-core machine)
    venv = gym.vector.AsyncVectorEnv([functools.partial(gym.make, spec)] * 2, context="fork")
    try:
        assert venv.single_action_space.shape == (16, 11)
        with pytest.raises(ValueError, match="world model predicts horizon 8, the chunked env uses horizon 16"):
            vwrap.DTRefineWrapper(venv, AnalyticalFKModel(AnalyticalFKConfig(horizon=8), ARX_LIFT), planner="fk")
        fetch = AnalyticalFKModel(AnalyticalFKConfig(embodiment="fetch_mshab"), FETCH)
        with pytest.raises(ValueError, match="13-D actions, the env's actions are 11-D"):
            vwrap.DTRefineWrapper(venv, fetch, planner="fk")
        wm = AnalyticalFKModel(embodiment=ARX_LIFT)
        assert vwrap.DTRefineWrapper(venv, wm, planner="fk").world_model is wm
    finally:
        venv.close()
