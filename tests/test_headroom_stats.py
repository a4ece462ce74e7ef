"""The luck-corrected headroom statistics on outcome matrices whose answer is known, and the labelling protocol
they come from (restored states replay exactly; continuations draw independent noise)."""

import numpy as np
import pytest

from dt_gym.evaluation.headroom_stats import decision_stats, headroom_markdown, permutation_p, summarize_decisions


def test_interchangeable_candidates_show_no_headroom_beyond_luck():
    rng = np.random.default_rng(0)
    mats = [rng.random((16, 3)) < 0.5 for _ in range(200)]  # 16 coins at 50%, 3 flips each
    rows = summarize_decisions([{"t": 0, "outcomes": m} for m in mats], permutations=300)
    r = rows[0]
    assert abs(r["between"]) < 0.01 and abs(r["within"] - 0.25) < 0.01  # the spread is all luck
    assert abs(r["split_ceiling"] - 0.5) < 0.03  # picking on 2 flips gains nothing on the third
    assert r["any_first"] > 0.99  # ... although "some candidate succeeded" nearly always
    assert r["p_chunk_effect"] > 0.05


def test_candidates_that_differ_are_found_and_scored_without_the_winners_curse():
    good = np.ones((4, 3), bool)
    bad = np.zeros((12, 3), bool)
    m = np.concatenate([bad[:1], good, bad[1:]])  # proposal fails always, candidates 1-4 always succeed
    s = decision_stats(m, picks={"oracle": 2, "first": 0})
    assert s["proposal"] == 0 and s["split_ceiling"] == 1 and s["pick_oracle"] == 1 and s["pick_first"] == 0
    assert s["random"] == pytest.approx(4 / 15) and s["within"] == 0
    assert s["between"] == pytest.approx(np.var(m.mean(1), ddof=1))
    assert permutation_p([m] * 5, permutations=200) < 0.01
    md = headroom_markdown(summarize_decisions([{"t": 0, "outcomes": m, "picks": {"oracle": 2}}], 100))
    assert "| 0 | 1 | 0.0% | 26.7% | 100.0% | 100.0% |" in md


def test_split_sample_ceiling_averages_ties_instead_of_favouring_the_first():
    m = np.array([[1, 0], [0, 1]], bool)  # each candidate wins one continuation: no candidate is better
    assert decision_stats(m)["split_ceiling"] == 0.0  # picked on the other continuation, scored on this one
    assert decision_stats(np.array([[1, 1], [1, 1]], bool))["split_ceiling"] == 1.0
    with pytest.raises(ValueError, match="N >= 2"):
        decision_stats(np.ones((1, 3), bool))


def test_label_continuations_replay_a_restored_state_exactly_and_draw_independent_noise():
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.experiments.candidate_labels import _continue
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.seeding import derive_seed

    policy = DreamTrajectoryPolicy.from_bundle(variant="traj")
    env = gym.make("dt_gym/ArxLift-CloseDrawer-v0", image_size=policy.config.image_size[0])
    base = env.unwrapped
    obs, info = base.reset(seed=300_000)
    chunk, _ = policy.predict_chunk(obs, instruction=info["instruction"])
    state = base.save_state()
    runs = {}
    for r in (0, 0, 1):
        base.restore_state(state)
        trace = []
        real_step = base.step

        def spy(a, _real=real_step, _trace=trace):
            out = _real(a)
            _trace.append(np.concatenate([np.asarray(a, np.float32), out[0]["state"]]))
            return out

        base.step = spy
        try:
            _continue(env, chunk, 0, 24, 8, policy, info["instruction"], derive_seed(300_000, 0, r, "continuation"))
        finally:
            del base.step
        runs.setdefault(r, []).append(np.stack(trace))
    np.testing.assert_array_equal(runs[0][0], runs[0][1])  # same continuation seed: bit-identical replay
    assert not np.array_equal(runs[0][0][-1], runs[1][0][-1])  # another continuation: other noise, other path
    for run in (runs[0][0], runs[1][0]):  # both continue the same candidate: its 8 actions first
        np.testing.assert_array_equal(run[:8, :11], chunk[:8].astype(np.float32))
    env.close()


def test_label_candidates_flags_come_from_its_args_and_bad_ones_are_one_usage_line(tmp_path, capsys):
    from dt_gym.experiments.candidate_labels import CandidateLabelsArgs, main

    with pytest.raises(SystemExit) as e:
        main(["--backend", "nope", "--out", str(tmp_path / "l")])
    assert e.value.code == 2 and "backend must be one of" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--continuations", "0", "--out", str(tmp_path / "l")])
    assert not (tmp_path / "l").exists()  # refused before any work
    args = CandidateLabelsArgs()
    assert (args.threads, args.seed, args.decisions, args.candidates) == (1, 400_000, (0, 8, 16, 24), 16)
