"""Pre-registered runs: the plan file is parsed and checked, the code must be the registered commit's, the
analysis is complete or refused, and Holm's correction is right on a known family."""

import json
import subprocess

import pytest

from dt_gym.experiments.preregistered import (
    Preregistration,
    analyse,
    check_code_commit,
    holm,
    read_preregistration,
)

PLAN = {"name": "toy", "code_commit": "abc1234", "task": "T", "arms": ["unrefined", "policy8_consensus",
                                                                           "random_policy8"],
        "baseline": "unrefined", "comparisons": ["policy8_consensus", "random_policy8"], "seeds": [10, 19]}


def _file(tmp_path, plan):
    path = tmp_path / "plan.md"
    path.write_text("# A plan\n\nHypothesis: ...\n\n```json\n" + json.dumps(plan) + "\n```\n\nPower: ...\n")
    return path


def test_the_plan_is_read_from_the_files_json_block_and_checked(tmp_path):
    plan = read_preregistration(_file(tmp_path, PLAN))
    assert plan.arms == ("unrefined", "policy8_consensus", "random_policy8") and plan.seed_list == list(range(10, 20))
    for bad, msg in (({"arms": ["unrefined", "nope"]}, "not named configurations"),
                     ({"comparisons": ["unrefined"]}, "no comparison the baseline"),
                     ({"seeds": [20, 10]}, "seeds must be"),
                     ({"correction": "bonferroni"}, "correction 'bonferroni' is not defined"),
                     ({"code_commit": "main"}, "not a commit hash"),
                     ({"colour": 1}, "unknown plan fields")):
        with pytest.raises(ValueError, match=msg):
            read_preregistration(_file(tmp_path, {**PLAN, **bad}))
    (tmp_path / "empty.md").write_text("no plan here")
    with pytest.raises(ValueError, match="no fenced json block"):
        read_preregistration(tmp_path / "empty.md")


def test_holm_matches_a_hand_computed_family():
    adj = holm({"a": 0.01, "b": 0.04, "c": 0.03})
    # sorted 0.01, 0.03, 0.04 -> x3, x2, x1 = 0.03, 0.06, 0.04 -> monotone: 0.03, 0.06, 0.06
    assert adj == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06})
    assert holm({"a": 0.6, "b": 0.7}) == {"a": 1.0, "b": 1.0}


def _cell(config, wins):
    eps = [{"seed": 10 + i, "success": i in wins} for i in range(10)]
    return {"env_id": "T", "config": config, "per_episode": eps, "episodes": 10, "successes": len(wins)}


def test_the_analysis_pairs_by_seed_applies_holm_and_refuses_an_incomplete_arm():
    plan = Preregistration(**PLAN)
    cells = [_cell("unrefined", set()), _cell("policy8_consensus", set(range(10))), _cell("random_policy8", {0})]
    result, md = analyse(plan, cells)
    c = result["comparisons"]
    assert (c["policy8_consensus"]["wins"], c["policy8_consensus"]["losses"]) == (10, 0)
    assert c["policy8_consensus"]["p"] == pytest.approx(2 * 0.5 ** 10)
    assert c["policy8_consensus"]["p_holm"] == pytest.approx(2 * 2 * 0.5 ** 10)
    assert c["policy8_consensus"]["verdict"] == "better"
    assert c["random_policy8"]["verdict"] == "no significant difference"
    assert "| policy8_consensus | 100.0% [72.2, 100.0] (10/10) | +10 / -0 |" in md
    short = [_cell("unrefined", set()), _cell("policy8_consensus", set()), dict(_cell("random_policy8", set()))]
    short[2]["per_episode"] = short[2]["per_episode"][:9]
    with pytest.raises(ValueError, match="'random_policy8' has 9 of the plan's 10 episodes"):
        analyse(plan, short)


def test_the_run_refuses_code_that_differs_from_the_registered_commit(tmp_path):
    def git(*a):
        return subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True, text=True).stdout.strip()

    git("init", "-q")
    (tmp_path / "dt_gym").mkdir()
    (tmp_path / "dt_gym" / "x.py").write_text("A = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "code")
    commit = git("rev-parse", "--short", "HEAD")
    check_code_commit(commit, root=tmp_path)  # the registered code: runs
    (tmp_path / "docs.md").write_text("a note")  # not library code: still runs
    check_code_commit(commit, root=tmp_path)
    (tmp_path / "dt_gym" / "x.py").write_text("A = 2\n")
    with pytest.raises(RuntimeError, match="differs from the pre-registered commit"):
        check_code_commit(commit, root=tmp_path)
