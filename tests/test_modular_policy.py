"""ModularCameraPolicy: checkpoint round trip, the encoder check, the queue, the SB3 protocol, bad input."""

import copy
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from modular_toys import toy_state_policy

import dt_gym  # noqa: F401  (registers the envs)
from dt_gym.assets import shipped_bundle
from dt_gym.checkpoint import CheckpointError
from dt_gym.envs.pybullet.env import PRIVILEGED_NAMES
from dt_gym.envs.pybullet.tasks import TASKS
from dt_gym.experiments.modular_policy import estimator_model, fit_estimator
from dt_gym.models.object_estimator import ObjectEstimator, file_sha256
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.modular_policy import PRIVILEGED_ORDER, SHIPPED_MODULAR, TASK_ORDER, ModularCameraPolicy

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
    estimators = {}
    for task, span in (("pick_place", slice(3, 9)), ("open_drawer", slice(9, 15))):
        _, arrays = fit_estimator(feats, rng.normal(size=(100, span.stop - span.start)), np.arange(100) // 10, 5)
        estimators[task] = estimator_model(arrays, task, digest)
    return encoder, estimators, sp, digest


def _obs(seed=0, task="pick_place"):
    env = gym.make(f"dt_gym/ArxLift-{''.join(w.title() for w in task.split('_'))}-v0", image_size=64)
    obs, _ = env.reset(seed=seed)
    env.close()
    return obs


def test_the_layout_constants_are_the_envs():
    assert PRIVILEGED_ORDER == PRIVILEGED_NAMES and TASK_ORDER == tuple(TASKS)


def test_a_saved_policy_loads_back_and_plans_the_same_chunks(parts, tmp_path):
    encoder, estimators, sp, digest = parts
    policy = ModularCameraPolicy(encoder, estimators, sp, execute=4, task="pick_place", encoder_sha256=digest)
    obs = _obs()
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (1, 16, 11) and np.all(np.abs(chunk) <= 1)
    assert list(policy.last_estimate) == list(PRIVILEGED_NAMES[3:9])
    policy.save_pretrained(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "modular.json").read_text())
    assert meta == {"kind": "modular_camera_policy", "execute": 4, "tasks": ["pick_place", "open_drawer"],
                    "encoder_sha256": digest}
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m", task="pick_place")
    np.testing.assert_array_equal(loaded.predict_chunk(obs), chunk)
    drawer = _obs(1, "open_drawer")
    np.testing.assert_array_equal(loaded.predict_chunk(drawer, task="open_drawer"),
                                  policy.predict_chunk(drawer, task="open_drawer"))
    # a 96 px camera is resized to the encoder's 64 px: the same features as the 64 px frame resized by hand
    from dt_gym.models.encoders import resize_images

    env = gym.make("dt_gym/ArxLift-PickPlace-v0", image_size=96)
    big, _ = env.reset(seed=0)
    env.close()
    small = {**big, **{k: resize_images(torch.from_numpy(big[k][None]), 64)[0].numpy()
                       for k in ("head_rgb", "wrist_rgb")}}
    np.testing.assert_array_equal(policy.features(big), policy.features(small))
    # the state input: the task one-hot, the estimator's entries, zeros where the task has no object
    seen = policy.object_state(policy.features(drawer), "open_drawer")
    assert seen[0, :3].tolist() == [0.0, 1.0, 0.0] and np.all(seen[0, 3:9] == 0) and np.all(seen[0, 9:] != 0)


def test_the_queue_replans_every_execute_steps_and_predict_follows_sb3(parts):
    encoder, estimators, sp, digest = parts
    policy = ModularCameraPolicy(encoder, estimators, sp, execute=3, task="pick_place", encoder_sha256=digest)
    obs = _obs()
    chunk = policy.predict_chunk(obs)[0]
    np.testing.assert_array_equal(policy.predict_action_chunk(obs)[0], chunk)
    assert policy.needs_replan()
    acts = [policy.select_action(obs) for _ in range(3)]
    np.testing.assert_array_equal(np.stack(acts), chunk[:3])
    assert policy.needs_replan()  # the queue of 3 is spent
    # SB3: a batch of two envs, each with its own queue; episode_start clears env 1's only
    batch = {k: np.stack([obs[k], _obs(5)[k]]) for k in obs}
    policy.reset()
    a, state = policy.predict(batch)
    assert a.shape == (2, 11) and state is None
    np.testing.assert_array_equal(a[0], chunk[0])
    single, _ = policy.predict(obs, episode_start=np.array([True]))
    np.testing.assert_array_equal(single, chunk[0])
    assert not policy.needs_replan(1)
    policy.predict(batch, episode_start=np.array([False, True]))
    assert len(policy._queues[1]) == 2 and len(policy._queues[0]) == 1  # env 0 kept its queue, env 1 replanned


