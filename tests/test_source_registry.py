"""A new candidate source is one function and one registry line: a toy source runs through the policy, both
refine wrappers and ``dt-gym eval``."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny_models import ENV, IMG, tiny_policy_model

import dt_gym  # noqa: F401
from dt_gym.cli import main
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig
from dt_gym.refine.sources import SOURCES, get_source, register_source
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
from dt_gym.wrappers import vector as vwrap

pytestmark = pytest.mark.usefixtures("one_thread")


def halved(req):
    """The toy source: candidate k is the proposal scaled by 1 / (k + 2) (all inside the bounds)."""
    scale = 1.0 / torch.arange(2, req.n + 2, dtype=req.actions.dtype, device=req.actions.device)
    return req.actions[:, None] * scale[None, :, None, None]


@pytest.fixture
def toy_source():
    register_source("halved", halved)
    yield "halved"
    SOURCES.pop("halved")


def _check(candidates, proposal):
    n = candidates.shape[-3]
    expect = np.stack([proposal] + [proposal / (k + 2) for k in range(n - 1)])
    np.testing.assert_allclose(candidates, expect, atol=1e-6)


def test_a_registered_source_runs_through_the_policy_and_both_wrappers(toy_source):
    cfg = RefinerConfig(source=toy_source, num_candidates=4, seed=0)
    assert not cfg.needs_sampler and get_source(toy_source).draw is halved
    env = gym.make(ENV, image_size=IMG)
    obs, info = env.reset(seed=0)
    env.close()
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT), cfg,
                                   instruction=info["instruction"])
    policy.predict_chunk(obs)
    d = policy.last_diagnostics
    _check(policy.last_refine.candidates[0].numpy(), d["proposal"][0])
    chunk = np.clip(np.random.default_rng(0).normal(0, 0.3, (16, 11)), -1, 1).astype(np.float32)
    single = DTRefineWrapper(ChunkedActionWrapper(gym.make(ENV, obs_mode="state"), 16, 8),
                             AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk", config=cfg)
    single.reset(seed=0)
    single.step(chunk)
    _check(single.context.refiner.candidates(torch.as_tensor(chunk)[None])[0].numpy(), chunk)
    venv = vwrap.DTRefineWrapper(gym.vector.SyncVectorEnv(
        [lambda: ChunkedActionWrapper(gym.make(ENV, obs_mode="state"), 16, 8)] * 2),
        AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk", config=cfg)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.stack([chunk, -chunk]))
    assert info["dt_refine"]["scores"].shape == (2, 4)
    single.close()
    venv.close()


def test_a_registered_source_is_a_dt_gym_eval_flag(toy_source, tmp_path, capsys):
    out = tmp_path / "eval"
    code = main(["eval", "--env", "dt_gym/ArxLift-CloseDrawer-v0", "--variants", "dt", "--episodes", "1",
                 "--source", toy_source, "--num-candidates", "3", "--env-kwargs", '{"max_episode_steps": 16}',
                 "--out", str(out)])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["refiner"]["source"] == toy_source and results["results"][0]["episodes"] == 1


def test_unknown_sources_and_bad_registrations_are_refused():
    with pytest.raises(ValueError, match=r"unknown candidate source 'nope'.*register_source"):
        RefinerConfig(source="nope")
    with pytest.raises(ValueError, match="identifier"):
        register_source("no spaces", halved)
    with pytest.raises(ValueError, match="needs rounds"):
        register_source("bad", halved, refit=lambda *a: None)
    register_source("wild", lambda req: req.actions[:, None].expand(-1, req.n, -1, -1) * 5)
    try:
        from dt_gym.refine import TrajectoryRefiner

        ref = TrajectoryRefiner(AnalyticalFKModel(embodiment=ARX_LIFT), RefinerConfig(source="wild", num_candidates=3))
        with pytest.raises(ValueError, match="candidate source 'wild' returned actions outside the action bounds"):
            ref.refine({"state": torch.zeros(1, 25)}, torch.full((1, 16, 11), 0.5))
    finally:
        SOURCES.pop("wild")
