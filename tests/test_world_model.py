"""Trajectory world models: shapes, batching, normalization, quaternions, checkpoints, bad input, learning."""

import numpy as np
import pytest
import torch

from dt_gym import geometry as G
from dt_gym.checkpoint import CheckpointError
from dt_gym.embodiment import ARX_LIFT, FETCH, EmbodimentMismatchError
from dt_gym.models.encoders import ImageEncoderConfig
from dt_gym.models.world_models import (
    ARCHS,
    WorldModelConfig,
    build_world_model,
    compute_world_model_stats,
    load_world_model,
)
from dt_gym.models.world_models.gru import GRUWorldModel
from dt_gym.models.world_models.targets import target_to_trajectory, trajectory_to_target
from dt_gym.normalize import Normalizer

H, IMG = 16, 32


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_config(arch="gru", embodiment="arx_lift_analogue", **kw) -> WorldModelConfig:
    base = dict(arch=arch, embodiment=embodiment, horizon=H, image_size=IMG, width=32, depth=2, num_heads=2,
                state_hidden=32, diffusion_steps=3,
                image_encoder=ImageEncoderConfig(channels=(8, 16), out_dim=32, token_grid=2, num_keypoints=4))
    base.update(kw)
    return WorldModelConfig(**base)


def synthetic_windows(emb=ARX_LIFT, n=16, seed=0):
    """Windows whose trajectory is a deterministic function of state and actions (base-like integration)."""
    rng = np.random.default_rng(seed)
    S, A = emb.state_dim, emb.action_dim
    state = rng.normal(size=(n, S)).astype(np.float32)
    ee = np.concatenate([rng.uniform(-0.5, 0.5, (n, 3)), G.quat_normalize(rng.normal(size=(n, 4)))], -1)
    state[:, list(emb.ee_state)] = ee
    actions = rng.uniform(-1, 1, (n, H, A)).astype(np.float32)
    yaw = np.cumsum(0.1 * actions[..., 2], axis=1)
    pos = ee[:, None, :3] + np.cumsum(0.02 * actions[..., :3], axis=1)
    quat = G.quat_mul(G.quat_from_yaw(yaw), ee[:, None, 3:])
    traj = np.concatenate([pos, quat], -1).astype(np.float32)
    images = {k: rng.integers(0, 256, (n, IMG, IMG, 3), dtype=np.uint8) for k in ("head_rgb", "wrist_rgb")}
    return {"state": state, "actions": actions, "trajectory": traj, **images}


@pytest.fixture(scope="module")
def data():
    return synthetic_windows()


@pytest.fixture(scope="module")
def stats(data):
    return compute_world_model_stats(ARX_LIFT, data["state"], data["actions"], data["trajectory"])


def make(arch, stats, seed=0, **kw):
    torch.manual_seed(seed)
    return build_world_model(tiny_config(arch, **kw), stats).eval()


def obs_of(data, b):
    return {k: torch.as_tensor(data[k][:b]) for k in ("head_rgb", "wrist_rgb", "state")}


# ---------------------------------------------------------------------------------------------- shapes & batching
@pytest.mark.parametrize("arch", ARCHS)
def test_shapes_and_unit_quaternions(arch, data, stats):
    model = make(arch, stats)
    B, N = 3, 5
    ctx = model.encode(obs_of(data, B))
    assert ctx.vector.shape == (B, 32) and ctx.tokens.shape == (B, 2 * 4 + 1, 32) and ctx.ee_pose.shape == (B, 7)
    cand = torch.rand(B, N, H, ARX_LIFT.action_dim) * 2 - 1
    out = model.rollout(ctx, cand)
    assert out.shape == (B, N, H, 7) and out.dtype == torch.float32
    assert torch.allclose(out[..., 3:].norm(dim=-1), torch.ones(B, N, H), atol=1e-5)
    single = model.predict(obs_of(data, B), cand[:, 0])
    assert single.shape == (B, H, 7)
    torch.testing.assert_close(single, out[:, 0], atol=1e-5, rtol=1e-5)
    losses = model.train().compute_loss({k: torch.as_tensor(v[:B]) for k, v in data.items()})
    assert losses["loss"].dim() == 0 and torch.isfinite(losses["loss"])
    losses["loss"].backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None]
    assert not no_grad, f"parameters without gradient (DDP would reject them): {no_grad}"


