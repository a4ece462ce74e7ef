"""DAgger at CI scale: relabelled rollouts store the expert's chunks (not what the policy did) beside the executed
steps, windows train on those chunks, ``train-policy --init-from`` fine-tunes, and ``dt-gym exp dagger`` resumes
round by round with every episode's provenance recorded."""

import dataclasses
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
from tiny_models import tiny_policy_model

import dt_gym  # noqa: F401
from dt_gym.cli_args import UsageError
from dt_gym.data import Episode
from dt_gym.data.collect import collect_episodes, record_episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter
from dt_gym.data.labels import EpisodeLabels
from dt_gym.data.windows import WindowDataset
from dt_gym.embodiment import ARX_LIFT
from dt_gym.experiments.dagger import DaggerConfig, round_dir, run_dagger
from dt_gym.experiments.relabel import ExpertActor, count_provenance, make_labeller, relabelled_episode
from dt_gym.experts import ExpertNoise
from dt_gym.geometry import quat_normalize
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.training.loop import TrainConfig
from dt_gym.training.train_policy import train_policy

pytestmark = pytest.mark.usefixtures("one_thread")
DRAWER = "dt_gym/ArxLift-OpenDrawer-v0"


class RandomPolicy:
    """A stand-in policy: small random actions, seeded per episode."""

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def select_action(self, obs, instruction=None):
        return self.rng.uniform(-0.3, 0.3, 11).astype(np.float32)


def test_with_beta_0_the_labels_are_the_experts_chunks_at_the_visited_states_and_the_rollout_is_untouched():
    env = gym.make(DRAWER, obs_mode="state")
    labeller, checker = make_labeller(env), make_labeller(env)
    seen = []

    def on_step(t, rec):  # the state the rollout is in (the look-ahead has been undone): label it independently
        seen.append((checker.label(), rec["policy"], rec["executed"]))

    ep = relabelled_episode(env, labeller, RandomPolicy(), seed=5, beta=0.0, horizon=4, max_steps=6,
                            meta={"source": "dagger"}, on_step=on_step)
    labels, policy_actions, executed = (np.stack(x) for x in zip(*seen))
    assert ep.num_steps == 6 and ep.labels.actions.shape == (6, 4, 11) and ep.labels.valid.all()
    assert np.array_equal(ep.labels.actions[:, 0], labels)  # the labeller's action at each visited state
    assert np.array_equal(ep.actions, executed) and np.array_equal(executed, policy_actions)  # the policy acted
    assert np.abs(ep.labels.actions[:, 0] - ep.actions).max() > 0.3
    assert ep.meta["labelled_steps"] == 6 and ep.meta["unlabelable_steps"] == 0 and ep.meta["expert_steps"] == 0
    # the look-ahead left no trace: replaying the executed actions without it visits exactly the same poses
    replay = iter(ep.actions)
    plain = record_episode(env, lambda o, i: next(replay), seed=5, max_steps=6)
    assert np.array_equal(plain.ee_pose_base, ep.ee_pose_base) and np.array_equal(plain.state, ep.state)
    env.close()


def test_with_beta_1_the_expert_acts_and_its_chunk_predicts_the_executed_path():
    env = gym.make(DRAWER, obs_mode="state")
    ep = relabelled_episode(env, make_labeller(env), RandomPolicy(), seed=6, beta=1.0, horizon=3, max_steps=5)
    assert np.array_equal(ep.actions, ep.labels.actions[:, 0]) and ep.meta["expert_steps"] == 5
    # the chunk's first pose is the pose the executed (same) action led to: chunks and trajectories belong together
    assert np.allclose(ep.labels.ee_pose_base[:, 0], ep.ee_pose_base[1:], atol=1e-9)
    # DART with clean labels: the noisy expert acts, the labeller labels what it visits
    dart = relabelled_episode(env, make_labeller(env), ExpertActor(env, ExpertNoise.preset("high")), seed=6,
                              beta=0.0, horizon=3, max_steps=5)
    assert dart.meta["expert_steps"] == 0 and np.abs(dart.actions - dart.labels.actions[:, 0]).max() > 0.1
    env.close()


def test_collected_episodes_carry_their_provenance(tmp_path):
    collect_episodes(DRAWER, 1, tmp_path / "dart.h5", noise=ExpertNoise.preset("low"), seed=3, progress=False,
                     env_kwargs={"obs_mode": "state"}, meta={"source": "dart", "round": 0})
    collect_episodes(DRAWER, 1, tmp_path / "demo.h5", seed=3, progress=False, env_kwargs={"obs_mode": "state"})
    assert count_provenance([tmp_path / "dart.h5", tmp_path / "demo.h5"]) == {"dart": 1, "demo": 1}
    with EpisodeFile(tmp_path / "dart.h5") as f:
        assert f.episode(0, images=False).meta["round"] == 0


