"""Kinematic-prior world models: they predict the deviation from the chunk's open-loop FK rollout."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models import ARCHS, build_world_model, compute_world_model_stats, load_world_model
from dt_gym.models.world_models.fk import AnalyticalFKModel

_spec = importlib.util.spec_from_file_location("twm", Path(__file__).with_name("test_world_model.py"))
twm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(twm)


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data():
    d = twm.synthetic_windows(n=12)
    # realistic joint values (the synthetic windows draw them from N(0, 1)), so FK moves the EE plausibly
    fk = AnalyticalFKModel(embodiment=ARX_LIFT)
    d["state"][:, 0] = 0.2
    d["state"][:, 1:7] = [0.0, 1.2, 1.0, -0.3, 0.0, 0.0]
    d["state"][:, list(ARX_LIFT.ee_state)] = fk.ee_from_state(d["state"])
    ctx = fk.encode({"state": torch.as_tensor(d["state"])})
    d["prior"] = fk.rollout(ctx, torch.as_tensor(d["actions"])[:, None])[:, 0].numpy()
    return d


@pytest.fixture(scope="module")
def stats(data):
    return compute_world_model_stats(ARX_LIFT, data["state"], data["actions"], data["trajectory"], prior=data["prior"])


def make(arch, stats, seed=0):
    torch.manual_seed(seed)
    return build_world_model(twm.tiny_config(arch, kinematic_prior=True), stats).eval()


def test_stats_describe_the_deviation_and_the_prior(stats):
    assert set(stats) == {"state", "actions", "trajectory", "prior"}
    with pytest.raises(ValueError, match="prior"):
        build_world_model(twm.tiny_config("gru", kinematic_prior=True), {k: v for k, v in stats.items()
                                                                          if k != "prior"})


def test_zero_deviation_reproduces_the_fk_rollout_exactly(data, stats):
    model = make("gru", stats)
    zero_stats = {**stats, "trajectory": {"mean": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                                          "std": stats["trajectory"]["std"]}}
    model.normalizer.load_state_dict(type(model.normalizer)(zero_stats).state_dict())
    last = model.head[-1][-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    obs = twm.obs_of(data, 4)
    pred = model.predict(obs, torch.as_tensor(data["actions"][:4]))
    fk = torch.as_tensor(data["prior"][:4], dtype=torch.float32)
    assert torch.allclose(pred[..., :3], fk[..., :3], atol=1e-5)
    dots = (pred[..., 3:] * fk[..., 3:]).sum(-1).abs()
    assert torch.allclose(dots, torch.ones_like(dots), atol=1e-5)


@pytest.mark.parametrize("arch", ARCHS)
def test_batched_candidates_equal_a_loop_and_loss_is_finite(arch, data, stats):
    model = make(arch, stats)
    obs = twm.obs_of(data, 2)
    cand = torch.as_tensor(np.stack([data["actions"][:2], data["actions"][2:4][:, ::-1].copy()], 1))
    ctx = model.encode(obs)
    batched = model.rollout(ctx, cand)
    for n in range(2):
        single = model.rollout(ctx, cand[:, n:n + 1])
        assert torch.allclose(batched[:, n:n + 1], single, atol=1e-5)
    batch = {**{k: torch.as_tensor(v[:6]) for k, v in data.items() if k != "prior"}}
    loss = model.train().compute_loss(batch)["loss"]
    assert torch.isfinite(loss)
    loss.backward()


def test_prior_checkpoint_round_trip(tmp_path, data, stats):
    model = make("gru", stats)
    model.save_pretrained(tmp_path / "wm")
    back = load_world_model(tmp_path / "wm", embodiment=ARX_LIFT)
    assert back.config.kinematic_prior and back.kinematics is not None
    obs, a = twm.obs_of(data, 3), torch.as_tensor(data["actions"][:3])
    assert torch.allclose(model.predict(obs, a), back.predict(obs, a), atol=1e-6)


def test_prior_model_learns_the_deviation_faster_than_it_learns_kinematics(data, stats):
    """On windows whose motion is FK plus a constant offset, the prior model only has to learn the offset."""
    torch.manual_seed(0)
    d = {k: torch.as_tensor(v) for k, v in data.items()}
    traj = d["prior"].clone().float()
    traj[..., :3] += torch.linspace(0, 0.03, 16)[:, None]  # a lag-like growing deviation
    st = compute_world_model_stats(ARX_LIFT, data["state"], data["actions"], traj.numpy(), prior=data["prior"])
    model = build_world_model(twm.tiny_config("gru", kinematic_prior=True), st).train()
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    batch = {"head_rgb": d["head_rgb"], "wrist_rgb": d["wrist_rgb"], "state": d["state"], "actions": d["actions"],
             "trajectory": traj}
    for _ in range(60):
        loss = model.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    pred = model.eval().predict({k: batch[k] for k in ("head_rgb", "wrist_rgb", "state")}, batch["actions"])
    err = (pred[..., :3] - traj[..., :3]).norm(dim=-1).mean()
    fk_err = (d["prior"][..., :3] - traj[..., :3]).norm(dim=-1).mean()
    assert err < 0.3 * fk_err
