"""One refinement path (dt_gym.refine.context) under the policy and both wrappers: one diagnostics schema, the
previous action per env, the device of every tensor, the public replan hooks, bundles and generated CLI flags."""

import argparse
import dataclasses
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny_models import ENV, IMG, tiny_policy_model  # noqa: I001  (tests/ helper)

import dt_gym  # noqa: F401
from dt_gym.bundle import resolve_bundle
from dt_gym.checkpoint import SCHEMA_VERSION, migrate
from dt_gym.config_cli import add_config_arguments, config_from_args
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.refiner import DIAGNOSTIC_KEYS
from dt_gym.refine.score import smoothness
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
from dt_gym.wrappers import vector as vwrap

pytestmark = pytest.mark.usefixtures("one_thread")
ROOT = Path(__file__).resolve().parents[1]


class DeviceCheckingFK(AnalyticalFKModel):
    """FK world model that records the device of every tensor the refiner hands it."""

    def __init__(self, device):
        super().__init__(embodiment=ARX_LIFT)
        self.device, self.seen = torch.device(device), []

    def encode(self, obs):
        self.seen += [v.device for v in obs.values()]
        return super().encode(obs)

    def rollout(self, ctx, actions):
        self.seen.append(actions.device)
        return super().rollout(ctx, actions).to(self.device)


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV, image_size=IMG)
    yield e
    e.close()


def test_policy_and_both_wrappers_report_one_diagnostics_schema(env):
    obs, _ = env.reset(seed=1)
    cfg = RefinerConfig.paper(num_candidates=4, seed=0)
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT), cfg,
                                   instruction="open the drawer")
    policy.predict_chunk(obs)
    single = DTRefineWrapper(ChunkedActionWrapper(gym.make(ENV, image_size=IMG), 16, 8),
                             AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk", config=cfg)
    single.reset(seed=1)
    _, _, _, _, info_single = single.step(np.zeros((16, 11), np.float32))
    venv = vwrap.DTRefineWrapper(gym.vector.SyncVectorEnv(
        [lambda: ChunkedActionWrapper(gym.make(ENV, image_size=IMG), 16, 8)] * 2),
        AnalyticalFKModel(embodiment=ARX_LIFT), planner="fk", config=cfg)
    venv.reset(seed=1)
    _, _, _, _, info_vec = venv.step(np.zeros((2, 16, 11), np.float32))
    d_pol, d_single, d_vec = policy.last_diagnostics, info_single["dt_refine"], info_vec["dt_refine"]
    assert set(d_pol) == set(d_single) == set(d_vec) == set(DIAGNOSTIC_KEYS)
    # batched (policy, vector) vs unbatched (single env): same entries, one batch axis apart
    assert d_pol["scores"].shape == (1, 4) and d_vec["scores"].shape == (2, 4) and d_single["scores"].shape == (4,)
    assert d_vec["s_traj"].shape == (2, 4) and d_vec["gain"].shape == (2,) and isinstance(d_single["gain"], float)
    assert d_vec["planned"].shape == (2, 16, 7) and d_vec["proposal"].shape == (2, 16, 11)
    np.testing.assert_allclose(d_single["gain"], d_single["scores"][d_single["index"]] - d_single["scores"][0])
    single.close()
    venv.close()


def test_policy_keeps_each_envs_previous_action_when_another_env_restarts(env):
    """A reset of env 1 must not drop env 0's smoothness join (the policy used to drop the whole batch's)."""
    obs, _ = env.reset(seed=0)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT),
                                   RefinerConfig.paper(num_candidates=3, seed=0), execute=1,
                                   instruction="open the drawer")
    first, _ = policy.predict(batch)  # both envs replan and execute one action
    policy.predict(batch, episode_start=np.array([False, True]))  # env 1 starts a new episode
    res = policy.last_refine
    prev = torch.as_tensor(first)
    expected_env0 = smoothness(res.candidates[:1], prev[:1])
    expected_env1 = smoothness(res.candidates[1:2])  # no predecessor: no join term
    torch.testing.assert_close(res.s_smooth[:1], expected_env0)
    torch.testing.assert_close(res.s_smooth[1:2], expected_env1)
    assert not torch.allclose(res.s_smooth[:1], smoothness(res.candidates[:1]))