def _episode(T=10, seed=0, labels=False):
    rng = np.random.default_rng(seed)
    ep = Episode(state=rng.normal(size=(T + 1, 25)).astype(np.float32),
                 actions=rng.uniform(-1, 1, (T, 11)).astype(np.float32),
                 ee_pose_base=np.concatenate([rng.normal(size=(T + 1, 3)),
                                              quat_normalize(rng.normal(size=(T + 1, 4)))], 1),
                 base_pose=rng.normal(size=(T + 1, 3)), success=np.zeros(T, bool),
                 head_rgb=rng.integers(0, 255, (T + 1, 32, 32, 3), dtype=np.uint8),
                 wrist_rgb=rng.integers(0, 255, (T + 1, 32, 32, 3), dtype=np.uint8),
                 instruction="open the drawer", task="open_drawer",
                 meta={"source": "expert", "noise": {}} if not labels else {"source": "dagger", "labelled": True})
    if labels:
        chunks = [None if t == 2 else (rng.uniform(-1, 1, (4 if t != 5 else 2, 11)).astype(np.float32),
                                       np.concatenate([rng.normal(size=(4 if t != 5 else 2, 3)),
                                                       quat_normalize(rng.normal(size=(4 if t != 5 else 2, 4)))], 1),
                                       rng.normal(size=(4 if t != 5 else 2, 3))) for t in range(T)]
        ep.labels = EpisodeLabels.from_chunks(chunks, 4, 11)
    return ep.validate()


def test_labelled_windows_train_on_the_chunks_skip_unlabelable_states_and_survive_the_file(tmp_path):
    ep = _episode(labels=True)
    path = tmp_path / "d.h5"
    with EpisodeWriter(path, {"env_id": DRAWER}, ARX_LIFT.to_json()) as w:
        w.add(ep)
    with EpisodeFile(path) as f:
        back = f.episode(0)
    for name in ("actions", "ee_pose_base", "base_pose", "valid"):
        assert np.array_equal(getattr(back.labels, name), getattr(ep.labels, name))
    policy = WindowDataset([back], horizon=4, labels=True)
    assert [int(t) for t in policy.index[:, 1]] == [t for t in range(10) if t != 2]  # state 2 was unlabelable
    item = policy[4]  # step 5: a chunk cut after 2 steps, padded and marked
    assert np.array_equal(item["actions"].numpy(), ep.labels.actions[5])
    assert item["valid"].tolist() == [True, True, False, False]
    wm = WindowDataset([back], horizon=4)  # the world model: the executed actions, never the labels
    assert np.array_equal(wm[0]["actions"].numpy(), ep.actions[:4])


def test_init_from_fine_tunes_the_checkpoint_with_its_statistics(tmp_path):
    init = tmp_path / "init"
    tiny_policy_model().save_pretrained(init)
    data = tmp_path / "d.h5"
    with EpisodeWriter(data, {"env_id": DRAWER}, ARX_LIFT.to_json()) as w:
        for s in range(3):
            w.add(_episode(T=20, seed=s))
    tc = TrainConfig(steps=2, batch_size=4, val_every=2, warmup_steps=1, lr=1e-5)
    model, result, _ = train_policy([str(data)], tmp_path / "ft", train_config=tc, progress=False, init_from=init)
    before = TrajectoryGuidedPolicyModel.from_pretrained(init)
    after = TrajectoryGuidedPolicyModel.from_pretrained(tmp_path / "ft")
    assert result.steps == 2 and after.config == before.config
    sd0, sd1 = before.state_dict(), after.state_dict()
    assert all(np.array_equal(sd0[k].numpy(), sd1[k].numpy()) for k in sd0 if k.startswith("normalizer."))
    moved = max(float((sd0[k] - sd1[k]).abs().max()) for k in sd0 if not k.startswith("normalizer."))
    assert 0 < moved < 1e-3  # a few small steps away from the checkpoint, not a fresh model
    with pytest.raises(ValueError, match="action-only"):
        train_policy([str(data)], tmp_path / "x", trajectory_guidance=False, train_config=tc, progress=False,
                     init_from=init)
    with pytest.raises(ValueError, match="d_model"):
        train_policy([str(data)], tmp_path / "y", train_config=tc, progress=False, init_from=init, d_model=64)


class _Killed(Exception):
    pass


