"""``dt-gym exp state-dagger`` at CI scale: each round trains on the demos plus every round's relabelled rollouts
so far, rolls out the previous round's policy on its own seeds, resumes round by round, and pairs every round with
round 0 (the shipped state policy) on the same evaluation seeds."""

import hashlib
import json

import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.experiments import state_dagger as sd

pytestmark = pytest.mark.usefixtures("one_thread")


def _flags(out, rounds):
    return ["--task", "close_drawer", "--demos", "2", "--dagger-episodes", "1", "--train-steps", "4",
            "--batch-size", "8", "--episodes", "2", "--seed", "300000", "--max-steps", "24", "--rounds",
            str(rounds), "--out", str(out)]


def test_rounds_aggregate_their_rollouts_resume_and_pair_with_round_0(tmp_path, monkeypatch):
    out = tmp_path / "sd"
    rolled, fitted = [], []
    real_windows, real_fit = sd.policy_windows, None
    import dt_gym.training.state_policy as tsp

    real_fit = tsp.fit_state_policy

    def spy_windows(model, env_id, seeds, **kw):
        rolled.append(list(seeds))
        return real_windows(model, env_id, seeds, **kw)

    def spy_fit(inputs, *a, **kw):
        fitted.append(len(inputs))
        return real_fit(inputs, *a, **kw)

    monkeypatch.setattr(sd, "policy_windows", spy_windows)
    monkeypatch.setattr(tsp, "fit_state_policy", spy_fit)
    assert sd.main(_flags(out, 1)) == 0
    cells = out / "cells"
    demos = json.loads((cells / "data_demos_close_drawer.json").read_text())["windows"]
    r1 = json.loads((cells / "data_dagger_r1.json").read_text())["windows"]
    assert rolled == [[sd.DAGGER_SEED]] and fitted == [demos + r1]  # round 1: demos + its own rollouts
    assert demos == 2 * 24 and r1 == 12  # two 24-step demos; one 24-step rollout labelled every 2nd state
    # round 0 is the shipped checkpoint's own CloseDrawer state policy, named by digest
    shipped = sd._shipped_state_policy("close_drawer")
    assert shipped.name == "state_policy_close_drawer"
    result = json.loads((out / "state_dagger.json").read_text())
    assert result["settings"]["init_sha256"] == hashlib.sha256((shipped / "model.safetensors").read_bytes()).hexdigest()

    # a second run with one more round rolls out round 1's policy on the next seeds and trains on all three parts;
    # nothing of round 1 runs again
    rolled.clear(), fitted.clear()
    assert sd.main(_flags(out, 2)) == 0
    r2 = json.loads((cells / "data_dagger_r2.json").read_text())["windows"]
    assert rolled == [[sd.DAGGER_SEED + 1]] and fitted == [demos + r1 + r2]
    result = json.loads((out / "state_dagger.json").read_text())
    assert [r["round"] for r in result["rows"]] == [0, 1, 2]
    base = {e["seed"]: e["success"] for e in result["cells"][0]["per_episode"]}
    for row, cell in zip(result["rows"][1:], result["cells"][1:]):
        mine = {e["seed"]: e["success"] for e in cell["per_episode"]}
        assert mine.keys() == base.keys() == {300000, 300001}
        assert row["wins"] == sum(mine[s] and not base[s] for s in base)
        assert row["losses"] == sum(base[s] and not mine[s] for s in base)
    assert result["models"][1]["windows"] == demos + r1 + r2
    assert (out / "models" / "round_2" / "model.safetensors").is_file()
    md = (out / "state_dagger.md").read_text()
    assert "vs round 0" in md and md.count("\n| ") == 3 + 3  # 3 rounds; then 2 rounds of rollouts + a header
    # each round's label gap is the previous round's policy against the round's labels, from the stored windows
    from dt_gym.models.state_policy import StateChunkPolicy

    r1_windows = dict(np.load(cells / "data_dagger_r1.npz"))
    gap = sd.first_action_gap(StateChunkPolicy.from_pretrained(shipped), r1_windows)
    assert [r["round"] for r in result["rounds"]] == [1, 2] and result["rounds"][0]["label_gap"] == gap


def test_the_table_pairs_by_seed_and_counts_failures():
    def eps(ok):
        return [{"seed": s, "success": o, "failure": "" if o else "partial push"} for s, o in enumerate(ok)]

    md, rows = sd.table([{"round": 1, "windows": 10, "per_episode": eps([1, 1, 0, 1])},
                         {"round": 0, "per_episode": eps([0, 1, 1, 0])}])
    assert [r["round"] for r in rows] == [0, 1]  # sorted: round 0 is the baseline whatever the order given
    assert (rows[1]["wins"], rows[1]["losses"]) == (2, 1) and rows[1]["failures"] == {"partial push": 1}
    assert rows[0]["failures"] == {"partial push": 2} and np.isclose(rows[1]["mcnemar_p"], 1.0)
    assert "| 1 | 10 | 75.0%" in md


