"""The pixel modular recipe: PickCube's state-only labeller and privileged state, the adapter's look-ahead, the
pixel estimator (learns a known target, round trip, bad input), PixelModularPolicy and the experiment at CI scale."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import dt_gym  # registers the envs
from dt_gym.checkpoint import CheckpointError
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.models.pixel_estimator import PixelEstimatorConfig, PixelObjectEstimator
from dt_gym.models.state_policy import StatePolicyConfig
from dt_gym.pixel_modular_policy import PixelModularPolicy
from dt_gym.training.pixel_estimator import fit_pixel_estimator
from dt_gym.training.state_policy import fit_state_policy

needs_sim = pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))
pytestmark = [pytest.mark.usefixtures("one_thread"),
              pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")]
EE = "dt_gym/PickCube-EEDelta-v0"


def _panda():
    from dt_gym.envs.maniskill.pick_cube import panda_embodiment

    return panda_embodiment("ee_delta")


def _squares(n: int, size: int = 32, seed: int = 0):
    """Frames with one bright square at a random place: the target is its centre (pixels / size), known."""
    rng = np.random.default_rng(seed)
    imgs = np.full((n, size, size, 3), 40, np.uint8)
    centre = rng.integers(4, size - 4, (n, 2))
    for i, (r, c) in enumerate(centre):
        imgs[i, r - 2:r + 2, c - 2:c + 2] = (230, 30, 30)
    return imgs, (centre / size).astype(np.float32)


def _estimator_config(**kw):
    return PixelEstimatorConfig(**{"outputs": ("row", "col"), "image_size": 32, "channels": (8, 16, 16), "hidden": 32,
                                   "feature_dim": 16, "num_keypoints": 8, **kw})


def test_pixel_estimator_learns_where_a_square_is_and_round_trips(tmp_path):
    imgs, target = _squares(400)
    torch.manual_seed(0)
    model, hist = fit_pixel_estimator({"base_camera": imgs}, target, np.arange(400) // 10, _estimator_config(),
                                      _panda(), steps=300, batch_size=32, lr=3e-3, progress=False)
    spread = float(np.abs(target - target.mean(0)).mean())  # the error of always guessing the mean
    assert max(hist["val_mae"].values()) < 0.5 * spread, (hist["val_mae"], spread)
    test_imgs, test_target = _squares(50, seed=1)
    pred = model.estimate({"base_camera": test_imgs})
    assert pred.shape == (50, 2) and np.abs(pred - test_target).mean() < 0.5 * spread
    model.save_pretrained(tmp_path / "est")
    back = PixelObjectEstimator.from_pretrained(tmp_path / "est", embodiment=_panda())
    np.testing.assert_array_equal(back.estimate({"base_camera": test_imgs}), pred)
    # another camera size is resized, one unbatched view works
    big = np.repeat(np.repeat(test_imgs[:1], 2, 1), 2, 2)
    assert back.estimate({"base_camera": big}).shape == (1, 2)
    assert back.estimate({"base_camera": test_imgs[0]}).shape == (1, 2)


def test_pixel_estimator_refuses_bad_input_by_name():
    est = PixelObjectEstimator(_estimator_config(), {"target": {"mean": [0, 0], "std": [1, 1]}}, _panda())
    with pytest.raises(ValueError, match="lacks the views"):
        est.estimate({"wrist": np.zeros((32, 32, 3), np.uint8)})
    with pytest.raises(ValueError, match="uint8"):
        est.estimate({"base_camera": np.zeros((32, 32, 3), np.float32)})
    with pytest.raises(ValueError, match="not cameras of"):
        PixelObjectEstimator(_estimator_config(image_keys=("head",)), {"target": {"mean": [0, 0], "std": [1, 1]}},
                             _panda())
    with pytest.raises(ValueError, match="distinct"):
        PixelEstimatorConfig(outputs=("a", "a"))
    with pytest.raises(ValueError, match="view 'base_camera' must be"):
        fit_pixel_estimator({"base_camera": np.zeros((4, 16, 16, 3), np.uint8)}, np.zeros((4, 2), np.float32),
                            np.arange(4), _estimator_config(), _panda(), steps=1, progress=False)


@pytest.fixture(scope="module")
def tiny_policy():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    emb = _panda()
    x = rng.normal(size=(100, emb.state_dim + 2)).astype(np.float32)
    y = np.tanh(rng.normal(size=(100, 16, emb.action_dim))).astype(np.float32)
    sp, _ = fit_state_policy(x, y, np.ones((100, 16), bool), np.repeat(np.arange(10), 10),
                             StatePolicyConfig(input_dim=x.shape[1], hidden=16, depth=1, embodiment=emb.name),
                             steps=3, progress=False, embodiment=emb)
    imgs, target = _squares(40)
    est, _ = fit_pixel_estimator({"base_camera": imgs}, target, np.arange(40) // 4, _estimator_config(), emb,
                                 steps=3, progress=False)
    return PixelModularPolicy(est, sp, execute=4)


def test_pixel_modular_policy_round_trip_queue_and_sb3_protocol(tiny_policy, tmp_path):
    p = tiny_policy
    assert dt_gym.PixelModularPolicy is PixelModularPolicy  # the top-level name
    obs = {"base_camera": _squares(1)[0][0], "state": np.zeros(p.embodiment.state_dim, np.float32)}
    chunk = p.predict_chunk(obs)
    assert chunk.shape == (1, 16, p.embodiment.action_dim) and set(p.last_estimate) == {"row", "col"}
    p.reset()
    acts = [p.select_action(obs) for _ in range(5)]
    np.testing.assert_allclose(acts[:4], chunk[0, :4], atol=1e-6)
    assert p.needs_replan() is False  # the fifth action started a new chunk of 4
    p.save_pretrained(tmp_path / "pm")
    back = PixelModularPolicy.from_pretrained(tmp_path / "pm")
    np.testing.assert_array_equal(back.predict_chunk(obs), chunk)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    a, state = back.predict(batch, episode_start=np.array([True, True]))
    assert a.shape == (2, p.embodiment.action_dim) and state is None
    np.testing.assert_allclose(a[0], chunk[0, 0], atol=1e-6)
    meta = json.loads((tmp_path / "pm" / "pixel_modular.json").read_text())
    (tmp_path / "pm" / "pixel_modular.json").write_text(json.dumps({**meta, "outputs": ["x", "y"]}))
    with pytest.raises(CheckpointError, match="outputs"):
        PixelModularPolicy.from_pretrained(tmp_path / "pm")
    with pytest.raises(CheckpointError, match="no pixel_modular.json"):
        PixelModularPolicy.from_pretrained(tmp_path)
    with pytest.raises(ValueError, match="lacks 'state'"):
        p.predict_chunk({"base_camera": obs["base_camera"]})
    with pytest.raises(ValueError, match="obs\\['state'\\] has 3 entries"):
        p.predict_chunk({**obs, "state": np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match="proprioception"):
        PixelModularPolicy(p.estimator, _other_width_policy(p))



def test_pixel_modular_policy_ensemble_averages_its_estimators_and_round_trips(tiny_policy, tmp_path):
    p = tiny_policy
    imgs, target = _squares(40)
    other, _ = fit_pixel_estimator({"base_camera": imgs}, target, np.arange(40) // 4, _estimator_config(), _panda(),
                                   steps=3, seed=1, progress=False)
    ens = PixelModularPolicy([p.estimator, other], p.state_policy, execute=4)
    obs = {"base_camera": _squares(1, seed=3)[0][0], "state": np.zeros(p.embodiment.state_dim, np.float32)}
    members = [m.estimate(obs)[0] for m in (p.estimator, other)]
    assert np.abs(members[0] - members[1]).max() > 1e-4  # two fits that disagree, so the mean is a real test
    chunk = ens.predict_chunk(obs)
    np.testing.assert_allclose(list(ens.last_estimate.values()), np.mean(members, 0), rtol=1e-6)
    want = p.state_policy.predict_chunk(np.concatenate([obs["state"], np.mean(members, 0)])[None].astype(
        np.float32)).numpy()
    np.testing.assert_allclose(chunk, want, rtol=1e-5, atol=1e-6)
    ens.save_pretrained(tmp_path / "ens")
    assert json.loads((tmp_path / "ens" / "pixel_modular.json").read_text())["estimators"] == 2
    assert (tmp_path / "ens" / "estimator_1" / "model.safetensors").is_file()
    np.testing.assert_array_equal(PixelModularPolicy.from_pretrained(tmp_path / "ens").predict_chunk(obs), chunk)
    meta = json.loads((tmp_path / "ens" / "pixel_modular.json").read_text())
    (tmp_path / "ens" / "pixel_modular.json").write_text(json.dumps({**meta, "estimators": 0}))
    with pytest.raises(CheckpointError, match="'estimators' must be an int >= 1"):
        PixelModularPolicy.from_pretrained(tmp_path / "ens")
    wrong = PixelObjectEstimator(_estimator_config(outputs=("a", "b")), {"target": {"mean": [0, 0], "std": [1, 1]}},
                                 _panda())
    with pytest.raises(ValueError, match="estimator 1 estimates"):
        PixelModularPolicy([p.estimator, wrong], p.state_policy)
    with pytest.raises(ValueError, match="non-empty sequence"):
        PixelModularPolicy([], p.state_policy)

def _other_width_policy(p):
    from dt_gym.models.state_policy import StateChunkPolicy

    cfg = StatePolicyConfig(input_dim=p.embodiment.state_dim + 3, hidden=8, depth=1, embodiment=p.embodiment.name)
    return StateChunkPolicy(cfg, {"input": {"mean": [0.0] * cfg.input_dim, "std": [1.0] * cfg.input_dim}},
                            p.embodiment)


# ---------------------------------------------------------------------------------------------- on ManiSkill
@needs_sim
@pytest.mark.maniskill
def test_pick_cube_labeller_follows_the_expert_and_recovers_from_perturbed_states():
    """On the clean expert's own episodes the state-only labeller commands what the expert did at most steps (they
    differ where the expert waits out a fixed step budget: 6 closing steps once the cube is already held), and
    run closed loop from states a noisy expert left it in, it finishes the task."""
    from dt_gym.envs.maniskill.pick_cube import CUBE_STATE_NAMES, PickCubeExpert
    from dt_gym.experts import ExpertNoise

    env = gym.make(EE, obs_mode="state")
    labeller = env.get_wrapper_attr("make_labeller")()
    assert env.get_wrapper_attr("privileged_names") == CUBE_STATE_NAMES
    agree = []
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        expert = PickCubeExpert(labeller.adapter, None, seed)
        while True:
            a = expert.act(obs, info)
            agree.append(np.abs(a - labeller.label()).max() < 0.05)
            obs, _, _, truncated, info = env.step(a)
            if truncated or expert.done:
                break
        assert info["is_success"]
    assert np.mean(agree) > 0.8, np.mean(agree)
    for seed in (5, 6):
        obs, info = env.reset(seed=seed)
        noisy = PickCubeExpert(labeller.adapter, ExpertNoise.preset("medium"), seed)
        for _ in range(20):
            obs, _, _, _, info = env.step(noisy.act(obs, info))
        state = env.get_wrapper_attr("privileged_state")()
        assert state.shape == (5,) and abs(np.hypot(state[3], state[4]) - 1) < 1e-5
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(labeller.label())
            done = terminated or truncated
        assert info["is_success"], seed
    env.close()


@needs_sim
@pytest.mark.maniskill
def test_adapter_look_ahead_leaves_the_episode_limit_and_the_future_unchanged():
    """An expert chunk simulated from a saved state and undone (DART labels) must not eat into the episode's step
    limit, which ManiSkill counts on the env itself: the truncation step is that of a run without the look-ahead,
    and so are the next steps (that run saves the state too: save_state re-applies it, as a restore does). Only
    the first steps are compared: the simulator keeps some state ManiSkill's state dict does not hold (not the
    controllers' targets: restoring those too changed nothing), so the two runs drift apart after a few steps
    (measured at this seed: equal for 7 steps, then ~1e-4 rad)."""
    from dt_gym.experiments.relabel import _simulator, expert_chunk

    def run(look_ahead: bool):
        env = gym.make(EE, obs_mode="state", max_episode_steps=12)
        env.reset(seed=2)
        labeller = env.get_wrapper_attr("make_labeller")()
        states, truncated_at = [], None
        for t in range(12):
            if look_ahead:
                chunk, ee, _ = expert_chunk(env, labeller, 16)
                assert chunk.shape == (16, 7) and ee.shape == (16, 7)
            else:
                _simulator(env).save_state()
            obs, _, _, truncated, _ = env.step(labeller.label())
            states.append(obs["state"])
            if truncated:
                truncated_at = t
                break
        env.close()
        return np.stack(states), truncated_at

    plain, plain_end = run(False)
    ahead, ahead_end = run(True)
    assert plain_end == ahead_end == 11
    np.testing.assert_array_equal(plain[:5], ahead[:5])


@needs_sim
@pytest.mark.maniskill
def test_pixel_modular_experiment_end_to_end_resumes_and_exports(tmp_path):
    from dt_gym.experiments import pixel_modular

    out = tmp_path / "run"
    argv = ["--out", str(out), "--demos", "1", "--dart-episodes", "1", "--train-steps", "5", "--record-episodes", "2",
            "--estimator-steps", "2", "--estimator-rounds", "1", "--round-episodes", "1", "--episodes", "1",
            "--max-steps", "16", "--image-size", "32", "--frame-every", "4", "--threads", "1",
            "--policy-input-noise", "0.01", "0.01", "0.05", "0.5", "0.5",
            "--export", str(tmp_path / "ckpt")]
    # the two independent halves first (one per core in scripts/pixel_modular_pick_cube.sh), then the rest
    assert pixel_modular.main([*argv, "--stage", "perception"]) == 0
    assert sorted(p.stem for p in (out / "cells").glob("*.json")) == ["estimator_0", "frames_expert"]
    assert pixel_modular.main([*argv, "--stage", "control"]) == 0
    assert (out / "cells" / "eval_state_true_300000-300000.json").is_file()
    assert not list((out / "cells").glob("eval_modular*"))
    ceiling = json.loads((out / "pixel_modular.json").read_text())  # the state half's own table
    assert [a["arm"] for a in ceiling["summary"]["arms"]] == ["state_true"] and ceiling["estimators"] == []
    assert (out / "pixel_modular.md").read_text().count("| state_true |") == 1
    assert pixel_modular.main(argv) == 0
    result = json.loads((out / "pixel_modular.json").read_text())
    arms = {(a["arm"], a["rounds"]): a for a in result["summary"]["arms"]}
    assert set(arms) == {("state_true", 0), ("modular", 1)} and all(a["n"] == 1 for a in arms.values())
    assert [r["round"] for r in result["rounds"]] == [1] and result["estimators"][1]["frames"] > \
        result["estimators"][0]["frames"]
    data = {c: json.loads((out / "cells" / f"data_{c}.json").read_text()) for c in ("demos", "dart")}
    assert data["demos"]["windows"] > 0 and data["dart"]["noise"] == "medium"
    policy = PixelModularPolicy.from_pretrained(tmp_path / "ckpt")
    assert policy.outputs[:3] == ("cube_x", "cube_y", "cube_z") and policy.estimator.config.image_size == (32, 32)
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json")}
    assert pixel_modular.main(argv) == 0  # resumed: every cell is reused, nothing reruns
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json")} == mtimes
    # an ensemble of two on the same store: round 0's first fit is reused, the rest is new and named by its size
    ens = [*argv[:-1], str(tmp_path / "ens"), "--estimator-fits", "2"]
    assert pixel_modular.main(ens) == 0
    new = sorted(p.stem for p in (out / "cells").glob("*.json") if p.name not in mtimes)
    assert new == ["estimator_0_fit1", "estimator_1_x2", "estimator_1_x2_fit1", "eval_modular_r1_x2_300000-300000",
                   "frames_round_1_x2"], new
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json") if p.name in mtimes} == mtimes
    cell = json.loads((out / "cells" / "eval_modular_r1_x2_300000-300000.json").read_text())
    assert cell["fits"] == 2 and len(set(cell["models_sha256"]["estimators"])) == 2
    assert len(PixelModularPolicy.from_pretrained(tmp_path / "ens").estimators) == 2
    # a DAgger round of the state policy on the same store: the demos, DART data and first policy are reused
    before = {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json")}
    dagger = [*argv[:-2], "--control-rounds", "1", "--control-episodes", "1", "--stage", "control"]
    assert pixel_modular.main(dagger) == 0
    new = sorted(p.stem for p in (out / "cells").glob("*.json") if p.name not in before)
    assert new == ["data_dagger_c1_n1_e4_b0", "eval_state_true_c1_n1_e4_b0_300000-300000",
                   "model_state_c1_n1_e4_b0"], new
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json") if p.name in before} == before
    rollout = json.loads((out / "cells" / "data_dagger_c1_n1_e4_b0.json").read_text())
    assert rollout["source"] == "dagger" and rollout["episodes"] == 1 and rollout["windows"] == 4  # 16 steps / 4
    retrained = json.loads((out / "cells" / "model_state_c1_n1_e4_b0.json").read_text())
    first = json.loads((out / "cells" / "model_state.json").read_text())
    assert retrained["windows"] == first["windows"] + 4
    ev = json.loads((out / "cells" / "eval_state_true_c1_n1_e4_b0_300000-300000.json").read_text())
    r0 = json.loads((out / "cells" / "eval_state_true_300000-300000.json").read_text())
    assert ev["control_rounds"] == 1 and ev["models_sha256"]["state_policy"] != r0["models_sha256"]["state_policy"]
    report = json.loads((out / "pixel_modular.json").read_text())
    assert [d["round"] for d in report["dagger"]] == [1]
    assert "state_true [state policy after 1 DAgger rounds]" in (out / "pixel_modular.md").read_text()
    with pytest.raises(SystemExit):
        pixel_modular.main(["--out", str(out), "--arms", "image"])
    with pytest.raises(ValueError, match="1 stds for the 5 privileged entries"):
        pixel_modular.main(["--out", str(tmp_path / "other"), "--policy-input-noise", "0.1"])


@needs_sim
def test_expert_frames_rendered_on_demand_equal_every_step_rendering():
    """The expert's recorded frames come from a state env rendering only where they are kept: the same pixels,
    targets and episodes as a run that renders every step."""
    from dt_gym.env_attrs import env_attr
    from dt_gym.experiments.pixel_modular import rollouts
    from dt_gym.experts import ExpertNoise

    eps, fast = rollouts(EE, 64, [5, 6], record_every=3, max_steps=14)
    env = gym.make(EE, image_size=64, max_episode_steps=14)
    assert env_attr(env, "render_views") is not None
    want = {"base_camera": [], "target": []}
    for seed in (5, 6):
        obs, info = env.reset(seed=seed)
        expert = env_attr(env, "make_expert")(noise=ExpertNoise.preset("medium"), seed=seed)
        t, truncated = 0, False
        while not (truncated or expert.done):
            if t % 3 == 0:
                want["base_camera"].append(obs["base_camera"])
                want["target"].append(env_attr(env, "privileged_state")())
            obs, _, _, truncated, info = env.step(expert.act(obs, info))
            t += 1
    env.close()
    assert [e["steps"] for e in eps] == [14, 14] and len(fast["target"]) == 10
    np.testing.assert_array_equal(fast["base_camera"], np.stack(want["base_camera"]))
    np.testing.assert_array_equal(fast["target"], np.stack(want["target"]))
    np.testing.assert_array_equal(fast["episode"], [5] * 5 + [6] * 5)
    assert fast["base_camera"].std() > 10  # a real image, not the state env's black view



def test_a_cell_another_process_computes_is_waited_for_not_recomputed(tmp_path):
    """Two processes of one command share its cells: the second waits for a busy cell and reads its result (and
    computes it itself if the first died without finishing it)."""
    import threading
    import time

    from dt_gym.experiments.cell_store import CellStore

    store = CellStore(tmp_path, {"a": 1})
    held, ran = threading.Event(), []

    def other_process():
        with CellStore(tmp_path, {"a": 1}).claim("fit"):
            held.set()
            time.sleep(0.3)
            store.put("fit", {"by": "other"})

    t = threading.Thread(target=other_process)
    t.start()
    held.wait()
    assert store.run_or_wait("fit", lambda: (ran.append(1), ({"by": "me"}, None))[1], poll_s=0.02)["by"] == "other"
    t.join()
    assert ran == []
    with CellStore(tmp_path, {"a": 1}).claim("died"):  # claimed, then released unfinished (a killed process)
        pass
    assert store.run_or_wait("died", lambda: ({"by": "me"}, None), poll_s=0.02)["by"] == "me"


def test_pixel_modular_runs_on_an_arx_env_with_its_named_object_state(tmp_path):
    """The recipe is not PickCube's: on ARX CloseDrawer (two cameras, 15 named privileged entries) it builds and
    evaluates an ensemble camera policy; the logged error is the worst named object position's."""
    from dt_gym.experiments import pixel_modular
    from dt_gym.experiments.pixel_modular import env_embodiment, position_error, position_triples

    emb, names = env_embodiment("dt_gym/ArxLift-CloseDrawer-v0")
    assert names[3:6] == ("fruit_x", "fruit_y", "fruit_z") and emb.image_keys == ("head_rgb", "wrist_rgb")
    assert position_triples(names) == [(3, 4, 5), (6, 7, 8), (9, 10, 11)]
    assert position_triples(("cube_x", "cube_y", "cube_z", "cube_cos4yaw")) == [(0, 1, 2)]
    truth, est = np.zeros(15), np.zeros(15)
    est[[3, 10]] = 0.01, 0.03
    assert position_error(est, truth, position_triples(names)) == pytest.approx(0.03)
    out = tmp_path / "arx"
    assert pixel_modular.main(["--out", str(out), "--env-id", "dt_gym/ArxLift-CloseDrawer-v0", "--demos", "1",
                               "--dart-episodes", "1", "--train-steps", "3", "--record-episodes", "2",
                               "--estimator-steps", "2", "--estimator-fits", "2", "--episodes", "1",
                               "--max-steps", "12", "--image-size", "32", "--frame-every", "4",
                               "--threads", "1"]) == 0
    result = json.loads((out / "pixel_modular.json").read_text())
    cell = next(c for c in result["cells"] if c["arm"] == "modular")
    assert cell["fits"] == 2 and "first_error_cm" in cell["per_episode"][0]
    assert set(result["estimators"][0]["val_mae"]) == set(names)


