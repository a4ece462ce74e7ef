"""dt-gym exp confirm-policies: the plan's checks, the paired analysis on constructed outcomes where the answer is
known, and the whole path on real dt-gym eval outputs (two arms, two episodes)."""

import json
import shutil
from pathlib import Path

import pytest

from dt_gym.experiments.policy_confirm import (
    PolicyPlan,
    analyse_policies,
    main,
    read_episodes,
    read_policy_plan,
    task_name,
)

OD, CD = "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0"
PLAN = {"name": "t", "code_commit": "a5547c6", "tasks": [OD, CD], "primary": OD,
        "arms": {"old": "ckpt/old", "new": "ckpt/new"}, "baseline": "old", "seeds": [10, 49]}


def _plan_file(tmp_path: Path, plan: dict) -> Path:
    p = tmp_path / "plan.md"
    p.write_text("# a plan\n\n```json\n" + json.dumps(plan) + "\n```\n")
    return p


def _collected(outcomes: dict, seeds: list[int], digests=("d_old", "d_new")) -> dict:
    """``{(arm, task): [bool per seed]}`` -> collect_runs' form."""
    out = {}
    for arm, digest in zip(("old", "new"), digests):
        out[arm] = {"checkpoint": f"ckpt/{arm}", "digest": digest, "tasks": {
            t: {"key": f"k{arm}", "episodes": {s: {"seed": s, "success": ok, "failure": "" if ok else "missed handle"}
                                              for s, ok in zip(seeds, outcomes[arm, t])}} for t in (OD, CD)}}
    return out


def test_the_plan_refuses_what_it_cannot_test(tmp_path):
    plan = read_policy_plan(_plan_file(tmp_path, PLAN))
    assert plan.compared == ["new"] and plan.seed_list == list(range(10, 50))
    for bad, what in (({"primary": "x"}, "primary"), ({"baseline": "none"}, "baseline"),
                      ({"variant": "action_only"}, "trajectory-guided"), ({"test": "t"}, "not defined"),
                      ({"seeds": [5, 1]}, "seeds"), ({"code_commit": "main"}, "commit")):
        with pytest.raises(ValueError, match=what):
            read_policy_plan(_plan_file(tmp_path, {**PLAN, **bad}))
    with pytest.raises(ValueError, match="unknown plan fields"):
        read_policy_plan(_plan_file(tmp_path, {**PLAN, "n": 3}))
    assert task_name(OD) == "ArxLift-OpenDrawer" and task_name("PickCube-v1") == "PickCube"


def test_the_analysis_pairs_by_seed_corrects_for_every_task_and_decides_as_registered():
    plan = PolicyPlan(**PLAN)
    seeds = plan.seed_list
    # OpenDrawer: new wins 14 seeds, loses 1 (p ~ 0.001); CloseDrawer: 3 wins, 3 losses
    od_old = [i % 2 == 0 for i in range(40)]
    od_new = [True if 1 <= i < 29 and i % 2 == 1 else od_old[i] for i in range(40)]
    od_new[0] = False
    cd_old = [i < 30 for i in range(40)]
    cd_new = [False, False, False] + cd_old[3:30] + [True, True, True] + cd_old[33:]
    result, md = analyse_policies(plan, _collected({("old", OD): od_old, ("new", OD): od_new,
                                                    ("old", CD): cd_old, ("new", CD): cd_new}, seeds))
    od, cd = result["tasks"][OD]["new"], result["tasks"][CD]["new"]
    assert (od["wins"], od["losses"], cd["wins"], cd["losses"]) == (14, 1, 3, 3)
    assert od["p"] < 0.01 and od["p_holm"] == pytest.approx(2 * od["p"]) and cd["p_holm"] == 1.0
    assert od["verdict"] == "better" and cd["verdict"] == "no significant difference"
    assert result["decisions"]["new"] == {"h1": True, "worse": [], "replaces_baseline": True}
    assert "| ArxLift-OpenDrawer | new | " in md and "so it replaces `old`" in md
    # the same gain with a significant loss elsewhere: H1 holds, yet the candidate does not replace the baseline
    cd_bad = [False] * 30 + cd_old[30:]
    result, md = analyse_policies(plan, _collected({("old", OD): od_old, ("new", OD): od_new,
                                                    ("old", CD): cd_old, ("new", CD): cd_bad}, seeds))
    assert result["decisions"]["new"] == {"h1": True, "worse": [CD], "replaces_baseline": False}
    assert "does not replace" in md


def test_the_analysis_refuses_an_incomplete_run_or_another_baseline():
    plan = PolicyPlan(**{**PLAN, "shipped_digest": "d_old"})
    seeds = plan.seed_list
    ok = {(a, t): [True] * 40 for a in ("old", "new") for t in (OD, CD)}
    analyse_policies(plan, _collected(ok, seeds))
    short = _collected(ok, seeds)
    del short["new"]["tasks"][CD]["episodes"][seeds[-1]]
    with pytest.raises(ValueError, match="lacks 1 of the plan's 40 seeds"):
        analyse_policies(plan, short)
    with pytest.raises(ValueError, match="registered d_old"):
        analyse_policies(plan, _collected(ok, seeds, digests=("other", "d_new")))