def test_features_of_another_encoder_and_bad_input_are_refused_by_name(parts, tmp_path):
    encoder, estimators, sp, digest = parts
    policy = ModularCameraPolicy(encoder, estimators, sp, task="pick_place", encoder_sha256=digest)
    policy.save_pretrained(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "modular.json").read_text())
    (tmp_path / "m" / "modular.json").write_text(json.dumps({**meta, "encoder_sha256": "0" * 64}))
    with pytest.raises(CheckpointError, match="estimators were fitted on 000000000000"):
        ModularCameraPolicy.from_pretrained(tmp_path / "m")  # its own encoder/ was cut from another policy
    shutil.rmtree(tmp_path / "m" / "encoder")
    with pytest.raises(CheckpointError, match="fitted on the encoder 000000000000"):
        ModularCameraPolicy.from_pretrained(tmp_path / "m")  # the bundle's policy is another one
    (tmp_path / "m" / "modular.json").unlink()
    with pytest.raises(CheckpointError, match="no modular.json"):
        ModularCameraPolicy.from_pretrained(tmp_path / "m")
    other = ObjectEstimator(estimators["pick_place"].config.__class__(
        **{**estimators["pick_place"].config.to_dict(), "encoder_sha256": "f" * 64}),
        estimators["pick_place"].normalizer.stats_dict())
    with pytest.raises(CheckpointError, match="another policy checkpoint"):
        ModularCameraPolicy(encoder, {"pick_place": other}, sp, encoder_sha256=digest)
    obs = _obs()
    with pytest.raises(ValueError, match=r"lacks \['wrist_rgb'\]"):
        policy.predict_chunk({k: v for k, v in obs.items() if k != "wrist_rgb"})
    with pytest.raises(ValueError, match="no estimator for it"):
        policy.predict_chunk(obs, task="close_drawer")
    with pytest.raises(ValueError, match="no task given"):
        ModularCameraPolicy(encoder, estimators, sp).predict_chunk(obs)
    with pytest.raises(ValueError, match="NaN"):
        policy.estimators["pick_place"].estimate(np.full(4352, np.nan, np.float32))
    with pytest.raises(ValueError, match="execute must be in"):
        ModularCameraPolicy(encoder, estimators, sp, execute=17)


def _other_bundle(tmp_path) -> Path:
    """A bundle whose trajectory-guided policy is another network (the shipped action-only policy's weights)."""
    other = tmp_path / "bundle"
    (other / "policy_traj").mkdir(parents=True)
    for f in Path(shipped_bundle() / "policy_action_only").iterdir():
        shutil.copy(f, other / "policy_traj" / f.name)
    return other


def test_the_shipped_modular_policy_loads_with_the_encoder_it_was_fitted_on(tmp_path):
    policy = ModularCameraPolicy.from_pretrained(task="pick_place")
    assert set(policy.estimators) <= set(TASK_ORDER) and "pick_place" in policy.estimators
    meta = json.loads((shipped_bundle(SHIPPED_MODULAR) / "modular.json").read_text())
    assert policy.encoder_sha256 == meta["encoder_sha256"]
    if not (shipped_bundle(SHIPPED_MODULAR) / "encoder").is_dir():  # fitted on the shipped policy's encoder
        assert policy.encoder_sha256 == file_sha256(ENCODER_DIR / "model.safetensors")
        with pytest.raises(CheckpointError, match="pass the bundle it was fitted with"):
            ModularCameraPolicy.from_pretrained(bundle=str(_other_bundle(tmp_path)))
    else:  # it carries its own: another bundle's policy changes nothing
        obs = _obs()
        again = ModularCameraPolicy.from_pretrained(bundle=str(_other_bundle(tmp_path)), task="pick_place")
        np.testing.assert_array_equal(again.predict_chunk(obs), policy.predict_chunk(obs))