@needs_sim
def test_policy_rollouts_rendered_on_demand_are_the_episodes_of_every_step_rendering():
    """A camera policy reads pixels only at its replans: rendering only there gives the same episodes (success,
    steps, failure, the estimate's errors) as rendering every step."""
    from dt_gym.envs.maniskill.pick_cube import CUBE_STATE_NAMES
    from dt_gym.experiments.pixel_modular import rollouts
    from dt_gym.models.state_policy import StateChunkPolicy

    emb = _panda()
    torch.manual_seed(0)
    est = PixelObjectEstimator(_estimator_config(outputs=CUBE_STATE_NAMES), {"target": {
        "mean": [0.0, 0.0, 0.02, 0.0, 0.0], "std": [0.05, 0.05, 0.01, 0.5, 0.5]}}, emb)
    cfg = StatePolicyConfig(input_dim=emb.state_dim + 5, hidden=16, depth=1, embodiment=emb.name)
    sp = StateChunkPolicy(cfg, {"input": {"mean": [0.0] * cfg.input_dim, "std": [1.0] * cfg.input_dim}}, emb)
    policy = PixelModularPolicy(est, sp, execute=4)
    fast, _ = rollouts(EE, 32, [7, 8], policy, max_steps=14)
    slow, _ = rollouts(EE, 32, [7, 8], policy, max_steps=14, on_demand=False)
    assert fast == slow and [e["steps"] for e in fast] == [14, 14] and "first_error_cm" in fast[0]
    assert len({e["mean_error_cm"] for e in fast}) == 2  # estimates of two different scenes
