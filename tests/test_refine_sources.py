"""dt_gym's refinement options, each tested for what it computes: candidate sources (masked / scaled
perturbations, policy samples, re-noising, CEM), scores (consensus medoid, coherence), acceptance rules (margin,
softmax) and non-finite predictions."""

import pytest
import torch

from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.perturb import make_candidates
from dt_gym.refine.sampler import CallableSampler
from dt_gym.refine.score import coherence, consensus
from dt_gym.refine.select import select


class CumsumWorldModel:
    """EE position = start + 0.02 * cumsum(a[:3]); identity orientation."""

    def encode(self, obs):
        return torch.as_tensor(obs["state"], dtype=torch.float32)[:, :3]

    def rollout(self, ctx, actions):
        pos = ctx[:, None, None] + 0.02 * torch.cumsum(actions[..., :3], dim=2)
        quat = torch.zeros(*pos.shape[:-1], 4)
        quat[..., 0] = 1.0
        return torch.cat([pos, quat], -1)


class FixedSampler:
    """Returns the given extra chunks (B, n, H, A), and renoise() pulls them toward the proposal."""

    def __init__(self, extra):
        self.extra, self.calls = extra, []

    def sample(self, n):
        self.calls.append(("sample", n))
        return self.extra[:, :n], None

    def renoise(self, actions, plan, n, time):
        self.calls.append(("renoise", n, time))
        return (time * self.extra[:, :n] + (1 - time) * actions[:, None]), None


def problem(B=2, H=16, A=11, seed=0):
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(B, H, A, generator=g) * 1.2 - 0.6
    wm = CumsumWorldModel()
    obs = {"state": torch.rand(B, 25, generator=g)}
    plan = wm.rollout(wm.encode(obs), target[:, None])[:, 0]
    return wm, obs, plan, (target + 0.08).clamp(-1, 1), target


def test_consensus_scores_the_medoid_of_a_constructed_set_highest():
    base = torch.zeros(1, 5, 5, 7)
    base[..., 3] = 1.0
    for i, x in enumerate([-0.30, 0.0, 0.01, 0.02, 0.30]):  # three close trajectories between two outliers
        base[0, i, :, 0] = x
    s = consensus(base, rot_weight=0.1)
    assert s.shape == (1, 5) and int(s.argmax()) == 2  # the middle of the three close ones
    assert torch.allclose(s[0, 2], torch.tensor(-(0.31 + 0.01 + 0.01 + 0.29) / 4), atol=1e-6)
    assert int(s.argmin()) in (0, 4)


def test_coherence_against_a_known_remainder():
    cand = torch.zeros(1, 2, 4, 2)
    cand[0, 1, :2] = 1.0  # candidate 1 departs from the remainder by 1 in both channels on its first two steps
    rem = torch.zeros(1, 2, 2)
    s = coherence(cand, rem)
    assert torch.allclose(s, torch.tensor([[0.0, -2.0]]))  # mean over the 2 remainder steps of ||.||^2 = 2
    mask = torch.tensor([[True, False]])
    cand[0, 1, 1] = 5.0  # only step 0 counts
    assert torch.allclose(coherence(cand, rem, mask), torch.tensor([[0.0, -2.0]]))
    assert torch.equal(coherence(cand, None), torch.zeros(1, 2))


def test_margin_keeps_the_proposal_unless_the_winner_clears_it():
    scores = torch.tensor([[-0.010, -0.008, -0.009], [-0.030, -0.005, -0.020]])
    assert select(scores, "argmax").tolist() == [1, 1]
    assert select(scores, "margin", margin=0.005).tolist() == [0, 1]  # 2 mm gain < 5 mm; 25 mm gain > 5 mm
    g = torch.Generator().manual_seed(0)
    draws = torch.stack([select(scores[1:], "softmax", temperature=0.005, generator=g) for _ in range(400)])
    freq = torch.bincount(draws.flatten(), minlength=3).float() / 400
    expected = torch.softmax(scores[1] / 0.005, 0)
    assert torch.allclose(freq, expected, atol=0.06) and int(freq.argmax()) == 1
    nan = torch.tensor([[float("nan"), -1.0], [float("nan"), float("nan")]])
    assert select(nan, "argmax").tolist() == [1, 0]