def test_a_checkpoint_with_its_own_encoder_ignores_the_bundle_and_keeps_its_features(parts, tmp_path):
    """The frozen encoder save_pretrained writes (encoder/) is a fraction of the policy's bytes and gives the same
    features bit for bit, whatever policy the bundle holds; a policy checkpoint is not a frozen encoder."""
    from dt_gym.models.frozen_encoder import load_frozen_encoder

    encoder, estimators, sp, digest = parts
    policy = ModularCameraPolicy(encoder, estimators, sp, task="pick_place", encoder_sha256=digest)
    policy.save_pretrained(tmp_path / "m")
    size = (tmp_path / "m" / "encoder" / "model.safetensors").stat().st_size
    assert size < (ENCODER_DIR / "model.safetensors").stat().st_size / 3
    other = _other_bundle(tmp_path)
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m", bundle=str(other), task="pick_place")
    obs = _obs(2, "open_drawer")
    np.testing.assert_array_equal(loaded.features(obs), policy.features(obs))
    np.testing.assert_array_equal(loaded.predict_chunk(obs, task="open_drawer"),
                                  policy.predict_chunk(obs, task="open_drawer"))
    model, source = load_frozen_encoder(tmp_path / "m" / "encoder")
    assert source == digest and not model.training
    with pytest.raises(CheckpointError, match="not a frozen image encoder"):
        load_frozen_encoder(ENCODER_DIR)
    # adding the encoder to a checkpoint that lacks one writes it alone
    shutil.rmtree(tmp_path / "m" / "encoder")
    before = {p.name: p.read_bytes() for p in (tmp_path / "m" / "estimator_pick_place").iterdir()}
    policy.save_pretrained(tmp_path / "m", parts=("encoder",))
    assert {p.name: p.read_bytes() for p in (tmp_path / "m" / "estimator_pick_place").iterdir()} == before
    np.testing.assert_array_equal(ModularCameraPolicy.from_pretrained(tmp_path / "m", bundle=str(other))
                                  .features(obs), policy.features(obs))


def test_modular_eval_pairs_a_checkpoint_with_the_image_policy_and_never_mixes_checkpoints(parts, tmp_path):
    from dt_gym.experiments import modular_eval

    encoder, estimators, sp, digest = parts
    ModularCameraPolicy(encoder, estimators, sp, task="pick_place", encoder_sha256=digest).save_pretrained(
        tmp_path / "m")
    argv = ["--out", str(tmp_path / "run"), "--checkpoint", str(tmp_path / "m"), "--episodes", "2",
            "--tasks", "pick_place", "--max-steps", "10", "--seed", "7"]
    assert modular_eval.main(argv) == 0
    data = json.loads((tmp_path / "run" / "modular_eval.json").read_text())
    cells = {c["arm"]: c for c in data["cells"]}
    assert set(cells) == {"image_policy", "modular"} and data["checkpoint"]["tasks"] == ["pick_place", "open_drawer"]
    for c in cells.values():
        assert [e["seed"] for e in c["per_episode"]] == [7, 8] and all(e["steps"] == 10 for e in c["per_episode"])
    assert "first_error_cm" in cells["modular"]["per_episode"][0]
    assert set(data["settings"]["checkpoint_sha256"]) == {"modular.json", "state_policy/model.safetensors",
                                                          "estimator_pick_place/model.safetensors",
                                                          "estimator_open_drawer/model.safetensors",
                                                          "encoder/model.safetensors"}
    markdown, _ = modular_eval.tables(data["cells"])
    assert markdown == (tmp_path / "run" / "modular_eval.md").read_text().strip()
    # another checkpoint in the same output directory is refused, not mixed
    ModularCameraPolicy(encoder, {"pick_place": estimators["pick_place"]}, sp, encoder_sha256=digest
                        ).save_pretrained(tmp_path / "m2")
    with pytest.raises(ValueError, match="checkpoint_sha256"):
        modular_eval.main([*argv[:3], str(tmp_path / "m2"), *argv[4:]])
    with pytest.raises(ValueError, match="no estimator for"):
        modular_eval.main(["--out", str(tmp_path / "r3"), "--checkpoint", str(tmp_path / "m2"), "--tasks",
                           "close_drawer", "--episodes", "1", "--max-steps", "5"])


def test_sb3_evaluate_policy_runs_the_shipped_modular_policy_on_a_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    policy = ModularCameraPolicy.from_pretrained(task="open_drawer")
    venv = make_vec_env("dt_gym/ArxLift-OpenDrawer-v0", n_envs=2, seed=100_000,
                        env_kwargs={"max_episode_steps": 12, "image_size": 64})
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=2, return_episode_rewards=True)
    venv.close()
    assert lengths == [12, 12] and len(rewards) == 2
    # each env kept its own queue: 12 steps at execute 8 is two replans per env
    assert set(policy._queues) == {0, 1}