def test_inference_path_keeps_every_tensor_on_the_given_device(env):
    obs, _ = env.reset(seed=2)
    wm = DeviceCheckingFK("cpu")
    policy = DreamTrajectoryPolicy(tiny_policy_model(), wm, RefinerConfig.paper(num_candidates=4, seed=0),
                                   instruction="open the drawer", device="cpu")
    assert policy.device == torch.device("cpu") and policy.refiner.device == torch.device("cpu")
    assert policy.generator.device == policy.device and policy.refiner.generator.device == policy.device
    action, _ = policy.predict(obs)
    assert isinstance(action, np.ndarray) and action.shape == (11,)
    res = policy.last_refine
    tensors = [res.actions, res.index, res.candidates, res.scores, res.s_traj, res.s_smooth, res.predicted]
    assert {t.device for t in tensors} == {torch.device("cpu")} and set(wm.seen) == {torch.device("cpu")}
    # a refiner builds its generator, bounds and outputs on its own device, whatever device its inputs came from
    ref = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=3, seed=0), device=torch.device("cpu"))
    assert ref.low.device == ref.high.device == ref.device == ref.generator.device


def test_public_replan_hooks_and_reseeding(env):
    obs, _ = env.reset(seed=0)
    policy = DreamTrajectoryPolicy(tiny_policy_model(), execute=3, instruction="open the drawer")
    assert policy.needs_replan(0) and policy.last_replanned == () and policy.last_diagnostics is None
    a0, _ = policy.predict(obs)
    assert policy.last_replanned == (0,) and not policy.needs_replan(0)
    policy.predict(obs)
    assert policy.last_replanned == ()
    policy.drop_queued_actions()
    policy.predict(obs)
    assert policy.last_replanned == (0,)
    policy.reset(seed=7)
    b0, _ = policy.predict(obs)
    policy.reset(seed=7)
    b1, _ = policy.predict(obs)
    np.testing.assert_array_equal(b0, b1)
    policy.reset(0, seed=7)  # env 0's episode seed alone: the same streams as reset(seed=7) gives env 0
    b2, _ = policy.predict(obs)
    np.testing.assert_array_equal(b0, b2)
    policy.reset(0, seed=8)
    assert not np.array_equal(b0, policy.predict(obs)[0])


def test_evaluation_touches_no_private_policy_attribute():
    pattern = re.compile(r"\bpolicy\._[a-z]")
    users = [*ROOT.glob("dt_gym/evaluation/*.py"), *ROOT.glob("dt_gym/experiments/*.py"),
             ROOT / "dt_gym/data/collect.py"]
    offenders = [f"{p.name}:{i}" for p in users for i, line in enumerate(p.read_text().splitlines(), 1)
                 if pattern.search(line)]
    assert offenders == []


def test_bundles_fall_back_to_the_shipped_checkpoints_one_by_one(tmp_path):
    shipped = resolve_bundle()
    assert all(p is not None and (p / "config.json").is_file() for p in
               (shipped.policy_traj, shipped.policy_action_only, shipped.world_model))
    only_wm = resolve_bundle(world_model=tmp_path)
    assert only_wm.world_model == tmp_path and only_wm.policy_traj == shipped.policy_traj
    assert only_wm.policy_action_only == shipped.policy_action_only
    ckpt = resolve_bundle(policy=shipped.policy_traj)  # a single checkpoint: only that component
    assert ckpt.policy_traj == shipped.policy_traj and ckpt.world_model is None
    with pytest.raises(FileNotFoundError, match="world_model"):
        ckpt.require("world_model", "variant 'dt'")


