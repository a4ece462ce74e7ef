"""ModularCameraPolicy with an ensemble of estimator fits: the mean of the fits, one fit exactly itself, the
checkpoint layout, refusals by name, and `dt-gym exp modular-policy --estimator-fits` at CI scale."""

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from modular_toys import toy_state_policy

import dt_gym  # noqa: F401  (registers the envs)
from dt_gym.assets import shipped_bundle
from dt_gym.checkpoint import CheckpointError
from dt_gym.experiments import modular_policy as mp
from dt_gym.models.object_estimator import ObjectEstimator, ObjectEstimatorConfig, file_sha256
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.modular_policy import PRIVILEGED_ORDER, ModularCameraPolicy, estimator_dir

pytestmark = pytest.mark.usefixtures("one_thread")

ENCODER_DIR = shipped_bundle() / "policy_traj"


@pytest.fixture(scope="module")
def parts():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    encoder = TrajectoryGuidedPolicyModel.from_pretrained(ENCODER_DIR)
    digest = file_sha256(ENCODER_DIR / "model.safetensors")
    sp = toy_state_policy(rng)
    feats = rng.normal(size=(100, 4352)).astype(np.float32)
    target = rng.normal(size=(100, 6))
    fits = [mp.estimator_model(mp.fit_estimator(feats, target, np.arange(100) // 10, 5, seed=s)[1], "pick_place",
                               digest) for s in (0, 1, 2)]
    env = gym.make("dt_gym/ArxLift-PickPlace-v0", image_size=64)
    obs, _ = env.reset(seed=0)
    env.close()
    return encoder, fits, sp, digest, obs


def test_an_ensemble_averages_its_fits_and_one_fit_is_exactly_the_single_estimator(parts):
    encoder, fits, sp, digest, obs = parts
    single = ModularCameraPolicy(encoder, {"pick_place": fits[0]}, sp, task="pick_place", encoder_sha256=digest)
    listed = ModularCameraPolicy(encoder, {"pick_place": [fits[0]]}, sp, task="pick_place", encoder_sha256=digest)
    pair = ModularCameraPolicy(encoder, {"pick_place": fits[:2]}, sp, task="pick_place", encoder_sha256=digest)
    feats = single.features(obs)
    cols = [PRIVILEGED_ORDER.index(o) for o in fits[0].config.outputs]
    np.testing.assert_array_equal(listed.object_state(feats), single.object_state(feats))
    np.testing.assert_array_equal(listed.predict_chunk(obs), single.predict_chunk(obs))
    a, b = fits[0].estimate(feats), fits[1].estimate(feats)
    assert np.abs(a - b).max() > 1e-3  # two seeds, two fits: the mean is not either of them
    mean = pair.object_state(feats)
    np.testing.assert_allclose(mean[:, cols], (a + b) / 2, rtol=1e-6, atol=1e-6)
    assert mean[0, 0] == 1.0 and np.count_nonzero(mean[:, [i for i in range(15) if i not in cols and i]]) == 0
    assert pair.estimators["pick_place"] is fits[0] and len(pair.estimator_fits["pick_place"]) == 2
    pair.predict_chunk(obs)
    np.testing.assert_allclose(list(pair.last_estimate.values()), (a[0] + b[0]) / 2, rtol=1e-6, atol=1e-6)


def test_an_ensemble_round_trips_through_its_checkpoint_and_a_damaged_one_is_refused_by_name(parts, tmp_path):
    encoder, fits, sp, digest, obs = parts
    policy = ModularCameraPolicy(encoder, {"pick_place": fits}, sp, task="pick_place", encoder_sha256=digest)
    policy.save_pretrained(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "modular.json").read_text())
    assert meta["estimator_fits"] == {"pick_place": 3}
    assert [estimator_dir("pick_place", i) for i in range(3)] == [
        "estimator_pick_place", "estimator_pick_place_fit1", "estimator_pick_place_fit2"]
    assert all((tmp_path / "m" / estimator_dir("pick_place", i) / "model.safetensors").is_file() for i in range(3))
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m", task="pick_place")
    assert len(loaded.estimator_fits["pick_place"]) == 3
    np.testing.assert_array_equal(loaded.predict_chunk(obs), policy.predict_chunk(obs))
    # one fit: no estimator_fits entry, the layout every earlier checkpoint has
    ModularCameraPolicy(encoder, {"pick_place": fits[0]}, sp, encoder_sha256=digest).save_pretrained(tmp_path / "one")
    assert "estimator_fits" not in json.loads((tmp_path / "one" / "modular.json").read_text())

    shutil.copytree(tmp_path / "m", tmp_path / "lost")
    shutil.rmtree(tmp_path / "lost" / "estimator_pick_place_fit2")
    with pytest.raises(CheckpointError, match="estimator_pick_place_fit2"):
        ModularCameraPolicy.from_pretrained(tmp_path / "lost")
    for bad in ({"pick_place": 0}, {"close_drawer": 2}, {"pick_place": "3"}, [3]):
        (tmp_path / "m" / "modular.json").write_text(json.dumps({**meta, "estimator_fits": bad}))
        with pytest.raises(CheckpointError, match="estimator_fits"):
            ModularCameraPolicy.from_pretrained(tmp_path / "m")


