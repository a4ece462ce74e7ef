"""The same-state verifier: the ranking losses order a constructed set whose right order is known, training on
label cells learns a rule that decides success, and its score composes through RefinerConfig and both wrappers."""

import numpy as np
import pytest
import torch

from dt_gym.models.world_models.verifier import (
    VerifierEnsemble,
    VerifierHead,
    pairwise_accuracy,
    ranking_loss,
    top1_success,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _constructed(D=256, N=8, F=6, seed=0):
    """Decisions whose candidates succeed with a probability set by their feature 0 (the right order is known)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(D, N, F, generator=g)
    p = torch.sigmoid(3 * x[..., 0])
    return x, (p > 0.5).float() * 0.9 + 0.05  # two levels: pairs differ by 0.85


@pytest.mark.parametrize("kind", ["listwise", "pairwise"])
def test_the_ranking_losses_learn_an_order_that_is_known(kind):
    torch.manual_seed(0)
    x, p = _constructed()
    head = VerifierHead(x.shape[-1], width=32, depth=2, dropout=0.0)
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    target = p / p.sum(1, keepdim=True)
    floor = float(-(target * target.log()).sum(1).mean()) if kind == "listwise" else 0.0  # the loss's minimum
    first = float(ranking_loss(head(x), p, kind))
    for _ in range(300):
        loss = ranking_loss(head(x), p, kind)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) - floor < 0.5 * (first - floor)
    xv, pv = _constructed(seed=1)
    with torch.no_grad():
        acc, pairs = pairwise_accuracy(head(xv), pv)
        assert pairs > 100 and acc > 0.9
        assert top1_success(head(xv), pv) > 0.8 > 0.2 > top1_success(-head(xv), pv)  # a random pick: 0.5


def test_decisions_without_a_ranking_signal_are_skipped_and_bad_input_refused():
    logits = torch.randn(3, 4, requires_grad=True)
    flat = torch.full((3, 4), 0.5)
    assert float(ranking_loss(logits, flat)) == 0 and float(ranking_loss(logits, flat, "pairwise")) == 0
    assert np.isnan(pairwise_accuracy(logits.detach(), flat)[0])
    with pytest.raises(ValueError, match="same"):
        ranking_loss(logits, torch.zeros(3, 5))
    with pytest.raises(ValueError, match="kind"):
        ranking_loss(logits, flat, "pointwise")


def _fake_store(path, seed, decisions=40, N=8):
    """Label cells of the real protocol's layout, whose outcome is decided by the sign of a candidate's first
    lift command (channel 3): a rule the verifier can learn from the chunk alone."""
    from dt_gym.experiments.cell_store import CellStore

    rng = np.random.default_rng(seed)
    store = CellStore(path, {"task": "fake", "seed": seed})
    for e in range(3):
        cand = rng.uniform(-0.5, 0.5, (decisions, N, 16, 11)).astype(np.float32)
        good = cand[:, :, :4, 3].mean(-1) > 0
        outcomes = np.repeat(good[..., None], 3, -1) & (rng.random((decisions, N, 3)) < 0.9)
        arrays = {"candidates": cand, "outcomes": outcomes, "t": np.zeros(decisions, np.int32),
                  "predicted": rng.normal(0, 0.05, (decisions, N, 16, 7)).astype(np.float32),
                  "state": rng.normal(0, 0.1, (decisions, 25)).astype(np.float32),
                  "obs_head_rgb": rng.integers(0, 255, (decisions, 64, 64, 3), dtype=np.uint8),
                  "obs_wrist_rgb": rng.integers(0, 255, (decisions, 64, 64, 3), dtype=np.uint8)}
        store.put(str(e), {"seed": e, "decisions": []}, arrays)
    return path


def test_train_verifier_learns_from_label_cells_and_is_tied_to_its_world_model(tmp_path):
    from dt_gym.assets import shipped_bundle
    from dt_gym.experiments.train_verifier import VerifierTrainConfig, train_verifier
    from dt_gym.models.world_models.verifier import load_verifier

    wm = shipped_bundle() / "world_model"
    train = _fake_store(tmp_path / "train", 0)
    val = _fake_store(tmp_path / "val", 1)
    s = train_verifier(wm, [train], tmp_path / "v", [val], VerifierTrainConfig(steps=300, width=64), progress=False)
    m = s["metrics"]["val"]
    assert m["pairwise_accuracy"] > 0.8 and m["top1"] > m["random"] + 0.2
    assert m["pairwise_accuracy"] == pytest.approx(s["metrics"]["val"]["pairwise_accuracy"])
    assert len(s["metrics"]["select"]) == 3 and s["w_verifier_matched"] > 0  # three members, each its own split
    head = load_verifier(tmp_path / "v", wm)
    assert isinstance(head, VerifierEnsemble) and len(head.members) == 3
    other = tmp_path / "other_wm"
    other.mkdir()
    (other / "model.safetensors").write_bytes(b"another model")
    with pytest.raises(ValueError, match="reads the world model"):
        load_verifier(tmp_path / "v", other)


def test_the_verifier_score_runs_through_refiner_config_the_policy_and_both_wrappers(tmp_path):
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.assets import shipped_bundle
    from dt_gym.models.world_models import load_world_model
    from dt_gym.models.world_models.verifier import save_verifier, world_model_digest
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig
    from dt_gym.refine.refiner import attach_verifier
    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
    from dt_gym.wrappers import vector as vwrap

    shipped = shipped_bundle()
    wm = load_world_model(shipped / "world_model").eval()
    cfg = RefinerConfig.without_sampler(num_candidates=4, w_consensus=0.0, w_verifier=1.0)
    with pytest.raises(ValueError, match="needs a verifier attached"):
        env = DTRefineWrapper(ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=64), 16, 8),
                              wm, planner="fk", config=cfg)
        env.reset(seed=0)
        env.step(np.zeros((16, 11), np.float32))
    in_dim = wm.config.width + 16 * (11 + 7)
    torch.manual_seed(0)
    head = VerifierHead(in_dim, width=16)
    attach_verifier(wm, head)
    env = DTRefineWrapper(ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=64), 16, 8), wm,
                          planner="fk", config=cfg)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros((16, 11), np.float32))
    d = info["dt_refine"]
    assert d["s_verifier"].shape == (4,) and d["index"] == int(np.argmax(d["scores"]))
    np.testing.assert_allclose(d["scores"], d["s_verifier"] + 0.0 * d["s_smooth"], atol=1e-6)
    venv = vwrap.DTRefineWrapper(gym.vector.SyncVectorEnv(
        [lambda: ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=64), 16, 8)] * 2), wm,
        planner="fk", config=cfg)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.zeros((2, 16, 11), np.float32))
    assert info["dt_refine"]["s_verifier"].shape == (2, 4)
    env.close()
    venv.close()
    # a bundle with a verifier component: the score_verifier variant attaches it to its world model
    bundle = tmp_path / "bundle"
    for comp in ("policy_traj", "world_model"):
        (bundle / comp).parent.mkdir(parents=True, exist_ok=True)
        (bundle / comp).symlink_to(shipped / comp)
    with pytest.raises(TypeError, match="VerifierEnsemble"):
        save_verifier(head, bundle / "verifier", {})
    save_verifier(VerifierEnsemble([head]), bundle / "verifier",
                  {"in_dim": in_dim, "width": 16, "depth": 2, "dropout": 0.1, "world_model": "shipped",
                   "world_model_digest": world_model_digest(shipped / "world_model")})
    policy = DreamTrajectoryPolicy.from_bundle(bundle, "score_verifier")
    assert policy.refiner_config.w_verifier == 1.0 and policy.world_model.verifier is not None
    obs, info = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=64).reset(seed=0)
    policy.predict_chunk(obs, instruction=info["instruction"])
    assert policy.last_diagnostics["s_verifier"].shape == (1, 8)


def test_the_ensemble_score_is_in_within_decision_standard_deviations_and_reloads_exactly(tmp_path):
    from dt_gym.models.world_models.verifier import load_verifier, save_verifier, standardize

    torch.manual_seed(0)
    members = [VerifierHead(6, width=8), VerifierHead(6, width=8)]
    with torch.no_grad():  # a member with a 100x logit scale must not outvote the other
        members[1].net[-1][-1].weight.mul_(100)
    ens = VerifierEnsemble(members).eval()
    x = torch.randn(5, 7, 6)
    with torch.no_grad():
        s = ens(x)
        expect = (standardize(members[0](x)) + standardize(members[1](x))) / 2
    torch.testing.assert_close(s, expect)
    z = standardize(members[0](x).detach())
    torch.testing.assert_close(z.mean(1), torch.zeros(5), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(1, unbiased=False), torch.ones(5), atol=1e-5, rtol=0)
    assert torch.equal(standardize(torch.ones(2, 4)), torch.zeros(2, 4))  # no signal: zeros, not NaN
    save_verifier(ens, tmp_path / "v", {"in_dim": 6, "width": 8, "depth": 2, "dropout": 0.1, "world_model": "x",
                                        "world_model_digest": "0"})
    with torch.no_grad():
        torch.testing.assert_close(load_verifier(tmp_path / "v")(x), s)
    with pytest.raises(ValueError, match="at least one member"):
        VerifierEnsemble([])