@pytest.mark.parametrize("arch", ARCHS)
def test_batched_rollout_equals_candidate_loop(arch, data, stats):
    model = make(arch, stats)
    B, N = 2, 6
    cand = torch.rand(B, N, H, ARX_LIFT.action_dim, generator=torch.Generator().manual_seed(1)) * 2 - 1
    with torch.no_grad():
        ctx = model.encode(obs_of(data, B))
        batched = model.rollout(ctx, cand)
        looped = torch.cat([model.rollout(ctx, cand[:, n:n + 1]) for n in range(N)], dim=1)
    torch.testing.assert_close(batched, looped, atol=2e-5, rtol=1e-4)
    # different candidates give different predictions (the actions are actually used)
    assert (batched[:, 0] - batched[:, 1]).abs().max() > 1e-4


def test_diffusion_noise_argument(data, stats):
    model = make("diffusion", stats)
    B, N = 2, 4
    cand = torch.rand(B, N, H, ARX_LIFT.action_dim) * 2 - 1
    noise = torch.randn(B, N, H, 7, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        ctx = model.encode(obs_of(data, B))
        a = model.rollout(ctx, cand, noise=noise)
        b = torch.cat([model.rollout(ctx, cand[:, n:n + 1], noise=noise[:, n:n + 1]) for n in range(N)], 1)
        det1, det2 = model.rollout(ctx, cand), model.rollout(ctx, cand)
    torch.testing.assert_close(a, b, atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(det1, det2)  # eps = 0 start: deterministic
    assert (a - det1).abs().max() > 1e-5
    with pytest.raises(ValueError, match=r"noise must be float \(B, N, H, 7\)"):
        model.rollout(ctx, cand, noise=noise[:, :2])


def test_gru_is_causal_in_time(data, stats):
    model = make("gru", stats)
    cand = torch.rand(1, 2, H, ARX_LIFT.action_dim) * 2 - 1
    cand[0, 1, :8] = cand[0, 0, :8]  # same first 8 actions, different last 8
    with torch.no_grad():
        out = model.rollout(model.encode(obs_of(data, 1)), cand)[0]
    torch.testing.assert_close(out[0, :8], out[1, :8])
    assert (out[0, 8:] - out[1, 8:]).abs().max() > 1e-5


# ---------------------------------------------------------------------------------------------- normalization & quats
@pytest.mark.parametrize("relative", [True, False])
def test_target_representation_round_trip(relative, data):
    traj = torch.as_tensor(data["trajectory"], dtype=torch.float64)
    ee = torch.as_tensor(data["state"][:, list(ARX_LIFT.ee_state)], dtype=torch.float64)
    target = trajectory_to_target(traj, ee, relative)
    assert bool((target[..., 3] >= 0).all())  # w >= 0 half of the double cover
    back = target_to_trajectory(target, ee, relative)
    torch.testing.assert_close(back[..., :3], traj[..., :3])
    dots = (back[..., 3:] * traj[..., 3:]).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones_like(dots))
    if relative:  # offsets of the "EE stays put" trajectory are zero / identity
        still = ee[:, None].expand(-1, H, -1)
        z = trajectory_to_target(still, ee, True)
        torch.testing.assert_close(z, torch.tensor([0.0, 0, 0, 1, 0, 0, 0], dtype=z.dtype).expand_as(z))


def test_stats_standardize_the_training_targets(data, stats):
    norm = Normalizer(stats)
    ee = torch.as_tensor(data["state"][:, list(ARX_LIFT.ee_state)])
    target = trajectory_to_target(torch.as_tensor(data["trajectory"]), ee, True)
    z = norm.normalize("trajectory", target).reshape(-1, 7)
    moving = torch.tensor(stats["trajectory"]["std"]) > 1e-3
    torch.testing.assert_close(z.mean(0), torch.zeros(7), atol=1e-4, rtol=0)
    torch.testing.assert_close(z.std(0, unbiased=False)[moving], torch.ones(int(moving.sum())), atol=1e-3, rtol=0)
    torch.testing.assert_close(norm.unnormalize("trajectory", z).reshape(target.shape), target, atol=1e-5, rtol=0)
    a = torch.as_tensor(data["actions"])
    torch.testing.assert_close(norm.unnormalize("actions", norm.normalize("actions", a)), a, atol=1e-5, rtol=0)


@pytest.mark.parametrize("arch", ARCHS)
def test_loss_is_invariant_to_the_quaternion_double_cover(arch, data, stats):
    model = make(arch, stats)
    batch = {k: torch.as_tensor(v[:4]) for k, v in data.items()}
    flipped = dict(batch, trajectory=torch.cat([batch["trajectory"][..., :3], -batch["trajectory"][..., 3:]], -1))
    torch.manual_seed(5)
    a = model.compute_loss(batch)
    torch.manual_seed(5)
    b = model.compute_loss(flipped)
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=1e-5)