class _Shifted:
    """A stand-in policy: the windows' own first actions plus ``shift``."""

    def __init__(self, targets, shift):
        self.targets, self.shift = targets, shift

    def predict_chunk(self, inputs):
        import torch

        return torch.from_numpy(self.targets[inputs[:, 0].astype(int)] + self.shift)


def test_the_label_gap_is_the_mean_first_action_distance():
    rng = np.random.default_rng(0)
    targets = rng.normal(size=(50, 4, 3)).astype(np.float32)
    windows = {"inputs": np.arange(50, dtype=np.float32)[:, None], "targets": targets}
    assert sd.first_action_gap(_Shifted(targets, 0.0), windows) == 0.0
    assert np.isclose(sd.first_action_gap(_Shifted(targets, 0.25), windows), 0.25)
    # only the first action counts: a policy off on later steps of the chunk has no gap
    later = np.zeros_like(targets)
    later[:, 1:] = 1.0
    assert sd.first_action_gap(_Shifted(targets, later), windows) == 0.0


@pytest.mark.parametrize("flags, message", [
    (["--task", "fly"], "task: unknown 'fly'"),
    (["--demo-tasks", "sweep"], "demo_tasks: unknown"),
    (["--beta", "2"], "beta must be in"),
    (["--only-failures", "--beta", "0.5"], "only_failures needs beta 0"),
    (["--init", "/nonexistent/policy"], "holds no state policy"),
])
def test_bad_flags_are_one_line_naming_them(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as e:
        sd.main(flags + ["--out", str(tmp_path / "x")])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_only_failures_labels_the_rollouts_the_policy_fails_on_the_same_path():
    from dt_gym.assets import shipped_bundle
    from dt_gym.models.state_policy import StateChunkPolicy

    # the shipped checkpoint's shared (DART) state policy: on CloseDrawer it solves validation seed 300100 and fails
    # 300108 (a partial push); CloseDrawer's own state policy solves both
    policy = StateChunkPolicy.from_pretrained(shipped_bundle("modular") / "state_policy")
    env_id = "dt_gym/ArxLift-CloseDrawer-v0"
    rec, arr = sd.policy_windows(policy, env_id, [300100, 300108], label_every=8, only_failures=True)
    assert rec["labelled_episodes"] == 1 and rec["policy_successes"] == 1 and rec["episodes"] == 2
    assert set(arr["episode"].tolist()) == {300108} and rec["windows"] == 200 // 8
    # the labelled pass took the path the unlabelled one judged: its windows are those of labelling it outright
    _, plain = sd.policy_windows(policy, env_id, [300108], label_every=8)
    for k in ("inputs", "targets", "mask"):
        np.testing.assert_array_equal(arr[k], plain[k])
    with pytest.raises(RuntimeError, match="solved all 1 rollouts"):
        sd.policy_windows(policy, env_id, [300100], only_failures=True)
    with pytest.raises(ValueError, match="only_failures needs beta = 0"):
        sd.policy_windows(policy, env_id, [300100], only_failures=True, beta=0.5)


@pytest.mark.xfail(strict=True, reason="known leak: the step after the labeller's look-ahead at step 8 of seed "
                   "250234 differs from the plain rollout's by up to 5.3e-6 (not tracked down; likely physics-engine "
                   "state restoreState does not hold); strict, so a fix shows up here")
def test_a_look_ahead_leaves_the_next_step_bit_exact():
    from dt_gym.experiments.relabel import expert_chunk, make_labeller
    from dt_gym.experiments.state_ceiling import state_env, state_input
    from dt_gym.models.state_policy import StateChunkPolicy

    policy = StateChunkPolicy.from_pretrained(sd._shipped_state_policy("close_drawer"))
    plain, labelled = (state_env("dt_gym/ArxLift-CloseDrawer-v0", 0) for _ in range(2))
    obs, _ = plain.reset(seed=250234)
    labelled.reset(seed=250234)
    labeller = make_labeller(labelled)
    chunk = []
    try:
        for t in range(10):
            if t % 2 == 0:
                expert_chunk(labelled, labeller, 16)  # simulated and undone
            if not chunk:
                chunk = list(policy.predict_chunk(state_input(plain, obs))[0, :8].numpy())
            a = chunk.pop(0)
            obs, *_ = plain.step(a)
            other, *_ = labelled.step(a)
            np.testing.assert_array_equal(obs["state"], other["state"], err_msg=f"step {t}")
    finally:
        plain.close(), labelled.close()
