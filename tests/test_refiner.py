"""Search-predict-score refinement: AR(1) statistics, candidate set, scores, selection modes, bad input."""

import math

import pytest
import torch

from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.perturb import ar1_noise, make_candidates
from dt_gym.refine.refiner import unbatch_diagnostics
from dt_gym.refine.score import combined_score, smoothness, trajectory_agreement


class CumsumWorldModel:
    """Deterministic stand-in with the world-model interface: EE position = start + 0.02 * cumsum(a[:3])."""

    def __init__(self):
        self.encode_calls = 0
        self.rollout_shapes = []

    def encode(self, obs):
        self.encode_calls += 1
        return torch.as_tensor(obs["state"], dtype=torch.float32)[:, :3]  # (B, 3) start position

    def rollout(self, ctx, actions):
        self.rollout_shapes.append(tuple(actions.shape))
        pos = ctx[:, None, None] + 0.02 * torch.cumsum(actions[..., :3], dim=2)
        quat = torch.zeros(*pos.shape[:-1], 4)
        quat[..., 0] = 1.0
        return torch.cat([pos, quat], -1)


def test_ar1_noise_has_the_requested_marginal_std_and_correlation():
    e = ar1_noise((20000, 16, 2), sigma=0.05, rho=0.9, generator=torch.Generator().manual_seed(0))
    assert abs(float(e.std()) - 0.05) < 0.002
    for h in (0, 8, 15):
        assert abs(float(e[:, h].std()) - 0.05) < 0.003
    corr = torch.corrcoef(torch.stack([e[:, 4, 0], e[:, 5, 0]]))[0, 1]
    assert abs(float(corr) - 0.9) < 0.02
    with pytest.raises(ValueError, match="rho"):
        ar1_noise((2, 3, 4), 0.05, 1.0)


def test_candidates_keep_the_proposal_first_and_respect_bounds():
    a = torch.full((2, 16, 11), 0.99)
    c = make_candidates(a, 30, 0.05, 0.9, -torch.ones(11), torch.ones(11), torch.Generator().manual_seed(1))
    assert c.shape == (2, 30, 16, 11)
    assert torch.equal(c[:, 0], a)
    assert float(c.max()) <= 1.0 and float(c.min()) >= -1.0
    assert not torch.equal(c[:, 1], c[:, 2])


def test_scores_follow_their_formulas():
    plan = torch.zeros(1, 4, 7)
    plan[..., 3] = 1.0
    pred = plan[:, None].repeat(1, 2, 1, 1)
    pred[0, 1, :, 0] = 0.03  # 3 cm off at every step
    half = math.cos(0.25)
    pred[0, 1, :, 3:] = torch.tensor([half, 0.0, 0.0, math.sin(0.25)])  # 0.5 rad about z
    s = trajectory_agreement(pred, plan, rot_weight=0.1)
    assert torch.allclose(s, torch.tensor([[0.0, -(0.03 + 0.05)]]), atol=1e-6)
    cand = torch.zeros(1, 1, 3, 2)
    cand[0, 0, 1] = 1.0
    prev = torch.tensor([[2.0, 0.0]])
    # jumps: (1,1)^2*2 = 2 and (1,1)^2 ... -> [||a1-a0||^2 + ||a2-a1||^2 + ||a0-prev||^2] / H = (2 + 2 + 4) / 3
    assert torch.allclose(smoothness(cand, prev), torch.tensor([[-8.0 / 3]]))
    assert torch.allclose(combined_score(torch.tensor(-1.0), torch.tensor(-10.0)), torch.tensor(-0.5 - 0.005))


def make_problem(B=3, H=16, A=11, seed=0):
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(B, H, A, generator=g) * 1.2 - 0.6
    wm = CumsumWorldModel()
    obs = {"state": torch.rand(B, 25, generator=g)}
    plan = wm.rollout(wm.encode(obs), target[:, None])[:, 0]
    wm.encode_calls, wm.rollout_shapes = 0, []
    proposal = (target + 0.08).clamp(-1, 1)  # a biased proposal: perturbations can do better
    return wm, obs, plan, proposal


def test_world_model_selection_improves_agreement_with_one_batched_call():
    wm, obs, plan, proposal = make_problem()
    ref = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=30, seed=0))
    res = ref.refine(obs, proposal, plan)
    assert wm.encode_calls == 1 and wm.rollout_shapes == [(3, 30, 16, 11)]
    assert res.scores.shape == (3, 30) and res.predicted.shape == (3, 30, 16, 7)
    chosen = res.scores[torch.arange(3), res.index]
    assert torch.all(chosen >= res.scores[:, 0])
    assert torch.all(res.s_traj[torch.arange(3), res.index] > res.s_traj[:, 0])  # strictly better here
    assert torch.equal(res.actions, res.candidates[torch.arange(3), res.index])
    d = unbatch_diagnostics(res.diagnostics(), 1)
    assert d["gain"] >= 0 and d["scores"].shape == (30,)
    # deterministic given the seed
    again = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=30, seed=0)).refine(obs, proposal, plan)
    assert torch.equal(again.actions, res.actions)