def test_the_dagger_loop_resumes_per_round_and_counts_provenance(tmp_path, monkeypatch):
    init = tmp_path / "init"
    tiny_policy_model().save_pretrained(init)
    cfg = DaggerConfig(env_ids=(DRAWER,), rounds=2, episodes=1, dart_episodes=1, dart_noise="low", dart_labels=True,
                       init_policy=str(init), image_size=32, max_steps=5, steps=2, batch_size=4, beta0=0.5,
                       pure_rounds=1)
    out = tmp_path / "dagger"

    def kill_round_2(r, env_id, i):
        if r == 2:
            raise _Killed

    with pytest.raises(_Killed):
        run_dagger(cfg, out, progress=False, on_episode=kill_round_2)
    cells = out / "cells"
    assert (cells / "round_01.json").is_file() and not (cells / "round_02.json").is_file()
    assert not (cells / "round_02_data.json").is_file()  # killed while recording: round 2 starts over
    stamps = {r: (cells / f"round_{r:02d}.json").stat().st_mtime_ns for r in (0, 1)}
    weights = (round_dir(out, 1) / "policy" / "model.safetensors").read_bytes()
    summaries = run_dagger(cfg, out, progress=False)  # the rerun redoes round 2 only
    assert [s["round"] for s in summaries] == [0, 1, 2]
    assert {r: (cells / f"round_{r:02d}.json").stat().st_mtime_ns for r in (0, 1)} == stamps
    assert (round_dir(out, 1) / "policy" / "model.safetensors").read_bytes() == weights
    s0, s1, s2 = summaries
    assert (s0["source"], s1["beta"], s2["beta"]) == ("dart", 0.5, 0.0)
    assert s2["train"]["init_from"] == str(round_dir(out, 1) / "policy")
    assert s2["aggregate"]["provenance"] == {"dagger": 2, "dart": 1}
    assert s1["labelled_steps"] + s1["unlabelable_steps"] == s1["steps"] == 5
    assert s0["labelled_steps"] == s0["steps"] == 5  # round 0's noisy expert, every state labelled (--dart-labels)
    # each round's labels measured against the normalization of the policy fine-tuned on them
    assert s0["label_spread"]["windows"] == 5 and s1["label_spread"]["windows"] == s1["labelled_steps"]
    assert set(s1["label_spread"]["mean_abs_z"]) == set(ARX_LIFT.action_names)
    with EpisodeFile(round_dir(out, 2) / f"dagger_{DRAWER.split('/')[-1][:-3]}.h5") as f:
        meta = f.episode(0, images=False).meta
    assert (meta["source"], meta["round"], meta["beta"], meta["labelled"]) == ("dagger", 2, 0.0, True)
    assert count_provenance(s2["aggregate"]["files"]) == {"dagger": 2, "dart": 1}
    # a kill during round 2's training: its data is kept, only training reruns
    (cells / "round_02.json").unlink()
    data = (cells / "round_02_data.json").read_text()
    import dt_gym.training.train_policy as tp
    calls, real = [], tp.train_policy

    def spy(*a, **kw):
        calls.append((kw["resume"], kw["overwrite"]))
        return real(*a, **kw)

    monkeypatch.setattr(tp, "train_policy", spy)
    again = run_dagger(cfg, out, progress=False)
    assert calls == [(True, False)]  # training goes on from the round's train_state.pt, not over
    assert (cells / "round_02_data.json").read_text() == data and again[2]["episodes"] == 1
    assert json.loads((cells / "round_02.json").read_text())["aggregate"] == s2["aggregate"]
    # another config into the same directory is refused in one line, naming the field
    with pytest.raises(UsageError, match="beta0"):
        run_dagger(dataclasses.replace(cfg, beta0=0.25), out, progress=False)
    # a directory from before the cell store (DONE / rollouts.json markers) is taken over, not redone
    legacy = tmp_path / "legacy"
    shutil.copytree(out, legacy, ignore=shutil.ignore_patterns("cells", "store.json"))
    for r in (0, 1, 2):
        (round_dir(legacy, r) / "DONE").write_text((cells / f"round_{r:02d}.json").read_text())
    monkeypatch.setattr(tp, "train_policy", lambda *a, **kw: pytest.fail("a finished legacy round was retrained"))
    assert [s["round"] for s in run_dagger(cfg, legacy, progress=False)] == [0, 1, 2]
    assert (legacy / "cells" / "round_02.json").is_file()


class _ZeroChunks:
    """A state policy that never moves (chunks of zeros), counting its calls."""

    calls = 0

    def predict_chunk(self, x):
        import torch

        self.calls += 1
        return torch.zeros(1, 16, ARX_LIFT.action_dim)