def test_the_rounds_curve_reads_runs_on_the_same_seeds_and_refuses_two_runs_of_one_setting(tmp_path):
    from dt_gym.experiments.modular_curve import collect_runs, curve_table

    def run(name, rounds, seeds, wins, **settings):
        d = tmp_path / "res" / name
        d.mkdir(parents=True)
        cells = [{"kind": "frames", "round": r + 1, "episodes": 60, "frames": 100, "success": 30 + r}
                 for r in range(rounds)]
        cells.append({"kind": "eval", "per_episode": [{"seed": s, "success": s < seeds[0] + wins} for s in seeds]})
        (d / "modular_policy.json").write_text(json.dumps({"settings": {
            "task": "open_drawer", "estimator_rounds": rounds, "baseline": "none.json", **settings}, "cells": cells}))

    run("a", 0, range(5, 9), 1)
    run("b", 2, range(5, 9), 3)
    run("other_seeds", 1, range(50, 54), 4)
    run("other_state_policy", 2, range(5, 9), 4, state_policy="runs/state_ceiling/models/state_demos")  # not on it
    runs = collect_runs(tmp_path / "res", 5, 4, root=tmp_path)
    assert [(r["rounds"], r["onpolicy_frames"], r["rollout_success"]) for r in runs] == [
        (0, 0, []), (2, 200, ["30/60", "31/60"])]
    markdown, rows = curve_table(runs)
    assert [r["successes"] for r in rows] == [1, 3] and "| open_drawer | 2 | 200 | 30/60, 31/60 |" in markdown
    run("c", 2, range(5, 9), 2)
    with pytest.raises(ValueError, match="both hold open_drawer at 2 rounds"):
        collect_runs(tmp_path / "res", 5, 4, root=tmp_path)


def test_half_precision_storage_halves_the_weights_keeps_the_statistics_and_loads_as_float32(parts, tmp_path):
    from safetensors.torch import load_file

    from dt_gym.models.state_policy import StateChunkPolicy

    sp = parts[2]
    sp.save_pretrained(tmp_path / "full")
    sp.save_pretrained(tmp_path / "half", weights_dtype="float16")
    full, half = load_file(str(tmp_path / "full" / "model.safetensors")), load_file(
        str(tmp_path / "half" / "model.safetensors"))
    params = {k for k, _ in sp.named_parameters()}
    assert params and all(half[k].dtype == torch.float16 for k in params)
    assert all(half[k].dtype == torch.float32 and torch.equal(half[k], full[k]) for k in half if k not in params)
    assert json.loads((tmp_path / "half" / "config.json").read_text())["weights_dtype"] == "float16"
    assert "weights_dtype" not in json.loads((tmp_path / "full" / "config.json").read_text())
    loaded = StateChunkPolicy.from_pretrained(tmp_path / "half")
    for k, v in loaded.state_dict().items():
        assert v.dtype == torch.float32
        expected = full[k].half().float() if k in params else full[k]
        assert torch.equal(v, expected), k
    assert not torch.equal(loaded.state_dict()[sorted(params)[0]], full[sorted(params)[0]])  # it did round
    # what dt-gym exp modular-eval evaluates before an export is what the export stores
    from dt_gym.experiments.modular_eval import rounded_state_policy

    rounded = rounded_state_policy(tmp_path / "full", "float16")
    assert all(torch.equal(a, b) for a, b in zip(rounded.state_dict().values(), loaded.state_dict().values()))
    loaded.save_pretrained(tmp_path / "again")  # a re-save keeps the precision it was loaded at
    assert load_file(str(tmp_path / "again" / "model.safetensors"))[sorted(params)[0]].dtype == torch.float16
    with pytest.raises(ValueError, match="weights_dtype must be one of"):
        sp.save_pretrained(tmp_path / "bad", weights_dtype="int8")