def _shipped_and_copy(tmp_path: Path):
    """``(plan, prereg file, dt-gym eval parser)``: the shipped trajectory-guided policy ("old") against a copy of
    it ("new") on OpenDrawer, seeds 300000..300001, in ``tmp_path`` (the cwd)."""
    import argparse

    from dt_gym.assets import shipped_bundle
    from dt_gym.bundle import read_bundle
    from dt_gym.evaluation import eval_cli

    shipped = read_bundle(shipped_bundle()).policy_traj
    shutil.copytree(shipped, "copy")
    plan = {**PLAN, "tasks": [OD], "arms": {"old": str(shipped), "new": "copy"}, "seeds": [300000, 300001]}
    parser = argparse.ArgumentParser()
    eval_cli.add_arguments(parser)
    return plan, _plan_file(tmp_path, plan), parser


def test_confirm_policies_on_real_evaluations_keeps_only_each_checkpoints_cells(tmp_path, monkeypatch):
    """Two arms (the shipped trajectory-guided policy and a copy of it), one task, two episodes each, run by the
    registered dt-gym eval command; a stray cell of another checkpoint in an arm's run is not counted; the
    results directory alone reproduces the analysis."""
    from dt_gym.evaluation import eval_cli
    from dt_gym.experiments.policy_confirm import _eval_argv

    monkeypatch.chdir(tmp_path)
    plan, prereg, parser = _shipped_and_copy(tmp_path)
    for arm in ("old", "new"):
        assert eval_cli.run(parser.parse_args(_eval_argv(PolicyPlan(**plan), arm, OD, Path("runs/t"), 1))) == 0
    cell = next(Path("runs/t/new/ArxLift-OpenDrawer/cells").glob("*__300000.json"))
    key = cell.name.split("__")[2]
    stray = json.loads(cell.read_text())
    stray["episode"]["success"] = not stray["episode"]["success"]  # another checkpoint's outcome on that seed
    (cell.parent / "ArxLift-OpenDrawer-v0__traj__0123456789__300000.json").write_text(json.dumps(stray))
    assert main(["--prereg", str(prereg), "--analyse-only", "--out", "res"]) == 0
    result = json.loads(Path("res/confirm_policies.json").read_text())
    row = result["tasks"][OD]
    assert row["old"]["episodes"] == row["new"]["episodes"] == 2
    assert (row["new"]["wins"], row["new"]["losses"]) == (0, 0)  # the same weights: the same episodes
    assert result["digests"]["old"] == result["digests"]["new"]
    written = sorted(p.name for p in Path("res/cells/new/ArxLift-OpenDrawer").glob("*.json"))
    assert written == ["300000.json", "300001.json"]
    md = Path("res/confirm_policies.md").read_text()
    shutil.rmtree("runs")
    assert main(["--prereg", str(prereg), "--analyse-only", "--out", "res"]) == 0
    assert Path("res/confirm_policies.md").read_text() == md
    assert read_episodes(Path("res"))["new"]["tasks"][OD]["key"] == key


def test_a_partial_run_is_written_without_analysis_and_restored_on_a_fresh_machine(tmp_path, monkeypatch):
    """--partial writes the episodes so far and no table; on a machine without the runs, those committed episodes
    go back into the eval store under the plan's own cell keys, so only the missing seeds would run; an arm whose
    checkpoint changed is not restored."""
    from dt_gym.evaluation import eval_cli
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.experiments.policy_confirm import _eval_argv, _plan_job, restore_runs

    monkeypatch.chdir(tmp_path)
    plan, prereg, parser = _shipped_and_copy(tmp_path)
    shipped = plan["arms"]["old"]
    argv = _eval_argv(PolicyPlan(**plan), "old", OD, Path("runs/t"), 1)
    argv[argv.index("--episodes") + 1] = "1"  # stopped after its first episode; "new" not started
    assert eval_cli.run(parser.parse_args(argv)) == 0
    original = next(Path("runs/t/old/ArxLift-OpenDrawer/cells").glob("*__300000.json")).read_text()
    assert main(["--prereg", str(prereg), "--partial", "--out", "res"]) == 0
    assert json.loads(Path("res/partial.json").read_text())["episodes"] == {"old": {"ArxLift-OpenDrawer": 1},
                                                                           "new": {"ArxLift-OpenDrawer": 0}}
    assert [p.name for p in Path("res/cells/old/ArxLift-OpenDrawer").glob("*.json")] == ["300000.json"]
    assert not Path("res/confirm_policies.md").exists()
    shutil.rmtree("runs")  # a fresh machine
    with pytest.raises(ValueError, match="lacks 1 of the plan's 2 seeds"):
        main(["--prereg", str(prereg), "--analyse-only", "--out", "res"])  # a partial run decides nothing
    assert restore_runs(PolicyPlan(**plan), Path("res"), Path("runs/t")) == 1
    job = _plan_job(PolicyPlan(**plan), "old", OD, Path("runs/t"))
    store = CellStore(Path("runs/t/old/ArxLift-OpenDrawer"), {})
    assert store.has(job.cell(300000)) and not store.has(job.cell(300001))
    assert json.loads(next(store.cells.glob("*__300000.json")).read_text()) == json.loads(original)
    assert restore_runs(PolicyPlan(**plan), Path("res"), Path("runs/t")) == 0  # nothing twice
    shutil.rmtree("runs")
    (Path("copy") / "stats.json").write_text((Path("copy") / "stats.json").read_text() + " ")
    plan_changed = {**plan, "arms": {"old": "copy", "new": str(shipped)}}  # "old" now names another checkpoint
    assert restore_runs(PolicyPlan(**plan_changed), Path("res"), Path("runs/t")) == 0
