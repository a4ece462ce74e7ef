"""The trajectory-guided flow-matching policy: loss, sampling, mask behaviour, input checks, checkpoints."""

import numpy as np
import pytest
import torch

from dt_gym.checkpoint import CheckpointError
from dt_gym.embodiment import ARX_LIFT, FETCH, EmbodimentMismatchError
from dt_gym.geometry_torch import quat_angle
from dt_gym.models.encoders import ImageEncoderConfig
from dt_gym.models.policy_inputs import align_trajectory_quaternions, policy_stats
from dt_gym.models.policy_model import PolicyModelConfig, TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig, WordTokenizer, build_vocabulary

INSTRUCTIONS = ["open the drawer", "pick up the red cube"]
H, B = 6, 4


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_config(**kw) -> PolicyModelConfig:
    base = dict(d_model=32, num_layers=2, num_heads=2, horizon=H, image_size=(32, 32),
                image_encoder=ImageEncoderConfig(channels=(8, 16), out_dim=32, token_grid=2, num_keypoints=4),
                text=TextConfig(vocabulary=build_vocabulary(INSTRUCTIONS)))
    return PolicyModelConfig(**{**base, **kw})


def make_batch(embodiment=ARX_LIFT, seed: int = 0, n: int = B) -> dict:
    g = np.random.default_rng(seed)
    S, A = embodiment.state_dim, embodiment.action_dim
    state = g.normal(size=(n, S)).astype(np.float32)
    q = g.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    state[:, list(embodiment.ee_state[3:])] = q
    # waypoint quaternions near the current orientation, with random signs (the q / -q ambiguity)
    wq = q[:, None] + 0.1 * g.normal(size=(n, H, 4))
    wq = wq / np.linalg.norm(wq, axis=-1, keepdims=True) * g.choice([-1.0, 1.0], size=(n, H, 1))
    traj = np.concatenate([g.normal(size=(n, H, 3)), wq], -1).astype(np.float32)
    return dict(head_rgb=g.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8),
                wrist_rgb=g.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8), state=state,
                instruction=[INSTRUCTIONS[i % 2] for i in range(n)],
                actions=g.uniform(-1, 1, size=(n, H, A)).astype(np.float32), trajectory=traj)


def make_model(seed: int = 0, batch=None, embodiment=ARX_LIFT, **kw) -> TrajectoryGuidedPolicyModel:
    torch.manual_seed(seed)
    batch = batch or make_batch(embodiment)
    cfg = tiny_config(embodiment=embodiment.name, **kw)
    stats = policy_stats(embodiment, batch["state"], batch["actions"],
                         batch["trajectory"] if cfg.trajectory_guidance else None)
    return TrajectoryGuidedPolicyModel(cfg, stats).eval()


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------------------------------- training
def test_loss_falls_on_tiny_fixed_dataset():
    batch = make_batch()
    model = make_model(batch=batch).train()
    opt = torch.optim.AdamW(model.parameter_groups(0.0), lr=3e-3)

    def eval_loss():  # fixed noise / time draws, so start and end are comparable
        with torch.no_grad():
            outs = [model.compute_loss(batch, generator=gen(100 + i)) for i in range(6)]
        return {k: float(np.mean([o[k].item() for o in outs])) for k in outs[0]}

    start = eval_loss()
    g = gen(0)
    for _ in range(300):
        loss = model.compute_loss(batch, generator=g)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = eval_loss()
    assert end["loss"] < 0.3 * start["loss"], (start, end)
    assert end["loss_traj"] < 0.4 * start["loss_traj"] and end["loss_action"] < 0.4 * start["loss_action"]