def test_a_task_with_its_own_state_policy_runs_it_saves_it_and_loads_it_back(parts, tmp_path):
    encoder, estimators, sp, digest = parts
    rng = np.random.default_rng(1)
    other = toy_state_policy(rng, seed=1)
    shared = ModularCameraPolicy(encoder, estimators, sp, encoder_sha256=digest)
    mixed = ModularCameraPolicy(encoder, estimators, sp, encoder_sha256=digest,
                                task_state_policies={"open_drawer": other})
    assert mixed.state_policy_for("open_drawer") is other and mixed.state_policy_for("pick_place") is sp
    pick, drawer = _obs(), _obs(1, "open_drawer")
    np.testing.assert_array_equal(mixed.predict_chunk(pick, task="pick_place"),
                                  shared.predict_chunk(pick, task="pick_place"))
    own = mixed.predict_chunk(drawer, task="open_drawer")
    assert not np.array_equal(own, shared.predict_chunk(drawer, task="open_drawer"))
    mixed.save_pretrained(tmp_path / "m", weights_dtype={"state_policy_open_drawer": "float16"})
    meta = json.loads((tmp_path / "m" / "modular.json").read_text())
    assert meta["task_state_policies"] == ["open_drawer"]
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m")
    np.testing.assert_array_equal(loaded.predict_chunk(pick, task="pick_place"),
                                  shared.predict_chunk(pick, task="pick_place"))
    np.testing.assert_allclose(loaded.predict_chunk(drawer, task="open_drawer"), own, atol=2e-2)
    # writing one part into a copy leaves the other files byte-identical
    shutil.copytree(tmp_path / "m", tmp_path / "copy")
    loaded.save_pretrained(tmp_path / "copy", parts=("state_policy_open_drawer",))
    assert file_sha256(tmp_path / "copy" / "estimator_pick_place" / "model.safetensors") == file_sha256(
        tmp_path / "m" / "estimator_pick_place" / "model.safetensors")
    with pytest.raises(ValueError, match="lacks"):
        loaded.save_pretrained(tmp_path / "empty", parts=("state_policy_open_drawer",))
    # the frozen encoder is stored at its source precision: a dtype for it would be ignored, so it is refused
    with pytest.raises(ValueError, match=r"\['encoder'\] are not parts"):
        loaded.save_pretrained(tmp_path / "enc16", weights_dtype={"encoder": "float16"})
    assert not (tmp_path / "enc16").exists()
    with pytest.raises(ValueError, match="which have no estimator"):
        ModularCameraPolicy(encoder, estimators, sp, task_state_policies={"close_drawer": other})
    meta["task_state_policies"] = ["close_drawer"]
    (tmp_path / "m" / "modular.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="task_state_policies must list tasks"):
        ModularCameraPolicy.from_pretrained(tmp_path / "m")


def test_modular_eval_overrides_a_tasks_state_policy_compares_two_checkpoints_and_exports(parts, tmp_path):
    from dt_gym.experiments import modular_eval

    encoder, estimators, sp, digest = parts
    ModularCameraPolicy(encoder, estimators, sp, encoder_sha256=digest).save_pretrained(tmp_path / "m")
    sp_dir = sp.save_pretrained(tmp_path / "sp_copy")
    argv = ["--out", str(tmp_path / "run"), "--checkpoint", str(tmp_path / "m"), "--episodes", "2", "--tasks",
            "pick_place", "--max-steps", "10", "--seed", "7", "--arms", "modular", "compare", "--compare",
            str(tmp_path / "m"), "--task-state-policy", f"pick_place={sp_dir}", "--task-state-policy-dtype",
            "float16", "--export", str(tmp_path / "exported")]
    assert modular_eval.main(argv) == 0
    data = json.loads((tmp_path / "run" / "modular_eval.json").read_text())
    assert data["settings"]["task_state_policy_dtype"] == "float16"
    assert set(data["settings"]["task_state_policy_sha256"]) == {"pick_place"}
    assert data["settings"]["compare_sha256"] == modular_eval.checkpoint_digests(tmp_path / "m")
    (pair,) = data["summary"]["modular_vs_compare"]
    cells = {c["arm"]: c for c in data["cells"]}
    a, b = ([e["success"] for e in cells[arm]["per_episode"]] for arm in ("modular", "compare"))
    assert (pair["wins"], pair["losses"]) == (sum(x and not y for x, y in zip(a, b)),
                                              sum(y and not x for x, y in zip(a, b)))
    assert "modular vs compare" in (tmp_path / "run" / "modular_eval.md").read_text()
    # the export: the checkpoint's files copied unchanged, the override stored at float16
    out = tmp_path / "exported"
    assert json.loads((out / "modular.json").read_text())["task_state_policies"] == ["pick_place"]
    assert file_sha256(out / "state_policy" / "model.safetensors") == file_sha256(
        tmp_path / "m" / "state_policy" / "model.safetensors")
    assert json.loads((out / "state_policy_pick_place" / "config.json").read_text())["weights_dtype"] == "float16"
    # the exported checkpoint replays the overridden arm's episodes
    assert modular_eval.main(["--out", str(tmp_path / "run2"), "--checkpoint", str(out), "--episodes", "2",
                              "--tasks", "pick_place", "--max-steps", "10", "--seed", "7", "--arms", "modular"]) == 0
    again = json.loads((tmp_path / "run2" / "modular_eval.json").read_text())["cells"][0]["per_episode"]
    assert again == cells["modular"]["per_episode"]
    with pytest.raises(ValueError, match="task_state_policy: .*which have no estimator"):
        modular_eval.main(["--out", str(tmp_path / "r4"), "--checkpoint", str(tmp_path / "m"), "--tasks",
                           "pick_place", "--episodes", "1", "--max-steps", "5", "--arms", "modular",
                           "--task-state-policy", f"close_drawer={sp_dir}"])
    with pytest.raises(SystemExit):  # the arm without the directory: one line from the parser
        modular_eval.main(["--out", str(tmp_path / "r3"), "--arms", "compare"])
    with pytest.raises(SystemExit):
        modular_eval.main(["--out", str(tmp_path / "r3"), "--task-state-policy", "pick_place"])


def test_exporting_a_second_task_leaves_the_first_tasks_files_as_they_were(parts, tmp_path):
    from dt_gym.experiments.modular_policy import export_policy

    encoder, estimators, sp, digest = parts
    for task in ("pick_place", "open_drawer"):
        export_policy(tmp_path / "m", ModularCameraPolicy(encoder, {task: estimators[task]}, sp, task=task,
                                                          encoder_sha256=digest), task)
        if task == "pick_place":
            first = {p: (file_sha256(f), f.stat().st_ino) for p in ("state_policy", "estimator_pick_place")
                     for f in [tmp_path / "m" / p / "model.safetensors"]}
    # not rewritten at all (an atomic re-save is a new inode even where its bytes come out the same)
    assert {p: (file_sha256(f), f.stat().st_ino) for p in first for f in [tmp_path / "m" / p / "model.safetensors"]
            } == first
    assert set(ModularCameraPolicy.from_pretrained(tmp_path / "m").estimators) == {"pick_place", "open_drawer"}


def test_exporting_a_task_with_another_state_policy_stores_it_as_that_tasks_own(parts, tmp_path):
    from dt_gym.experiments.modular_policy import export_policy

    encoder, estimators, sp, digest = parts
    other = copy.deepcopy(sp)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.01)
    export_policy(tmp_path / "m", ModularCameraPolicy(encoder, {"pick_place": estimators["pick_place"]}, sp,
                                                      task="pick_place", encoder_sha256=digest), "pick_place")
    first = {p: (file_sha256(f), f.stat().st_ino) for p in ("state_policy", "estimator_pick_place")
             for f in [tmp_path / "m" / p / "model.safetensors"]}
    own = ModularCameraPolicy(encoder, {"open_drawer": estimators["open_drawer"]}, other, task="open_drawer",
                              encoder_sha256=digest)
    export_policy(tmp_path / "m", own, "open_drawer", "float16")
    assert {p: (file_sha256(f), f.stat().st_ino) for p in first for f in [tmp_path / "m" / p / "model.safetensors"]
            } == first
    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "m")
    assert set(loaded.task_state_policies) == {"open_drawer"}
    assert json.loads((tmp_path / "m" / "state_policy_open_drawer" / "config.json").read_text())[
        "weights_dtype"] == "float16"
    # the parameters rounded to float16 (the normalization statistics stay float32)
    rounded = {k: v.detach().half().float() for k, v in other.named_parameters()}
    stored = dict(loaded.state_policy_for("open_drawer").named_parameters())
    assert all(torch.equal(stored[k], rounded[k]) for k in rounded)
    shared = dict(loaded.state_policy.named_parameters())
    assert any(not torch.equal(stored[k], shared[k]) for k in shared)
    # exported again with the shared state policy, the task's own is dropped from the file list and the disk
    export_policy(tmp_path / "m", ModularCameraPolicy(encoder, {"open_drawer": estimators["open_drawer"]}, sp,
                                                      task="open_drawer", encoder_sha256=digest), "open_drawer")
    assert not (tmp_path / "m" / "state_policy_open_drawer").exists()
    assert ModularCameraPolicy.from_pretrained(tmp_path / "m").task_state_policies == {}