def test_an_ensemble_of_fits_of_other_entries_or_none_is_refused(parts):
    encoder, fits, sp, digest, _ = parts
    cfg = ObjectEstimatorConfig(**{**fits[0].config.to_dict(), "outputs": PRIVILEGED_ORDER[3:6]})
    stats = {"features": {"mean": [0.0] * 4352, "std": [1.0] * 4352}, "target": {"mean": [0.0] * 3, "std": [1.0] * 3}}
    with pytest.raises(ValueError, match="different entries"):
        ModularCameraPolicy(encoder, {"pick_place": [fits[0], ObjectEstimator(cfg, stats)]}, sp)
    with pytest.raises(ValueError, match="empty ensemble"):
        ModularCameraPolicy(encoder, {"pick_place": []}, sp)


def test_estimator_fits_adds_fits_of_the_last_rounds_frames_and_redoes_nothing_else(tmp_path):
    rng = np.random.default_rng(0)
    sp = toy_state_policy(rng, windows=400, steps=20)
    sp.save_pretrained(tmp_path / "sp")
    cells = tmp_path / "run" / "cells"
    # a baseline file whose runs are on other seeds: nothing to pair with, so no baseline row (was an IndexError)
    (tmp_path / "base.json").write_text(json.dumps({"cells": [{"arm": "image_policy", "task": "pick_place",
                                                               "per_episode": [{"seed": 1, "success": True}]}]}))
    argv = ["--out", str(tmp_path / "run"), "--episodes", "2", "--record-episodes", "2", "--estimator-steps", "20",
            "--max-steps", "10", "--state-policy", str(tmp_path / "sp"), "--baseline", str(tmp_path / "none.json"),
            "--estimator-rounds", "1", "--export", str(tmp_path / "exported")]
    assert mp.main([*argv, "--estimator-fits", "2", "--baseline", str(tmp_path / "base.json")]) == 0
    assert "image_policy" not in (tmp_path / "run" / "modular_policy.md").read_text()
    stamps = {p.name: p.stat().st_mtime_ns for p in cells.glob("*.json")}
    assert {"frames.json", "estimator.json", "frames_onpolicy_1.json", "estimator_1.json", "estimator_1_fit1.json",
            "eval_r1_x2_300000-300001.json"} <= set(stamps)
    data = json.loads((tmp_path / "run" / "modular_policy.json").read_text())
    assert [(c["kind"], c.get("fit")) for c in data["cells"]] == [
        ("frames", None), ("estimator", 0), ("estimator", 1), ("eval", None)]
    assert "ensemble of 2" in (tmp_path / "run" / "modular_policy.md").read_text()
    # the second fit: another seed on the same frames, another estimator
    with np.load(cells / "estimator_1.npz") as f0, np.load(cells / "estimator_1_fit1.npz") as f1:
        nets = [k for k in f0.files if k.startswith("net.")]
        assert nets and any(not np.array_equal(f0[k], f1[k]) for k in nets)
    assert json.loads((tmp_path / "exported" / "modular.json").read_text())["estimator_fits"] == {"pick_place": 2}
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "exported", task="pick_place")
    run = next(c for c in data["cells"] if c["kind"] == "eval")
    assert mp.run_modular(loaded, mp.TASK_ENVS["pick_place"], "pick_place", [300000], max_steps=10) == \
        run["per_episode"][:1]  # the exported ensemble is the policy that ran
    # K = 1 in the same store: the plain run's cells, nothing refit; the export drops the stale second fit
    assert mp.main(argv) == 0
    assert all(p.stat().st_mtime_ns == stamps[p.name] for p in cells.glob("*.json") if p.name in stamps)
    assert (cells / "eval_r1_300000-300001.json").is_file()
    assert not (tmp_path / "exported" / "estimator_pick_place_fit1").exists()
    assert "estimator_fits" not in json.loads((tmp_path / "exported" / "modular.json").read_text())
    with pytest.raises(SystemExit):
        mp.main([*argv, "--estimator-fits", "0"])


def test_export_stores_fits_at_the_asked_precision_and_leaves_a_tasks_own_state_policy_it_already_holds(
        parts, tmp_path):
    import copy

    from safetensors import safe_open

    encoder, fits, sp, digest, obs = parts
    ModularCameraPolicy(encoder, {"pick_place": fits[0]}, sp, encoder_sha256=digest).save_pretrained(tmp_path / "m")
    own = copy.deepcopy(sp)
    with torch.no_grad():
        next(own.parameters()).add_(0.5)  # another state policy: stored as the task's own
    mp.export_policy(tmp_path / "m", ModularCameraPolicy(encoder, {"pick_place": fits[0]}, own, task="pick_place",
                                                         encoder_sha256=digest), "pick_place")
    own_file = tmp_path / "m" / "state_policy_pick_place" / "model.safetensors"
    before = own_file.read_bytes()
    policy = ModularCameraPolicy(encoder, {"pick_place": fits[:2]}, own, task="pick_place", encoder_sha256=digest)
    mp.export_policy(tmp_path / "m", policy, "pick_place", estimator_dtype="float16")
    assert own_file.read_bytes() == before  # the same weights already there: not rewritten
    for name in ("estimator_pick_place", "estimator_pick_place_fit1"):
        with safe_open(tmp_path / "m" / name / "model.safetensors", "np") as f:
            assert {f.get_tensor(k).dtype for k in f.keys() if k.startswith("net.")} == {np.dtype("float16")}
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m", task="pick_place")
    assert json.loads((tmp_path / "m" / "modular.json").read_text())["task_state_policies"] == ["pick_place"]
    # float16 storage: the estimate moves by the rounding of the weights only
    feats = policy.features(obs)
    np.testing.assert_allclose(loaded.object_state(feats), policy.object_state(feats), atol=2e-2)
    assert not np.array_equal(loaded.object_state(feats), policy.object_state(feats))