def test_loss_matches_equation_and_weights():
    batch = make_batch()
    model = make_model(batch=batch)
    noise = {"trajectory": torch.randn(B, H, 7, generator=gen(1)), "actions": torch.randn(B, H, 11, generator=gen(2))}
    t = torch.full((B,), 0.4)
    out = model.compute_loss(batch, noise=noise, time=t)
    assert set(out) == {"loss", "loss_action", "loss_traj"} and all(v.dim() == 0 for v in out.values())
    torch.testing.assert_close(out["loss"], out["loss_traj"] + out["loss_action"])
    # recompute v through forward() and the targets by hand in standardized space
    n = model.normalizer
    ref = torch.as_tensor(batch["state"])[:, 21:25]
    x = {"actions": n.normalize("actions", torch.as_tensor(batch["actions"])),
         "trajectory": n.normalize("trajectory", align_trajectory_quaternions(torch.as_tensor(batch["trajectory"]),
                                                                              ref))}
    x_t = {k: 0.4 * noise[k] + 0.6 * x[k] for k in x}
    v = model(batch, x_t, t)
    torch.testing.assert_close(out["loss_traj"], (v["trajectory"] - (noise["trajectory"] - x["trajectory"]))
                               .pow(2).mean())
    model.config.lambda_traj = 0.0
    torch.testing.assert_close(model.compute_loss(batch, noise=noise, time=t)["loss"], out["loss_action"])


def test_loss_is_blind_to_quaternion_sign_of_labels():
    batch = make_batch()
    model = make_model(batch=batch)
    flipped = dict(batch, trajectory=batch["trajectory"].copy())
    flipped["trajectory"][:, ::2, 3:] *= -1.0  # same rotations, other half of the double cover
    kw = dict(noise={"trajectory": torch.randn(B, H, 7, generator=gen(3)),
                     "actions": torch.randn(B, H, 11, generator=gen(4))}, time=torch.rand(B, generator=gen(5)))
    assert torch.equal(model.compute_loss(batch, **kw)["loss"], model.compute_loss(flipped, **kw)["loss"])


def test_align_trajectory_quaternions_chains_through_large_rotations():
    # rotation about z from 0 to 270 degrees: aligning everything to the start would flip the late waypoints
    angles = torch.linspace(0, 1.5 * torch.pi, 7)
    q = torch.stack([torch.cos(angles / 2), 0 * angles, 0 * angles, torch.sin(angles / 2)], -1)
    q = q * torch.tensor([1, -1, 1, -1, -1, 1, -1.0])[:, None]
    traj = torch.cat([torch.zeros(7, 3), q], -1)[None]
    out = align_trajectory_quaternions(traj, torch.tensor([[1.0, 0, 0, 0]]))
    dots = (out[0, 1:, 3:] * out[0, :-1, 3:]).sum(-1)
    assert (dots > 0).all() and out[0, 0, 3] > 0
    torch.testing.assert_close(quat_angle(out[0, :, 3:], q), torch.zeros(7), atol=1e-3, rtol=0)