def test_batched_refinement_matches_per_env_candidates():
    wm, obs, plan, proposal = make_problem(B=4)
    res = TrajectoryRefiner(wm, RefinerConfig.paper(seed=3)).refine(obs, proposal, plan)
    for i in range(4):
        pred_i = wm.rollout(wm.encode({"state": obs["state"][i:i + 1]}), res.candidates[i:i + 1])
        assert torch.allclose(pred_i, res.predicted[i:i + 1], atol=1e-6)


def test_baseline_selections():
    wm, obs, plan, proposal = make_problem()
    orig = TrajectoryRefiner(None, RefinerConfig.paper(selection="original")).refine(obs, proposal)
    assert torch.equal(orig.actions, proposal) and orig.index.tolist() == [0, 0, 0]
    rnd = TrajectoryRefiner(None, RefinerConfig.paper(selection="random", seed=2)).refine(obs, proposal)
    assert all(1 <= i < 30 for i in rnd.index.tolist())
    oracle_calls = []

    def oracle(cand):
        oracle_calls.append(cand.shape)
        return wm.rollout(wm.encode(obs), cand)

    orc = TrajectoryRefiner(None, RefinerConfig.paper(selection="oracle", seed=0)).refine(obs, proposal, plan,
                                                                                        oracle=oracle)
    assert oracle_calls == [(3, 30, 16, 11)]
    assert torch.all(orc.s_traj[torch.arange(3), orc.index] >= orc.s_traj[:, 0])
    with pytest.raises(ValueError, match="oracle callable"):
        TrajectoryRefiner(None, RefinerConfig.paper(selection="oracle")).refine(obs, proposal, plan)


def test_single_candidate_is_the_identity():
    wm, obs, plan, proposal = make_problem()
    res = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=1)).refine(obs, proposal, plan)
    assert torch.equal(res.actions, proposal) and wm.encode_calls == 0


def test_bad_input_is_rejected_before_the_world_model_runs():
    wm, obs, plan, proposal = make_problem()
    ref = TrajectoryRefiner(wm, RefinerConfig.paper())
    with pytest.raises(ValueError, match=r"\(B, H, A\)"):
        ref.refine(obs, proposal[0], plan)
    bad = proposal.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        ref.refine(obs, bad, plan)
    with pytest.raises(ValueError, match="outside the action bounds"):
        ref.refine(obs, proposal * 3, plan)
    with pytest.raises(ValueError, match=r"\(B, H, 7\)"):
        ref.refine(obs, proposal, plan[:, :8])
    far = plan.clone()
    far[..., 3:] *= 2.0
    with pytest.raises(ValueError, match="unit norm"):
        ref.refine(obs, proposal, far)
    near = plan.clone()
    near[..., 3:] *= 1.05  # small drift is normalized, as documented
    ref.refine(obs, proposal, near)
    with pytest.raises(ValueError, match="needs a planned trajectory"):
        ref.refine(obs, proposal, None)
    assert wm.encode_calls == 1
    with pytest.raises(ValueError, match="selection"):
        RefinerConfig(selection="best")


def test_selection_is_split_into_a_predictor_and_a_rule_and_the_old_names_still_work():
    from dt_gym.refine.config import PREDICTORS

    assert PREDICTORS == ("world_model", "oracle", "none")
    pairs = {"world_model": ("world_model", "argmax"), "oracle": ("oracle", "argmax"),
             "original": ("none", "argmax"), "random": ("none", "random")}
    for name, (predictor, rule) in pairs.items():
        cfg = RefinerConfig(selection=name, num_candidates=4)
        assert (cfg.predictor, cfg.rule, cfg.selection) == (predictor, rule, name)
        legacy = {k: v for k, v in cfg.to_dict().items() if k not in ("predictor", "rule")}
        assert RefinerConfig.from_dict({**legacy, "selection": name}) == cfg  # a config saved before the split
    assert "selection" not in RefinerConfig().to_dict()
    margin = RefinerConfig(rule="margin", margin=0.01)
    assert margin.replace(selection="oracle").rule == "margin"  # the old axis leaves the acceptance rule alone
    assert RefinerConfig(selection="random").replace(selection="world_model").rule == "argmax"
    with pytest.raises(ValueError, match="rule='random' picks without predictions"):
        RefinerConfig(rule="random")  # the default predictor would run for nothing
    with pytest.raises(ValueError, match="predictor must be one of"):
        RefinerConfig(predictor="simulator")
    with pytest.raises(ValueError, match="selection must be one of"):
        RefinerConfig(selection="best")