def test_perturbations_respect_the_channel_mask_and_the_sample_spread():
    a = torch.zeros(1, 16, 11)
    c = make_candidates(a, 8, 0.1, 0.9, -torch.ones(11), torch.ones(11), torch.Generator().manual_seed(0),
                        dims=tuple(range(10)))
    assert torch.equal(c[..., 10], torch.zeros(1, 8, 16)) and float(c[:, 1:, :, :10].abs().max()) > 0
    scale = torch.zeros(1, 16, 11)
    scale[:, :, 3] = 1.0  # only channel 3 varies in the policy's samples: only it is perturbed
    c = make_candidates(a, 8, 0.1, 0.9, -torch.ones(11), torch.ones(11), torch.Generator().manual_seed(0),
                        scale=scale)
    moved = c[:, 1:].abs().amax(dim=(0, 1, 2)) > 0
    assert moved.tolist() == [i == 3 for i in range(11)]


def test_policy_and_renoise_sources_draw_from_the_sampler():
    wm, obs, plan, proposal, target = problem()
    extra = torch.stack([target + 0.01 * k for k in range(1, 8)], 1).clamp(-1, 1)  # (B, 7, H, A)
    sampler = FixedSampler(extra)
    res = TrajectoryRefiner(wm, RefinerConfig.paper(source="policy", num_candidates=8, seed=0)).refine(
        obs, proposal, plan, sampler=sampler)
    assert sampler.calls == [("sample", 7)] and torch.equal(res.candidates[:, 1:], extra)
    assert res.index.tolist() == [1, 1]  # target + 0.01 tracks the plan best
    sampler.calls.clear()
    res = TrajectoryRefiner(wm, RefinerConfig.paper(source="renoise", num_candidates=8, renoise_time=0.25)).refine(
        obs, proposal, plan, sampler=sampler)
    assert sampler.calls == [("renoise", 7, 0.25)]
    assert torch.allclose(res.candidates[:, 1:], 0.25 * extra + 0.75 * proposal[:, None])
    with pytest.raises(ValueError, match="sampler"):
        TrajectoryRefiner(wm, RefinerConfig(source="policy")).refine(obs, proposal, plan)


def test_callable_sampler_adapts_a_foreign_policy():
    chunks = torch.zeros(3, 16, 11)
    s = CallableSampler(lambda obs, n: chunks[:n] + obs["k"], [{"k": 0.1}, {"k": 0.2}])
    a, plans = s.sample(3)
    assert a.shape == (2, 3, 16, 11) and plans is None and torch.allclose(a[1], torch.full((3, 16, 11), 0.2))
    with pytest.raises(ValueError, match=r"\(2, H, A\)"):
        CallableSampler(lambda obs, n: chunks, [{}]).sample(2)


def test_cem_moves_toward_a_better_score_inside_the_trust_region():
    wm, obs, plan, proposal, target = problem()
    perturb = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=16, seed=0)).refine(obs, proposal, plan)
    cem = TrajectoryRefiner(wm, RefinerConfig.paper(source="cem", num_candidates=16, cem_iterations=4, cem_elites=4,
                                              trust_region=0.1, seed=0)).refine(obs, proposal, plan)
    best = lambda r: r.s_traj[torch.arange(2), r.index]  # noqa: E731
    assert torch.all(best(cem) > best(perturb))
    assert float((cem.candidates - proposal[:, None]).abs().max()) <= 0.1 + 1e-6


def test_nonfinite_predictions_raise_or_fall_back_to_the_proposal():
    wm, obs, plan, proposal, _ = problem()

    class NaNModel(CumsumWorldModel):
        def rollout(self, ctx, actions):
            out = super().rollout(ctx, actions)
            out[0, 3] = float("nan")  # env 0, candidate 3
            return out

    with pytest.raises(ValueError, match="NaN/inf for 1 of 60 candidates"):
        TrajectoryRefiner(NaNModel(), RefinerConfig.paper()).refine(obs, proposal, plan)
    ref = TrajectoryRefiner(NaNModel(), RefinerConfig.paper(nonfinite="fallback"))
    with pytest.warns(RuntimeWarning, match="execute their proposal"):
        res = ref.refine(obs, proposal, plan)
    assert res.index[0] == 0 and res.index[1] > 0 and res.nonfinite.tolist() == [1, 0]
    assert ref.nonfinite_count == 1
    assert res.diagnostics()["nonfinite"].tolist() == [1, 0]