def test_rotation_loss_sees_rotation_errors(data, stats):
    model = make("gru", stats, rotation_weight=1.0, position_weight=0.0)
    batch = {k: torch.as_tensor(v[:4]) for k, v in data.items()}
    with torch.no_grad():
        pred = model.predict(batch, batch["actions"])
    exact = model.compute_loss(dict(batch, trajectory=pred))
    assert exact["rotation_loss"] < 1e-6
    turned = pred.clone()
    turned[..., 3:] = torch.as_tensor(G.quat_mul(G.quat_from_yaw(0.5), pred[..., 3:].double().numpy())).float()
    rot = model.compute_loss(dict(batch, trajectory=turned))["rotation_loss"]
    assert abs(float(rot) - np.sin(0.25) ** 2) < 1e-4  # 1 - <q, q_hat>^2 = sin^2(angle / 2)


# ---------------------------------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("arch", ARCHS)
def test_save_load_round_trip(arch, data, stats, tmp_path):
    model = make(arch, stats)
    obs, cand = obs_of(data, 2), torch.as_tensor(data["actions"][:6]).reshape(2, 3, H, -1)
    with torch.no_grad():
        before = model.predict(obs, cand)
    model.save_pretrained(tmp_path / "ckpt")
    assert {p.name for p in (tmp_path / "ckpt").iterdir()} == {"config.json", "model.safetensors", "stats.json"}
    loaded = type(model).from_pretrained(tmp_path / "ckpt", embodiment=ARX_LIFT).eval()
    assert loaded.config == model.config and loaded.num_parameters() == model.num_parameters()
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict(obs, cand), before, atol=0, rtol=0)
    other = make(arch, stats, seed=1)
    other.load_weights(tmp_path / "ckpt")
    with torch.no_grad():
        torch.testing.assert_close(other.predict(obs, cand), before, atol=0, rtol=0)


def test_config_dict_round_trip():
    for arch in ARCHS:
        for preset in ("small", "paper"):
            c = WorldModelConfig(arch=arch, preset=preset)
            assert WorldModelConfig.from_dict(c.to_dict()) == c
            assert c.width is not None and isinstance(c.image_encoder, ImageEncoderConfig)
    with pytest.raises(ValueError, match="unknown fields"):
        WorldModelConfig.from_dict({"arch": "gru", "hiden": 3})


