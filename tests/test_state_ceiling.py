"""The state-only ceiling: privileged object state, recorded windows, the chunk regressor, the experiment."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from modular_toys import toy_state_policy

import dt_gym  # noqa: F401  (registers the envs)
from dt_gym.envs.pybullet.env import PRIVILEGED_NAMES
from dt_gym.experiments.state_ceiling import main, position_offsets, record_windows, tables
from dt_gym.models.state_policy import StateChunkPolicy, StatePolicyConfig
from dt_gym.training.state_policy import fit_state_policy

pytestmark = pytest.mark.usefixtures("one_thread")


def _in_base_frame(env, p):
    x, y, yaw = env.unwrapped.robot.base_pose_true()
    d = np.asarray(p, float) - np.array([x, y, 0.0])
    return np.array([np.cos(yaw) * d[0] + np.sin(yaw) * d[1], -np.sin(yaw) * d[0] + np.cos(yaw) * d[1], d[2]])


def test_privileged_state_is_the_objects_in_the_true_base_frame_and_follows_the_base():
    env = gym.make("dt_gym/ArxLift-PickPlace-v0", obs_mode="state")
    env.reset(seed=3)
    u = env.unwrapped
    s = u.privileged_state()
    assert s.shape == (len(PRIVILEGED_NAMES),) and s.dtype == np.float32
    assert s[:3].tolist() == [1.0, 0.0, 0.0] and np.all(s[9:] == 0)  # pick-and-place: no drawer entries
    np.testing.assert_allclose(s[3:6], _in_base_frame(env, u.task.fruit_position()), atol=1e-5)
    np.testing.assert_allclose(s[6:9], _in_base_frame(env, u.task.bowl_position), atol=1e-5)
    forward = np.zeros(11, np.float32)
    forward[0] = 1.0  # drive forward: the (unmoved) fruit comes closer along the base's x axis
    for _ in range(5):
        env.step(forward)
    assert u.privileged_state()[3] < s[3] - 0.02
    env.close()
    env = gym.make("dt_gym/ArxLift-CloseDrawer-v0", obs_mode="state")
    _, info = env.reset(seed=4)
    s = env.unwrapped.privileged_state()
    assert s[:3].tolist() == [0.0, 0.0, 1.0] and np.all(s[3:9] == 0)
    assert s[14] == pytest.approx(info["drawer_opening"], abs=1e-6) and s[14] > 0.1  # the close task starts open
    assert np.hypot(s[12], s[13]) == pytest.approx(1.0, abs=1e-5) and s[12] < 0  # the drawer opens toward the robot
    env.close()


def test_recorded_demo_windows_are_the_executed_actions_and_dart_windows_the_clean_experts_chunks():
    rec, arr = record_windows("dt_gym/ArxLift-OpenDrawer-v0", [5], max_steps=40)
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state", max_episode_steps=40)
    obs, info = env.reset(seed=5)
    expert = env.unwrapped.make_expert(seed=5)
    acts = []
    for _ in range(40):
        acts.append(expert.act(obs, info))
        obs, _, _, trunc, info = env.step(acts[-1])
        if trunc:
            break
    env.close()
    acts = np.stack(acts)
    assert rec["windows"] == len(acts) == len(arr["inputs"]) == 40 and rec["episodes"] == 1
    np.testing.assert_array_equal(arr["targets"][3], acts[3:19])  # a demo window is what the expert then did
    assert arr["mask"][-1].sum() == 1 and arr["mask"][0].all()  # the last window holds one executed step
    np.testing.assert_array_equal(arr["targets"][-1], np.repeat(acts[-1:], 16, 0))  # padded with its last action
    assert np.all(arr["episode"] == 5) and arr["inputs"].shape == (40, 40)
    rec, dart = record_windows("dt_gym/ArxLift-OpenDrawer-v0", [5], noise="high", max_steps=40, label_every=2)
    assert rec["windows"] + sum(rec["skipped_states"].values()) == 20  # every second of 40 states
    # t = 0 is the reset state, the same with or without noise: its label is the clean expert's chunk there
    np.testing.assert_allclose(dart["targets"][0], arr["targets"][0], atol=1e-4)
    assert not np.allclose(dart["inputs"][5], arr["inputs"][10])  # later the noisy rollout went elsewhere
    # the ARX experts replay scripts with memory and report no intended action: they need their labeller
    with pytest.raises(TypeError, match="reports no intended_action"):
        record_windows("dt_gym/ArxLift-OpenDrawer-v0", [5], noise="actuation", max_steps=5, labels="intended")
    with pytest.raises(ValueError, match="labels: unknown"):
        record_windows("dt_gym/ArxLift-OpenDrawer-v0", [5], labels="guess")


def test_the_regressor_learns_a_known_chunk_map_deterministically_and_reloads_exactly(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 6)).astype(np.float32)
    w = rng.normal(size=(6, 4 * 11)).astype(np.float32) * 0.3
    y = np.tanh(x @ w).reshape(600, 4, 11)
    mask = np.ones((600, 4), bool)
    episode = np.repeat(np.arange(60), 10)
    cfg = StatePolicyConfig(input_dim=6, horizon=4, hidden=64, depth=2)
    m1, h1 = fit_state_policy(x, y, mask, episode, cfg, steps=600, batch_size=64, lr=3e-3, progress=False)
    m2, h2 = fit_state_policy(x, y, mask, episode, cfg, steps=600, batch_size=64, lr=3e-3, progress=False)
    assert h1["val_loss"] == h2["val_loss"] and h1["val_episodes"] == 6  # deterministic; split by episode
    baseline = float(((y - y.mean(0)) ** 2).mean())  # predicting the mean chunk
    assert h1["best_val_loss"] < 0.1 * baseline
    m1.save_pretrained(tmp_path / "sp")
    back = StateChunkPolicy.from_pretrained(tmp_path / "sp")
    torch.testing.assert_close(back.predict_chunk(x[:5]), m1.predict_chunk(x[:5]), rtol=0, atol=0)
    assert json.loads((tmp_path / "sp" / "config.json").read_text())["kind"] == "state_chunk_policy"
    with pytest.raises(ValueError, match="NaN"):
        m1.predict_chunk(np.full(6, np.nan))
    with pytest.raises(ValueError, match=r"inputs \(N, D\)"):
        fit_state_policy(x, y[:, :, 0], mask, episode, cfg, steps=1, progress=False)


def test_the_table_pairs_each_arm_with_the_image_policy_by_seed_and_counts_failures():
    def cell(arm, outcomes):
        return {"kind": "eval", "arm": arm, "task": "open_drawer", "per_episode": [
            {"seed": s, "success": ok, "steps": 10, "failure": "" if ok else "missed handle"}
            for s, ok in enumerate(outcomes)]}

    md, summary = tables([cell("image_policy", [1, 0, 0, 0, 1]), cell("state_demos", [1, 1, 1, 0, 0])])
    row = next(e for e in summary["arms"] if e["arm"] == "state_demos")
    assert (row["successes"], row["wins"], row["losses"], row["failures"]) == (3, 2, 1, {"missed handle": 2})
    assert "| open_drawer | state_demos | 0 | 60.0% [23.1, 88.2] (3/5) | +2 / -1 | 1 | missed handle 2 |" in md
    noisy = {**cell("state_demos", [0, 0, 0, 0, 1]), "position_noise_cm": 2.0}
    md, summary = tables([cell("image_policy", [1, 0, 0, 0, 1]), cell("state_demos", [1, 1, 1, 0, 0]), noisy])
    lines = md.splitlines()
    assert lines[-1] == "| open_drawer | state_demos | 2 | 20.0% [3.6, 62.4] (1/5) | +0 / -1 | 1 | missed handle 4 |"
    assert lines.index(lines[-1]) == lines.index(next(x for x in lines if "| state_demos | 0 |" in x)) + 1


def test_position_offsets_misplace_only_the_tasks_objects_and_stay_fixed_within_an_episode():
    pick, drawer = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    a = position_offsets(7, 0.02, pick)
    np.testing.assert_array_equal(a, position_offsets(7, 0.02, pick))  # one draw per episode seed
    assert np.all(a[3:9] != 0) and np.all(a[:3] == 0) and np.all(a[9:] == 0)
    assert not np.allclose(a, position_offsets(8, 0.02, pick))
    b = position_offsets(7, 0.02, drawer)
    assert np.all(b[9:12] != 0) and np.count_nonzero(b) == 3  # the handle only: normal and opening untouched
    assert np.all(position_offsets(7, 0.0, pick) == 0)
    many = np.stack([position_offsets(s, 0.02, pick)[3] for s in range(2000)])
    assert abs(many.std() - 0.02) < 0.002


def test_the_experiment_runs_resumes_and_refuses_other_settings(tmp_path, capsys):
    argv = ["--out", str(tmp_path), "--episodes", "2", "--demos", "2", "--train-steps", "30", "--max-steps", "25",
            "--arms", "state_demos", "--tasks", "close_drawer", "--position-noise-cm", "3"]
    assert main(argv) == 0
    data = json.loads((tmp_path / "state_ceiling.json").read_text())
    assert [(c["arm"], c.get("position_noise_cm", 0)) for c in data["cells"]] == [("state_demos", 0),
                                                                                 ("state_demos", 3)]
    assert len(data["cells"][0]["per_episode"]) == 2
    assert {d["env_id"] for d in data["data"]} == {f"dt_gym/ArxLift-{t}-v0" for t in
                                                  ("PickPlace", "OpenDrawer", "CloseDrawer")}  # one policy, 3 tasks
    assert (tmp_path / "state_ceiling.png").stat().st_size > 1000
    cells = sorted(p.name for p in (tmp_path / "cells").glob("*.json"))
    stamp = (tmp_path / "cells" / "model_state_demos.json").stat().st_mtime_ns
    assert main(argv) == 0  # a rerun finds every cell and redoes nothing
    assert sorted(p.name for p in (tmp_path / "cells").glob("*.json")) == cells
    assert (tmp_path / "cells" / "model_state_demos.json").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="another configuration"):
        main([*argv[:-6], "--train-steps", "31", "--arms", "state_demos"])
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "x"), "--arms", "state_magic"])
    assert e.value.code == 2 and "unknown ['state_magic']" in capsys.readouterr().err


def test_a_probe_recovers_a_position_its_features_hold_and_not_one_they_lack():
    from dt_gym.experiments.perception_probe import fit_probe, probe_table

    rng = np.random.default_rng(1)
    episode = np.repeat(np.arange(20), 30)
    target = rng.uniform(-0.3, 0.3, (600, 3))
    informative = np.concatenate([target + rng.normal(0, 0.002, (600, 3)), rng.normal(size=(600, 20))], 1)
    good = fit_probe(informative, target, episode, steps=1500)
    blind = fit_probe(rng.normal(size=(600, 23)), target, episode, steps=1500)
    assert good["test_episodes"] == 4 and good["test_frames"] == 120  # scored on whole held-out episodes
    assert np.mean(good["errors_cm"]) < 3 < 10 < np.mean(blind["errors_cm"])
    md = probe_table([{"kind": "probe", "task": "pick_place", "probe": "both", **good}])
    assert md.splitlines()[2].startswith("| pick_place | fruit | both cameras + proprioception | 120 (4) |")


def test_the_perception_probe_reads_the_shipped_encoder_and_resumes(tmp_path):
    from dt_gym.experiments.perception_probe import main as probe_main

    argv = ["--out", str(tmp_path), "--episodes", "5", "--probe-steps", "20", "--tasks", "open_drawer"]
    assert probe_main(argv) == 0
    data = json.loads((tmp_path / "perception_probe.json").read_text())
    assert [c["probe"] for c in data["cells"]] == ["both", "head", "proprio", "wrist"]
    assert all(c["test_frames"] == c["test_episodes"] == 1 and len(c["errors_cm"]) == 1 for c in data["cells"])
    with np.load(tmp_path / "cells" / "data_open_drawer.npz") as f:
        assert f["head_rgb"].shape == (5, 16 * 128 + 128) and f["target"].shape == (5, 3)
        env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
        env.reset(seed=30_003)  # the fourth first frame: its handle, in the base frame
        np.testing.assert_allclose(f["target"][3], env.unwrapped.privileged_state()[9:12], atol=1e-6)
        env.close()
    stamp = (tmp_path / "cells" / "probe_open_drawer_both.json").stat().st_mtime_ns
    assert probe_main(argv) == 0 and (tmp_path / "cells" / "probe_open_drawer_both.json").stat().st_mtime_ns == stamp


def test_the_modular_policy_reads_only_cameras_and_proprioception_and_logs_its_estimate_error(tmp_path):
    from dt_gym.experiments import modular_policy as mp

    rng = np.random.default_rng(0)
    sp = toy_state_policy(rng, windows=400, steps=20)
    sp.save_pretrained(tmp_path / "sp")
    # an estimator whose features say exactly where the objects are: its held-out error is ~0
    feats = rng.normal(size=(300, 12)).astype(np.float32)
    rec, arrays = mp.fit_estimator(feats, feats[:, :6] * 0.1, np.repeat(np.arange(30), 10), steps=1500)
    assert rec["test_frames"] == 60 and rec["median_error_cm"] < 1.0
    est = mp.estimator_model(arrays, "pick_place")
    assert est.config.outputs == PRIVILEGED_NAMES[3:9]
    np.testing.assert_allclose(est.estimate(feats[0])[0], feats[0, :6] * 0.1, atol=0.02)
    argv = ["--out", str(tmp_path / "run"), "--episodes", "2", "--record-episodes", "2", "--estimator-steps", "20",
            "--max-steps", "10", "--state-policy", str(tmp_path / "sp"), "--baseline", str(tmp_path / "none.json"),
            "--estimator-rounds", "1", "--export", str(tmp_path / "exported")]
    assert mp.main(argv) == 0
    data = json.loads((tmp_path / "run" / "modular_policy.json").read_text())
    run = next(c for c in data["cells"] if c["kind"] == "eval")
    assert [e["seed"] for e in run["per_episode"]] == [300000, 300001]
    assert all(e["first_error_cm"] >= 0 and e["steps"] == 10 for e in run["per_episode"])
    with np.load(tmp_path / "run" / "cells" / "frames.npz") as f:
        assert f["features"].shape == (20, 2 * (16 * 128 + 128)) and f["target"].shape == (20, 15)
    # one on-policy round: the modular policy's own frames (seeds 36000+), labelled, joined, refit
    with np.load(tmp_path / "run" / "cells" / "frames_onpolicy_1.npz") as f:
        assert f["features"].shape == (20, 2 * (16 * 128 + 128)) and set(f["episode"].tolist()) == {36000, 36001}
    assert json.loads((tmp_path / "run" / "cells" / "estimator_1.json").read_text())["test_frames"] > 0
    assert [c["kind"] for c in data["cells"]] == ["frames", "estimator", "eval"] and data["cells"][0]["round"] == 1
    assert (tmp_path / "run" / "cells" / "eval_r1_300000-300001.json").is_file()
    # the exported checkpoint is the policy that ran: it replays the first episode's length and estimate error
    from dt_gym.modular_policy import ModularCameraPolicy

    loaded = ModularCameraPolicy.from_pretrained(tmp_path / "exported", task="pick_place")
    again = mp.run_modular(loaded, mp.TASK_ENVS["pick_place"], "pick_place", [300000], max_steps=10)
    assert again == run["per_episode"][:1]
    with pytest.raises(SystemExit):
        mp.main(["--out", str(tmp_path / "x"), "--state-policy", str(tmp_path / "missing")])