def test_estimator_hidden_sets_the_fits_width_in_its_own_store(tmp_path):
    feats = np.random.default_rng(1).normal(size=(100, 12)).astype(np.float32)
    _, arrays = mp.fit_estimator(feats, feats[:, :6] * 0.1, np.arange(100) // 10, 5, hidden=16)
    est = mp.estimator_model(arrays, "pick_place")
    assert (est.config.hidden, est.config.depth) == (16, 2) and est.estimate(feats[:3]).shape == (3, 6)
    assert mp.estimator_model(mp.fit_estimator(feats, feats[:, :6], np.arange(100) // 10, 5)[1],
                              "pick_place").config.hidden == 256
    with pytest.raises(ValueError, match="estimator_hidden"):
        mp.ModularPolicyArgs(estimator_hidden=0, state_policy=str(ENCODER_DIR))
    with pytest.raises(ValueError, match="export_estimator_dtype"):
        mp.ModularPolicyArgs(export_estimator_dtype="int3", state_policy=str(ENCODER_DIR))


def test_modular_eval_pairs_a_candidate_with_the_compare_arm_another_run_computed(parts, tmp_path):
    from dt_gym.experiments import modular_eval

    encoder, fits, sp, digest, _ = parts
    ModularCameraPolicy(encoder, {"pick_place": fits[0]}, sp, encoder_sha256=digest).save_pretrained(tmp_path / "a")
    ModularCameraPolicy(encoder, {"pick_place": fits[:2]}, sp, encoder_sha256=digest).save_pretrained(tmp_path / "b")
    common = ["--episodes", "2", "--tasks", "pick_place", "--max-steps", "10", "--seed", "7"]
    # the baseline run: candidate a against the compare checkpoint b
    assert modular_eval.main(["--out", str(tmp_path / "base"), "--checkpoint", str(tmp_path / "a"), "--arms",
                              "modular", "compare", "--compare", str(tmp_path / "b"), *common]) == 0
    base = json.loads((tmp_path / "base" / "modular_eval.json").read_text())
    # candidate b in its own run, paired with the baseline run's compare cells: nothing of b's recomputed twice
    argv = ["--out", str(tmp_path / "cand"), "--checkpoint", str(tmp_path / "b"), "--arms", "modular",
            "--compare-run", str(tmp_path / "base"), *common]
    assert modular_eval.main(argv) == 0
    data = json.loads((tmp_path / "cand" / "modular_eval.json").read_text())
    assert [c["arm"] for c in data["cells"]] == ["modular"]  # the borrowed cell is not this run's
    assert data["compare_run"]["compare_sha256"] == base["settings"]["compare_sha256"]
    (pair,) = data["summary"]["modular_vs_compare"]
    assert pair["n"] == 2 and pair["wins"] == pair["losses"] == 0  # b against itself: the same episodes
    assert data["cells"][0]["per_episode"] == next(c for c in base["cells"] if c["arm"] == "compare")["per_episode"]
    markdown, _ = modular_eval.tables(data["cells"] + data["compare_run"]["cells"])
    assert markdown == (tmp_path / "cand" / "modular_eval.md").read_text().strip() and "modular vs compare" in markdown
    # a candidate's run lends the compare arm it borrowed, named after the run that computed it
    chained = ["--out", str(tmp_path / "chain"), "--checkpoint", str(tmp_path / "a"), "--arms", "modular",
               "--compare-run", str(tmp_path / "cand"), *common]
    assert modular_eval.main(chained) == 0
    lent = json.loads((tmp_path / "chain" / "modular_eval.json").read_text())["compare_run"]
    assert lent == {**data["compare_run"], "dir": str(tmp_path / "base")}
    # a borrow that cannot pair is refused before any episode runs (nothing of the evaluation is lost to it)
    with pytest.raises(ValueError, match="ran seeds 7..8"):
        modular_eval.main(["--out", str(tmp_path / "c2"), *argv[2:-1], "9"])
    assert not list((tmp_path / "c2").glob("cells/eval_*"))
    with pytest.raises(SystemExit):
        modular_eval.main([*argv, "--compare", str(tmp_path / "a")])
    with pytest.raises(SystemExit):
        modular_eval.main(["--out", str(tmp_path / "c3"), "--compare-run", str(tmp_path / "nothing"), *common])