def test_mismatched_checkpoints_raise(data, stats, tmp_path):
    make("gru", stats).save_pretrained(tmp_path / "gru")
    with pytest.raises(CheckpointError, match=r"shape mismatch: .*\(32\) vs model \(48\)|shape mismatch"):
        make("gru", stats, width=48).load_weights(tmp_path / "gru")
    with pytest.raises(CheckpointError, match="arch: checkpoint 'gru', model 'transformer'"):
        make("transformer", stats).load_weights(tmp_path / "gru")
    with pytest.raises(EmbodimentMismatchError, match="fetch_mshab"):
        load_world_model(tmp_path / "gru", embodiment=FETCH)
    with pytest.raises(EmbodimentMismatchError, match="control_dt"):
        load_world_model(tmp_path / "gru", embodiment=ARX_LIFT.replace(control_dt=0.05))
    fetch = synthetic_windows(FETCH, n=4)
    fetch_stats = compute_world_model_stats(FETCH, fetch["state"], fetch["actions"], fetch["trajectory"])
    with pytest.raises(EmbodimentMismatchError, match="arx_lift_analogue"):
        make("gru", fetch_stats, embodiment="fetch_mshab").load_weights(tmp_path / "gru")
    with pytest.raises(CheckpointError, match="not a 'TransformerWorldModel'|not a TransformerWorldModel"):
        from dt_gym.models.world_models.transformer import TransformerWorldModel

        TransformerWorldModel.from_pretrained(tmp_path / "gru")
    with pytest.raises(CheckpointError, match="missing"):
        load_world_model(tmp_path / "nowhere")


# ---------------------------------------------------------------------------------------------- bad input
def test_bad_inputs_raise_clear_errors(data, stats):
    model = make("gru", stats)
    obs = obs_of(data, 2)
    A = ARX_LIFT.action_dim
    cand = torch.zeros(2, 4, H, A)
    with pytest.raises(ValueError, match=r"head_rgb must be uint8 \(B, 32, 32, 3\), got \(2, 24, 24, 3\)"):
        model.encode(dict(obs, head_rgb=torch.zeros(2, 24, 24, 3, dtype=torch.uint8)))
    with pytest.raises(ValueError, match=r"wrist_rgb must be uint8 \(B, 32, 32, 3\), got torch.float32"):
        model.encode(dict(obs, wrist_rgb=obs["wrist_rgb"].float()))
    with pytest.raises(ValueError, match=r"wrist_rgb must be uint8 .* with B=2"):
        model.encode(dict(obs, wrist_rgb=obs["wrist_rgb"][:1]))
    with pytest.raises(ValueError, match=r"state must be \(B, 25\), got \(2, 24\)"):
        model.encode(dict(obs, state=obs["state"][:, :24]))
    bad_state = obs["state"].clone()
    bad_state[1, 3] = float("nan")
    with pytest.raises(ValueError, match="state contains NaN or inf"):
        model.encode(dict(obs, state=bad_state))
    with pytest.raises(ValueError, match="at least one observation, got batch size 0"):
        model.encode({k: v[:0] for k, v in obs.items()})
    with pytest.raises(ValueError, match="missing \\['head_rgb'\\]"):
        model.encode({k: v for k, v in obs.items() if k != "head_rgb"})
    ctx = model.encode(obs)
    with pytest.raises(ValueError, match=r"actions must be \(B, N, 16, 11\).*action width A=11.*got \(2, 4, 16, 10\)"):
        model.rollout(ctx, cand[..., :10])
    with pytest.raises(ValueError, match=r"actions must be \(B, N, 16, 11\).*horizon H=16.*got \(2, 4, 8, 11\)"):
        model.rollout(ctx, cand[:, :, :8])
    with pytest.raises(ValueError, match=r"at least one candidate.*got \(2, 0, 16, 11\)"):
        model.rollout(ctx, cand[:, :0])
    with pytest.raises(ValueError, match=r"actions must be .* with B=2"):
        model.rollout(ctx, cand[:1])
    inf = cand.clone()
    inf[0, 1, 2, 3] = float("inf")
    with pytest.raises(ValueError, match="actions contains NaN or inf"):
        model.rollout(ctx, inf)
    batch = {k: torch.as_tensor(v[:2]) for k, v in data.items()}
    nan_traj = batch["trajectory"].clone()
    nan_traj[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="trajectory contains NaN or inf"):
        model.compute_loss(dict(batch, trajectory=nan_traj))
    with pytest.raises(ValueError, match=r"trajectory must be \(B, 16, 7\), got \(2, 16, 6\)"):
        model.compute_loss(dict(batch, trajectory=batch["trajectory"][..., :6]))
    with pytest.raises(ValueError, match="one chunk per window"):
        model.compute_loss(dict(batch, actions=batch["actions"][:, None]))