def test_first_release_checkpoints_load_through_the_migration(tmp_path):
    import json
    import shutil

    shipped = resolve_bundle()
    # the shipped checkpoints were retrained with schema 2; rewrite copies the way the first release stored them
    # (schema 1: an int image size; policies without the gelu field, trained with the tanh GELU)
    copies = {}
    for name in ("policy_traj", "world_model"):
        copies[name] = tmp_path / name
        shutil.copytree(getattr(shipped, name), copies[name])
        meta = json.loads((copies[name] / "config.json").read_text())
        meta["schema_version"], meta["config"]["image_size"] = 1, 64
        meta["config"].pop("gelu", None)
        (copies[name] / "config.json").write_text(json.dumps(meta))
        new = migrate(meta)
        assert new["schema_version"] == SCHEMA_VERSION and new["config"]["image_size"] == [64, 64]
    policy = DreamTrajectoryPolicy.from_pretrained(copies["policy_traj"], copies["world_model"])
    assert policy.world_model.config.image_size == policy.config.image_size == (64, 64)
    assert policy.model.config.gelu == "tanh"
    assert DreamTrajectoryPolicy.from_bundle(shipped, "dt").world_model.has_value_head  # the shipped one has a head


def test_refiner_flags_come_from_the_config_fields():
    p = argparse.ArgumentParser()
    add_config_arguments(p, RefinerConfig, exclude=("selection",), rename={"seed": "refiner_seed"})
    flags = {a.option_strings[0] for a in p._actions if a.option_strings} - {"-h"}
    fields = {f.name for f in dataclasses.fields(RefinerConfig)} - {"selection", "seed"}
    assert flags == {"--" + f.replace("_", "-") for f in fields} | {"--refiner-seed"}
    assert {"--num-candidates", "--sigma", "--rho", "--lam", "--eta", "--source", "--rule"} <= flags
    cfg = config_from_args(p.parse_args(["--rho", "0.5", "--lam", "0.25", "--refiner-seed", "3", "--perturb-dims",
                                         "0", "1", "--rule", "margin"]), RefinerConfig)
    assert (cfg.rho, cfg.lam, cfg.seed, cfg.perturb_dims, cfg.rule) == (0.5, 0.25, 3, (0, 1), "margin")
    assert (cfg.sigma, cfg.num_candidates) == (RefinerConfig().sigma, RefinerConfig().num_candidates)


def test_policy_samples_its_own_candidates_and_coheres_with_its_previous_chunk(env):
    obs, _ = env.reset(seed=4)
    cfg = RefinerConfig(source="policy", num_candidates=5, lam=0.0, eta=0.0, w_consensus=1.0, w_coherence=0.5,
                        sample_steps=2, seed=0)
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT), cfg, execute=4,
                                   instruction="open the drawer")
    policy.predict(obs)
    first = policy.last_refine
    assert first.candidates.shape == (1, 5, 16, 11) and first.s_consensus is not None
    assert not torch.equal(first.candidates[:, 1], first.candidates[:, 0])  # fresh samples, not the proposal
    assert torch.equal(first.s_coherence, torch.zeros(1, 5))  # no previous chunk yet
    chosen = first.actions[0]
    for _ in range(4):  # the next replan comes after `execute` steps
        policy.predict(obs)
    second = policy.last_refine
    rest = chosen[4:]  # what the first chunk left unexecuted, aligned with the new chunk's first 12 steps
    expected = -(second.candidates[0, :, :12] - rest).pow(2).sum(-1).mean(-1)
    torch.testing.assert_close(second.s_coherence[0], expected)
    scores = second.s_consensus + 0.5 * second.s_coherence
    torch.testing.assert_close(second.scores, scores)


