"""The reference-policy score: S_reference orders candidates by their distance to a reference chunk, the refiner
picks the closest, and it composes through RefinerConfig, the policy, both wrappers and the named configs (with
the shipped modular camera policy as the reference)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import dt_gym  # noqa: F401  (registers the ids)
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.refiner import attach_reference
from dt_gym.refine.score import reference_agreement

pytestmark = pytest.mark.usefixtures("one_thread")


def test_reference_agreement_is_minus_the_mean_squared_difference_and_refuses_bad_references():
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(2, 16, 11, generator=g) * 2 - 1
    scale = torch.tensor([0.0, 0.1, 0.2, 0.4])
    noise = torch.randn(2, 4, 16, 11, generator=g)
    cand = ref[:, None] + scale[None, :, None, None] * noise
    s = reference_agreement(cand, ref)
    assert s.shape == (2, 4)
    np.testing.assert_allclose(s.numpy(), -((cand - ref[:, None]) ** 2).mean((-1, -2)).numpy(), rtol=1e-6)
    assert s[:, 0].eq(0).all() and (s[:, 1:] < s[:, :-1]).all()  # farther from the reference: lower
    # steps > 0: only the first steps count (a difference after them changes nothing)
    later = cand.clone()
    later[:, :, 4:] += 5.0
    torch.testing.assert_close(reference_agreement(later, ref, steps=4), reference_agreement(cand, ref, steps=4))
    with pytest.raises(ValueError, match=r"must be \(B, H, A\) = \(2, 16, 11\)"):
        reference_agreement(cand, ref[:, :8])
    with pytest.raises(ValueError, match="NaN or inf"):
        reference_agreement(cand, torch.full_like(ref, float("nan")))


def _state_obs(seed=0):
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
    obs, _ = env.reset(seed=seed)
    env.close()
    return {"state": torch.as_tensor(obs["state"])[None]}


def test_the_refiner_picks_the_candidate_closest_to_the_attached_reference():
    from dt_gym.embodiment import ARX_LIFT
    from dt_gym.models.world_models.fk import AnalyticalFKModel

    wm = AnalyticalFKModel(embodiment=ARX_LIFT)
    cfg = RefinerConfig.without_sampler(num_candidates=4, w_consensus=0.0, w_reference=1.0)
    refiner = TrajectoryRefiner(wm, cfg)
    g = torch.Generator().manual_seed(1)
    cand = (torch.rand(1, 4, 16, 11, generator=g) * 1.6 - 0.8)
    seen = []

    def reference(obs):
        seen.append(sorted(obs))
        return cand[:, 2].numpy()  # the reference would do candidate 2

    with pytest.raises(ValueError, match="needs a reference policy attached"):
        refiner.refine(_state_obs(), cand[:, 0], candidates=cand)
    attach_reference(refiner, reference)
    res = refiner.refine(_state_obs(), cand[:, 0], candidates=cand)
    assert int(res.index[0]) == 2 and float(res.s_reference[0, 2]) == 0.0 and seen == [["state"]]
    torch.testing.assert_close(res.scores, res.s_reference + (1 - cfg.lam) * cfg.eta * res.s_smooth)
    # the reference moves: the pick follows it
    attach_reference(refiner, lambda obs: cand[:, 3].numpy())
    assert int(refiner.refine(_state_obs(), cand[:, 0], candidates=cand).index[0]) == 3
    with pytest.raises(TypeError, match="callable"):
        attach_reference(refiner, "modular")
    with pytest.raises(ValueError, match="w_reference must be"):
        RefinerConfig(w_reference=-1.0)


def test_the_reference_score_runs_through_both_wrappers():
    from dt_gym.assets import shipped_bundle
    from dt_gym.models.world_models import load_world_model
    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
    from dt_gym.wrappers import vector as vwrap

    wm = load_world_model(shipped_bundle() / "world_model").eval()
    cfg = RefinerConfig.without_sampler(num_candidates=4, w_consensus=0.0, w_reference=1.0)

    def make():
        return ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=64), 16, 8)

    with pytest.raises(ValueError, match="pass reference="):
        DTRefineWrapper(make(), wm, planner="fk", config=cfg)
    batches = []

    def reference(obs):  # a reference that wants +0.05 on every channel: the perturbation most like it wins
        batches.append(len(obs["state"]))
        return np.full((len(obs["state"]), 16, 11), 0.05, np.float32)

    env = DTRefineWrapper(make(), wm, planner="fk", config=cfg, reference=reference)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros((16, 11), np.float32))
    d = info["dt_refine"]
    assert d["s_reference"].shape == (4,) and d["index"] == int(np.argmax(d["s_reference"])) and batches == [1]
    np.testing.assert_allclose(d["s_reference"][0], -0.05 ** 2, rtol=1e-5)  # the zero proposal's distance
    np.testing.assert_allclose(d["scores"], d["s_reference"] + cfg.eta * (1 - cfg.lam) * d["s_smooth"], atol=1e-7)
    env.close()
    venv = vwrap.DTRefineWrapper(gym.vector.SyncVectorEnv([make] * 2), wm, planner="fk", config=cfg,
                                 reference=reference)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.zeros((2, 16, 11), np.float32))
    assert info["dt_refine"]["s_reference"].shape == (2, 4) and batches[-1] == 2
    venv.close()


def test_the_named_reference_config_runs_the_shipped_modular_policy_as_reference():
    from dt_gym.experiments.refiner_sweep import _policy
    from dt_gym.modular_policy import ModularCameraPolicy, reference_for_env
    from dt_gym.policy import DreamTrajectoryPolicy

    with pytest.raises(ValueError, match="pass reference="):
        DreamTrajectoryPolicy.from_bundle(None, policy="traj", refiner="policy16_reference")
    with pytest.raises(ValueError, match="no modular camera policy for 'dt_gym/FetchSetTable-OpenDrawer-v0'"):
        reference_for_env("dt_gym/FetchSetTable-OpenDrawer-v0")
    policy = _policy(None, "policy16_reference", "dt_gym/ArxLift-OpenDrawer-v0")
    assert policy.refiner.reference.task == "open_drawer" and policy.refiner_config.w_reference == 1.0
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=policy.config.image_size[0])
    obs, info = env.reset(seed=300000)
    env.close()
    policy.reset(seed=300000)
    chosen, _ = policy.predict_chunk(obs, instruction=info["instruction"])
    d = policy.last_diagnostics
    assert d["s_reference"].shape == (1, 16) and int(d["index"][0]) == int(np.argmax(d["s_reference"][0]))
    # the score is the distance to the modular policy's own chunk at this observation
    ref = ModularCameraPolicy.from_pretrained(task="open_drawer").predict_chunk(
        {k: np.asarray(v)[None] for k, v in obs.items()})
    np.testing.assert_allclose(d["s_reference"][0].max(), -((chosen - ref[0]) ** 2).mean(), rtol=1e-4, atol=1e-6)