# ---------------------------------------------------------------------------------------------- sampling
def test_sample_shapes_determinism_and_cache():
    batch = make_batch()
    model = make_model(batch=batch)
    a1, t1 = model.sample(batch, generator=gen(7))
    a2, t2 = model.sample(batch, generator=gen(7))
    assert a1.shape == (B, H, 11) and t1.shape == (B, H, 7)
    assert torch.equal(a1, a2) and torch.equal(t1, t2)
    a3, _ = model.sample(batch, generator=gen(8))
    assert not torch.allclose(a1, a3)
    torch.testing.assert_close(t1[..., 3:].norm(dim=-1), torch.ones(B, H))
    a4, t4 = model.sample(batch, generator=gen(7), use_cache=False)
    torch.testing.assert_close(a4, a1, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(t4, t1, atol=1e-5, rtol=1e-5)
    # explicit noise: the generator draws the trajectory first, then actions
    g = gen(7)
    noise = {"trajectory": torch.randn(B, H, 7, generator=g), "actions": torch.randn(B, H, 11, generator=g)}
    a5, t5 = model.sample(batch, noise=noise)
    assert torch.equal(a5, a1) and torch.equal(t5, t1)


def test_bf16_sampling_runs_a_bf16_copy_of_the_expert_that_follows_the_weights():
    batch = make_batch()
    model = make_model(batch=batch, gelu="tanh").eval()  # like the shipped checkpoints
    a32, t32 = model.sample(batch, generator=gen(7), num_samples=3)
    a16, t16 = model.sample(batch, generator=gen(7), num_samples=3, precision="bf16")
    assert a16.dtype == torch.float32 and a16.shape == a32.shape and t16.shape == t32.shape
    assert not torch.equal(a16, a32)  # really computed in bf16 ...
    torch.testing.assert_close(a16, a32, atol=0.02, rtol=0)  # ... and close to fp32 (bf16 has 8 mantissa bits)
    torch.testing.assert_close(t16, t32, atol=0.02, rtol=0)
    a16u, _ = model.sample(batch, generator=gen(7), num_samples=3, precision="bf16", use_cache=False)
    torch.testing.assert_close(a16u, a16, atol=0.02, rtol=0)
    # the copy never enters the module tree: not saved, not trained, not counted
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert all(v.dtype != torch.bfloat16 for v in model.state_dict().values())
    # new weights (training, loading) make a new copy: bf16 sampling tracks them, not the stale first copy
    with torch.no_grad():
        for p in model.expert.parameters():
            p.mul_(0.5)
    b32, _ = model.sample(batch, generator=gen(7), num_samples=3)
    b16, _ = model.sample(batch, generator=gen(7), num_samples=3, precision="bf16")
    assert (b32 - a32).abs().max() > 0.2
    torch.testing.assert_close(b16, b32, atol=0.02, rtol=0)
    with pytest.raises(ValueError, match="precision"):
        model.sample(batch, precision="fp16")
    # the bf16 copy swaps the tanh GELU (slow on CPU) for erf; the fp32 expert keeps what it was trained with
    twin = model._expert_in("bf16")
    assert {m.approximate for m in twin.modules() if isinstance(m, torch.nn.GELU)} == {"none"}
    assert {m.approximate for m in model.expert.modules() if isinstance(m, torch.nn.GELU)} == {"tanh"}


def test_a_shared_prefix_gives_the_same_samples_without_reencoding(monkeypatch):
    batch = make_batch()
    model = make_model(batch=batch)
    a1, t1 = model.sample(batch, generator=gen(7), num_samples=3)
    prefix = model.encode_observation(batch)
    assert prefix[0].shape[:2] == prefix[1].shape and prefix[0].shape[0] == B
    calls = []
    original = model.embed_prefix
    monkeypatch.setattr(model, "embed_prefix", lambda *a, **k: calls.append(1) or original(*a, **k))
    a2, t2 = model.sample(batch, generator=gen(7), num_samples=3, prefix=prefix)
    assert torch.equal(a1, a2) and torch.equal(t1, t2) and calls == []  # identical, and nothing re-encoded
    model.sample(batch, generator=gen(7))
    assert calls == [1]


def test_prefix_is_encoded_once_per_sample_with_cache(monkeypatch):
    batch = make_batch()
    model = make_model(batch=batch)
    calls = {"prefill": 0, "forward_suffix": 0, "forward": 0}
    for name in calls:
        original = getattr(model.expert, name)

        def counted(*a, _name=name, _orig=original, **k):
            calls[_name] += 1
            return _orig(*a, **k)

        monkeypatch.setattr(model.expert, name, counted)
    model.sample(batch, num_steps=7, generator=gen(0))
    assert calls == {"prefill": 1, "forward_suffix": 7, "forward": 0}
    model.sample(batch, num_steps=7, generator=gen(0), use_cache=False)
    assert calls == {"prefill": 1, "forward_suffix": 7, "forward": 7}


def test_one_euler_step_uses_the_velocity_field():
    batch = make_batch()
    model = make_model(batch=batch)
    noise = {"trajectory": torch.randn(B, H, 7, generator=gen(1)), "actions": torch.randn(B, H, 11, generator=gen(2))}
    v = model(batch, noise, torch.ones(B))
    actions, traj = model.sample(batch, noise=noise, num_steps=1)
    torch.testing.assert_close(actions, model.normalizer.unnormalize("actions", noise["actions"] - v["actions"]))
    expected = model.normalizer.unnormalize("trajectory", noise["trajectory"] - v["trajectory"])
    torch.testing.assert_close(traj[..., :3], expected[..., :3])


def test_model_mask_leaks():
    """Through the whole model: trajectory velocities ignore the action stream; no token sees a later one."""
    batch = make_batch()
    model = make_model(batch=batch)
    x = {"trajectory": torch.randn(B, H, 7, generator=gen(1)), "actions": torch.randn(B, H, 11, generator=gen(2))}
    t = torch.full((B,), 0.5)
    v = model(batch, x, t)
    v_a = model(batch, {**x, "actions": torch.randn(B, H, 11, generator=gen(3))}, t)
    assert torch.equal(v_a["trajectory"], v["trajectory"])
    assert not torch.allclose(v_a["actions"], v["actions"])
    k = 2
    xt = x["trajectory"].clone()
    xt[:, k] += torch.randn(B, 7, generator=gen(4))
    v_t = model(batch, {**x, "trajectory": xt}, t)
    assert torch.equal(v_t["trajectory"][:, :k], v["trajectory"][:, :k])
    assert not torch.allclose(v_t["trajectory"][:, k:], v["trajectory"][:, k:])
    assert (v_t["actions"] - v["actions"]).abs().amax(-1).min() > 0  # every action token sees waypoint k
    xa = x["actions"].clone()
    xa[:, k] += torch.randn(B, 11, generator=gen(5))
    v_l = model(batch, {**x, "actions": xa}, t)
    assert torch.equal(v_l["actions"][:, :k], v["actions"][:, :k])


def test_action_only_baseline():
    batch = make_batch()
    guided = make_model(batch=batch)
    plain = make_model(batch=batch, trajectory_guidance=False)
    actions, traj = plain.sample(batch, generator=gen(0))
    assert actions.shape == (B, H, 11) and traj is None
    assert set(plain.compute_loss(batch, generator=gen(0))) == {"loss", "loss_action"}
    assert plain.trajectory_head_parameters() == 0
    n_traj = guided.trajectory_head_parameters()
    assert n_traj == (7 * 32 + 32) + (32 * 7 + 7) + H * 32
    assert guided.num_parameters() - plain.num_parameters() == n_traj
    groups = guided.parameter_groups(0.01)
    assert sum(len(g["params"]) for g in groups) == len(list(guided.parameters()))


# ---------------------------------------------------------------------------------------------- bad input
def test_bad_input_errors():
    batch = make_batch()
    model = make_model(batch=batch)
    with pytest.raises(ValueError, match="wrist_rgb"):
        model.sample({k: v for k, v in batch.items() if k != "wrist_rgb"})
    with pytest.raises(ValueError, match=r"head_rgb.*\(4, 32, 32, 3\) uint8"):
        model.sample(dict(batch, head_rgb=batch["head_rgb"][:, :16]))
    with pytest.raises(ValueError, match="dtype"):
        model.sample(dict(batch, head_rgb=batch["head_rgb"].astype(np.float32)))
    with pytest.raises(ValueError, match=r"state.*\(4, 25\)"):
        model.sample(dict(batch, state=batch["state"][:, :24]))
    bad_state = batch["state"].copy()
    bad_state[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.sample(dict(batch, state=bad_state))
    with pytest.raises(ValueError, match=r"actions.*\(4, 6, 11\)"):
        model.compute_loss(dict(batch, actions=batch["actions"][..., :10]))
    with pytest.raises(ValueError, match="trajectory"):
        model.compute_loss({k: v for k, v in batch.items() if k != "trajectory"})
    with pytest.raises(TypeError, match="instruction"):
        model.sample(dict(batch, instruction="open the drawer"))
    with pytest.raises(ValueError, match=r"noise\['actions'\]"):
        model.sample(batch, noise={"trajectory": torch.zeros(B, H, 7), "actions": torch.zeros(B, H, 3)})


def test_unknown_instruction_words():
    batch = make_batch()
    model = make_model(batch=batch)
    tok = model.text_encoder.tokenizer
    ids, mask = tok(["open the fridge please"])
    assert ids[0].tolist() == [tok._ids["open"], tok._ids["the"], 1, 1] and mask.all()
    actions, _ = model.sample(dict(batch, instruction=["open the fridge"] * B), generator=gen(0))
    assert torch.isfinite(actions).all()
    strict_model = make_model(batch=batch, text=TextConfig(vocabulary=tok.vocabulary, strict=True))
    with pytest.raises(ValueError, match=r"unknown instruction words \['fridge'\]"):
        strict_model.sample(dict(batch, instruction=["open the fridge"] * B))
    strict = WordTokenizer(tok.vocabulary, 8, strict=True)
    with pytest.raises(ValueError, match=r"\['fridge', 'please'\]"):
        strict(["open the fridge please"])
    with pytest.raises(ValueError, match="max_length"):
        tok([" ".join(["open"] * 30)])
    # padding a short instruction to the batch's longest one does not change that sample's result
    mixed = dict(batch, instruction=["open the drawer", "pick up the red cube", "open the drawer", "open"])
    noise = {"trajectory": torch.randn(B, H, 7, generator=gen(1)), "actions": torch.randn(B, H, 11, generator=gen(2))}
    a_mixed, t_mixed = model.sample(mixed, noise=noise)
    alone = {k: (v[3:] if k != "instruction" else ["open"]) for k, v in mixed.items()}
    a_alone, t_alone = model.sample(alone, noise={k: v[3:] for k, v in noise.items()})
    torch.testing.assert_close(a_alone, a_mixed[3:], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(t_alone, t_mixed[3:], atol=1e-5, rtol=1e-5)


def test_external_text_encoder():
    class HashEncoder:  # a plain object (not a Module) satisfying the TextEncoder protocol
        out_dim = 8

        def encode(self, texts):
            tokens = torch.stack([torch.full((1, 8), float(len(t))) for t in texts])
            return tokens, torch.ones(len(texts), 1, dtype=torch.bool)

    batch = make_batch()
    torch.manual_seed(0)
    cfg = tiny_config(text=TextConfig(encoder="external"))
    model = TrajectoryGuidedPolicyModel(cfg, policy_stats(ARX_LIFT, batch["state"], batch["actions"],
                                                          batch["trajectory"]), text_encoder=HashEncoder())
    assert model.sample(batch, generator=gen(0))[0].shape == (B, H, 11)
    with pytest.raises(ValueError, match="external"):
        TrajectoryGuidedPolicyModel(cfg, model.normalizer.stats_dict())


# ---------------------------------------------------------------------------------------------- config / checkpoints
def test_config_presets_and_round_trip():
    small = PolicyModelConfig.preset("small", text=TextConfig(vocabulary=("open",)))
    assert (small.d_model, small.num_layers, small.num_heads, small.horizon) == (128, 4, 4, 16)
    paper = PolicyModelConfig.preset("paper")
    assert paper.d_model == 1024 and paper.num_layers == 18
    cfg = tiny_config(embodiment="fetch_mshab", trajectory_guidance=False)
    again = PolicyModelConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.diff(cfg) == []
    with pytest.raises(ValueError, match="preset"):
        PolicyModelConfig.preset("huge")
    with pytest.raises(ValueError, match="divisible"):
        tiny_config(d_model=30, num_heads=4)
    spot = tiny_config(embodiment="spot")  # a user's robot: the config only names it ...
    with pytest.raises(KeyError, match="spot.*pass the Embodiment"):  # ... the model needs its Embodiment
        TrajectoryGuidedPolicyModel(spot, {})
    with pytest.raises(ValueError, match="unknown fields"):
        PolicyModelConfig.from_dict({**cfg.to_dict(), "colour": 1})
    with pytest.raises(ValueError, match="stats do not fit"):
        TrajectoryGuidedPolicyModel(tiny_config(embodiment="fetch_mshab"),
                                    policy_stats(ARX_LIFT, *(make_batch()[k] for k in ("state", "actions"))))


def test_save_load_round_trip(tmp_path):
    batch = make_batch()
    model = make_model(batch=batch)
    with torch.no_grad():  # move the weights away from their init so the test sees what is loaded
        for p in model.parameters():
            p.add_(0.01 * torch.randn(p.shape, generator=gen(9)))
    path = model.save_pretrained(tmp_path / "ckpt")
    assert {"config.json", "model.safetensors", "stats.json"} <= {p.name for p in path.iterdir()}
    loaded = TrajectoryGuidedPolicyModel.from_pretrained(path, embodiment="arx_lift_analogue").eval()
    assert loaded.config == model.config
    assert loaded.text_encoder.tokenizer.vocabulary == model.text_encoder.tokenizer.vocabulary
    a, t = model.sample(batch, generator=gen(3))
    a2, t2 = loaded.sample(batch, generator=gen(3))
    assert torch.equal(a, a2) and torch.equal(t, t2)
    other = make_model(seed=5, batch=batch)
    other.load_weights(path)
    assert torch.equal(other.sample(batch, generator=gen(3))[0], a)


def test_checkpoints_without_a_gelu_field_load_with_the_tanh_gelu_they_were_trained_with(tmp_path):
    import json

    batch = make_batch()
    model = make_model(batch=batch, gelu="tanh")
    path = model.save_pretrained(tmp_path / "old")
    meta = json.loads((path / "config.json").read_text())
    del meta["config"]["gelu"]  # as written before the field existed
    (path / "config.json").write_text(json.dumps(meta))
    old = TrajectoryGuidedPolicyModel.from_pretrained(path).eval()
    assert old.config.gelu == "tanh"
    assert {m.approximate for m in old.expert.modules() if isinstance(m, torch.nn.GELU)} == {"tanh"}
    assert torch.equal(old.sample(batch, generator=gen(3))[0], model.sample(batch, generator=gen(3))[0])
    new = make_model(batch=batch)
    assert new.config.gelu == "none"
    assert {m.approximate for m in new.expert.modules() if isinstance(m, torch.nn.GELU)} == {"none"}
    assert TrajectoryGuidedPolicyModel.from_pretrained(new.save_pretrained(tmp_path / "new")).config.gelu == "none"
    with pytest.raises(ValueError, match="gelu"):
        tiny_config(gelu="relu")


def test_loading_into_other_config_or_embodiment_raises(tmp_path):
    batch = make_batch()
    path = make_model(batch=batch).save_pretrained(tmp_path / "ckpt")
    with pytest.raises(EmbodimentMismatchError, match="fetch_mshab"):
        TrajectoryGuidedPolicyModel.from_pretrained(path, embodiment=FETCH)
    with pytest.raises(EmbodimentMismatchError, match="state_names"):
        make_model(embodiment=FETCH).load_weights(path)
    with pytest.raises(CheckpointError, match="d_model"):
        make_model(batch=batch, d_model=64).load_weights(path)
    with pytest.raises(CheckpointError, match="missing"):
        TrajectoryGuidedPolicyModel.from_pretrained(tmp_path / "nowhere")


def test_loss_skips_steps_padded_past_the_episode_end():
    """Padded steps carry made-up labels; with batch['valid'] the loss averages over the real steps only."""
    pred, target = torch.zeros(2, 4, 3), torch.zeros(2, 4, 3)
    target[:, 2:] = 10.0  # large errors on the last two steps
    w = torch.tensor([[1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 0.0]])
    assert float(TrajectoryGuidedPolicyModel._masked_mse(pred, target, w)) == pytest.approx(100.0 / 5)
    assert float(TrajectoryGuidedPolicyModel._masked_mse(pred, target, None)) == pytest.approx(50.0)
    batch = make_batch()
    model = make_model(batch=batch)
    B_, H_ = batch["actions"].shape[:2]
    noise = {s: torch.randn(B_, H_, d, generator=gen(1)) for s, d in (("trajectory", 7), ("actions", 11))}
    time = torch.full((B_,), 0.5)
    valid = np.ones((B_, H_), bool)
    valid[:, H_ // 2:] = False
    full = model.compute_loss(batch, noise=noise, time=time)
    half = model.compute_loss({**batch, "valid": valid}, noise=noise, time=time)
    assert not torch.isclose(full["loss_action"], half["loss_action"])  # the padded half no longer counts
    all_ones = model.compute_loss({**batch, "valid": np.ones((B_, H_), bool)}, noise=noise, time=time)
    torch.testing.assert_close(all_ones["loss_action"], full["loss_action"])
    with pytest.raises(ValueError, match="valid"):
        model.compute_loss({**batch, "valid": valid[:, :3]})