def test_bf16_extra_samples_are_the_policys_candidates_in_bf16(env):
    obs, _ = env.reset(seed=4)
    model = tiny_policy_model()
    runs = {}
    for precision in ("fp32", "bf16"):
        cfg = RefinerConfig(source="policy", num_candidates=4, sample_precision=precision, seed=0)
        policy = DreamTrajectoryPolicy(model, AnalyticalFKModel(embodiment=ARX_LIFT), cfg, execute=4,
                                       instruction="open the drawer")
        assert policy.bind_sampler(obs).precision == precision
        policy.predict(obs, deterministic=True)
        runs[precision] = policy.last_refine.candidates
    fp32, bf16 = runs["fp32"], runs["bf16"]
    assert torch.equal(bf16[:, 0], fp32[:, 0])  # the proposal is the policy's own fp32 call either way
    assert not torch.equal(bf16[:, 1:], fp32[:, 1:])  # the extras ran in bf16 ...
    torch.testing.assert_close(bf16[:, 1:], fp32[:, 1:], atol=0.02, rtol=0)  # ... on the same noise
    with pytest.raises(ValueError, match="sample_precision"):
        RefinerConfig(sample_precision="fp16")


@pytest.mark.parametrize("native", [True, False])
def test_auto_sample_precision_is_bf16_only_where_bf16_is_native(env, monkeypatch, native):
    import dt_gym.models.precision as precision

    monkeypatch.setattr(precision, "native_bf16", lambda device="cpu": native)
    obs, _ = env.reset(seed=4)
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT),
                                   RefinerConfig(sample_precision="auto"), instruction="open the drawer")
    assert policy.bind_sampler(obs).precision == ("bf16" if native else "fp32")
    assert precision.resolve_precision("fp32") == "fp32" and precision.resolve_precision("bf16") == "bf16"
    with pytest.raises(ValueError, match="precision"):
        precision.resolve_precision("fp16")


def test_a_refined_replan_encodes_its_observation_once(env, monkeypatch):
    obs, _ = env.reset(seed=4)
    model = tiny_policy_model()
    calls = []
    original = model.embed_prefix
    monkeypatch.setattr(model, "embed_prefix", lambda *a, **k: calls.append(1) or original(*a, **k))
    for source in ("policy", "renoise"):
        cfg = RefinerConfig(source=source, num_candidates=4, seed=0)
        policy = DreamTrajectoryPolicy(model, AnalyticalFKModel(embodiment=ARX_LIFT), cfg, execute=4,
                                       instruction="open the drawer")
        calls.clear()
        policy.predict(obs)
        # the proposal and the 3 extra samples (or re-noisings) share one encoding of the images and words
        assert calls == [1] and policy.last_refine.candidates.shape == (1, 4, 16, 11)


def test_refine_replans_refines_an_episodes_first_replans_only_and_restarts_with_the_episode(env):
    obs, _ = env.reset(seed=4)
    cfg = RefinerConfig(source="policy", num_candidates=5, sample_steps=2, refine_replans=2, seed=0)
    policy = DreamTrajectoryPolicy(tiny_policy_model(), AnalyticalFKModel(embodiment=ARX_LIFT), cfg, execute=4,
                                   instruction="open the drawer")
    shapes = []
    policy.reset(seed=4)
    for _ in range(4 * 4):  # four replans, one every `execute` steps
        if policy.needs_replan(0):
            policy.predict(obs)
            shapes.append(tuple(policy.last_refine.candidates.shape[:2]))
        else:
            policy.predict(obs)
    assert shapes == [(1, 5), (1, 5), (1, 1), (1, 1)]  # two refined replans, then the proposals run as drawn
    assert policy.last_refine.index.tolist() == [0]
    policy.reset(seed=5)  # a new episode: its first replans are refined again
    policy.predict(obs)
    assert policy.last_refine.candidates.shape[1] == 5
    refiner = TrajectoryRefiner(AnalyticalFKModel(embodiment=ARX_LIFT), RefinerConfig(num_candidates=4,
                                                                                     selection="random",
                                                                                     source="perturb"))
    acts = torch.zeros(2, 16, 11)
    res = refiner.refine({"state": torch.zeros(2, ARX_LIFT.state_dim)}, acts, active=[True, False])
    assert res.index[1].item() == 0 and res.candidates.shape[1] == 4  # the inactive row keeps its proposal
    with pytest.raises(ValueError, match=r"active must be \(2,\) bools"):
        refiner.refine({"state": torch.zeros(2, ARX_LIFT.state_dim)}, acts, active=[True])