def test_config_and_stats_validation(stats):
    with pytest.raises(ValueError, match="arch must be one of"):
        WorldModelConfig(arch="lstm")
    with pytest.raises(ValueError, match="preset must be one of"):
        WorldModelConfig(preset="huge")
    with pytest.raises(KeyError, match="spot.*pass the Embodiment"):  # a user's robot needs its Embodiment
        build_world_model(tiny_config(embodiment="spot"), stats)
    with pytest.raises(ValueError, match="divisible by num_heads"):
        WorldModelConfig(arch="transformer", width=30, num_heads=4)
    with pytest.raises(ValueError, match="image_size .* too small"):
        WorldModelConfig(image_size=8)
    with pytest.raises(ValueError, match="horizon must be a positive int"):
        WorldModelConfig(horizon=0)
    with pytest.raises(ValueError, match=r"missing 'trajectory'"):
        build_world_model(tiny_config(), {k: v for k, v in stats.items() if k != "trajectory"})
    with pytest.raises(ValueError, match=r"stats\['state'\]\['mean'\] must have 42 entries"):
        build_world_model(tiny_config(embodiment="fetch_mshab"), stats)
    with pytest.raises(ValueError, match="compute_world_model_stats: trajectory must be"):
        compute_world_model_stats(ARX_LIFT, np.zeros((3, 25)), np.zeros((3, H, 11)), np.zeros((3, H, 6)))


def test_presets_have_the_documented_sizes(stats):
    small = [build_world_model(WorldModelConfig(arch=a), stats).num_parameters() for a in ARCHS]
    assert all(3e5 < n < 2e6 for n in small), small
    paper = {a: build_world_model(WorldModelConfig(arch=a, preset="paper"), stats).num_parameters() for a in ARCHS}
    assert all(48.0e6 < n < 50.0e6 for n in paper.values()), paper  # the paper: 49.02M


# ---------------------------------------------------------------------------------------------- learning
def test_gru_overfits_a_tiny_dataset(data, stats):
    torch.manual_seed(0)
    model = build_world_model(tiny_config("gru"), stats).train()
    batch = {k: torch.as_tensor(v) for k, v in data.items()}
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    with torch.no_grad():
        start = float(model.compute_loss(batch)["loss"])
    for _ in range(150):
        opt.zero_grad()
        loss = model.compute_loss(batch)["loss"]
        loss.backward()
        opt.step()
    with torch.no_grad():
        end = float(model.compute_loss(batch)["loss"])
    assert end < 0.1 * start, (start, end)
    assert isinstance(model, GRUWorldModel)


def test_value_head_ranks_a_success_above_a_failure_on_a_toy_set(data, stats):
    """Chunks that push channel 0 forward 'succeed' (in 5 steps), the others fail: after a little training the value
    head scores an unseen forward chunk above an unseen backward one from the same observation."""
    torch.manual_seed(0)
    model = build_world_model(tiny_config("gru", value_head=True, value_weight=5.0), stats).train()
    batch = {k: torch.as_tensor(v) for k, v in data.items()}
    forward = batch["actions"][:, :, 0].mean(1) > 0
    batch["steps_to_success"] = torch.where(forward, 5, -1)
    assert forward.any() and (~forward).any()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(120):
        opt.zero_grad()
        out = model.compute_loss(batch)
        out["loss"].backward()
        opt.step()
    assert float(out["value_loss"]) < 0.5
    model.eval()
    probe = torch.zeros(2, 1, H, ARX_LIFT.action_dim)
    probe[0, 0, :, 0], probe[1, 0, :, 0] = 0.8, -0.8
    with torch.no_grad():
        v = model.value(model.encode(obs_of(data, 1)), probe.reshape(1, 2, H, -1))
    assert v.shape == (1, 2) and float(v[0, 0]) > float(v[0, 1]) + 0.3
    with pytest.raises(ValueError, match="steps_to_success"):
        model.compute_loss({k: v for k, v in batch.items() if k != "steps_to_success"})
    with pytest.raises(ValueError, match="no value head"):
        make("gru", stats).value(model.encode(obs_of(data, 1)), probe.reshape(1, 2, H, -1))