def test_state_policy_dagger_windows_label_what_the_policy_visits_and_beta_hands_chunks_to_the_expert():
    from dt_gym.experiments.state_dagger import policy_windows

    still = _ZeroChunks()
    rec, arr = policy_windows(still, "dt_gym/ArxLift-CloseDrawer-v0", [300000], label_every=4, max_steps=40)
    assert rec["source"] == "dagger" and rec["policy_successes"] == 0 and rec["expert_chunks"] == 0
    assert still.calls == 5 and rec["windows"] == len(arr["inputs"]) == 10  # 40 steps: a chunk per 8, a label per 4
    # the policy stood still, so every label is the expert's chunk from (about) the start: it moves
    assert np.abs(arr["targets"][:, :, :10]).max() > 0.2 and np.all(arr["episode"] == 300000)
    expert = _ZeroChunks()
    rec, _ = policy_windows(expert, "dt_gym/ArxLift-CloseDrawer-v0", [300000], label_every=4, beta=1.0)
    assert expert.calls == 0 and rec["policy_successes"] == 1  # beta 1: the expert's chunks solve the task
    c = rec["expert_chunks"]  # every chunk the expert's: one per 8 steps, a window per 4
    assert c >= 5 and rec["windows"] in (2 * c - 1, 2 * c)
    with pytest.raises(ValueError, match="beta"):
        policy_windows(still, "dt_gym/ArxLift-CloseDrawer-v0", [0], beta=1.5)


def test_path_labels_are_the_experts_actions_along_the_path_the_policy_took():
    from dt_gym.experiments.state_dagger import policy_windows

    rec, arr = policy_windows(_ZeroChunks(), "dt_gym/ArxLift-CloseDrawer-v0", [300000], labels="path",
                              label_every=1, max_steps=24)
    assert rec["labels"] == "path" and rec["windows"] == 24  # every visited state, no look-ahead
    env = gym.make("dt_gym/ArxLift-CloseDrawer-v0", obs_mode="state")
    env.reset(seed=300000)
    first = make_labeller(env).label()  # the expert's action at the first state the policy visited
    env.close()
    np.testing.assert_allclose(arr["targets"][0, 0], first, atol=1e-6)
    assert arr["mask"][0].all() and arr["mask"][-1].sum() == 1  # the last state has only its own label
    # the policy stood still: the states barely change, so neither do their labels
    np.testing.assert_allclose(arr["targets"][0, 1], arr["targets"][1, 0], atol=1e-6)


def test_step_labels_keep_only_the_experts_action_at_the_visited_state():
    from dt_gym.experiments.state_dagger import policy_windows

    _, path = policy_windows(_ZeroChunks(), "dt_gym/ArxLift-CloseDrawer-v0", [300000], labels="path", label_every=2,
                             max_steps=24)
    rec, step = policy_windows(_ZeroChunks(), "dt_gym/ArxLift-CloseDrawer-v0", [300000], labels="step",
                               label_every=2, max_steps=24)
    assert rec["labels"] == "step" and rec["windows"] == 12 and np.all(step["mask"].sum(1) == 1)
    np.testing.assert_array_equal(step["targets"][:, 0], path["targets"][:, 0])  # the same first label
    with pytest.raises(ValueError, match="labels"):
        policy_windows(_ZeroChunks(), "dt_gym/ArxLift-CloseDrawer-v0", [0], labels="chunks")


def test_base_data_joins_every_rounds_aggregate_as_demos(tmp_path, monkeypatch):
    """DAgger's D_0: --base-data files (the init policy's own demos) are in the data every fine-tune sees."""
    init, demos = tmp_path / "init", tmp_path / "demos.h5"
    tiny_policy_model().save_pretrained(init)
    collect_episodes(DRAWER, 1, demos, seed=5, progress=False,
                     env_kwargs={"image_size": 32, "max_episode_steps": 6})
    cfg = DaggerConfig(env_ids=(DRAWER,), rounds=1, episodes=1, dart_episodes=1, init_policy=str(init),
                       image_size=32, max_steps=5, steps=2, batch_size=4, pure_rounds=0, base_data=(str(demos),))
    import dt_gym.training.train_policy as tp
    seen, real = [], tp.train_policy

    def spy(files, *a, **kw):
        seen.append(list(files))
        return real(files, *a, **kw)

    monkeypatch.setattr(tp, "train_policy", spy)
    s0, s1 = run_dagger(cfg, tmp_path / "dagger", progress=False)
    assert s0["aggregate"]["provenance"] == {"dart": 1, "demo": 1}
    assert s1["aggregate"]["provenance"] == {"dagger": 1, "dart": 1, "demo": 1}
    assert len(seen) == 1 and seen[0][0] == str(demos) and seen[0][1:] == s1["aggregate"]["files"][1:]
    # without base data the same round trains on fewer windows: the demo's are in the fine-tune
    s1_plain = run_dagger(dataclasses.replace(cfg, base_data=()), tmp_path / "plain", progress=False)[1]
    assert s1["train"]["train_windows"] > s1_plain["train"]["train_windows"]
    with pytest.raises(UsageError, match="missing.h5"):
        run_dagger(dataclasses.replace(cfg, base_data=(str(tmp_path / "missing.h5"),)), tmp_path / "x",
                   progress=False)
