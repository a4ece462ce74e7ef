"""The registered trajectory-guided policy runs against their committed results: docs/preregistration/<name>.md
and docs/results/<name>/ for each name in RUNS, every arm on every registered seed and task, at the registered
library code with nothing uncommitted, the baseline the registered checkpoint, the table what the episodes give, and
the decision the one the plan fixed; and the shipped trajectory-guided policy the one those decisions leave, in the
order they were registered."""

import functools
import json
import subprocess
from pathlib import Path

import pytest

from dt_gym.experiments.policy_confirm import analyse_policies, read_episodes, read_policy_plan

ROOT = Path(__file__).resolve().parents[1]
RUNS = ("dagger_traj_policy", "dagger_cd_demos")  # in the order they were registered and run
RESULTS = ROOT / "docs" / "results" / "dagger_traj_policy"


@functools.cache  # one analysis per run for the whole module
def _run(name: str):
    plan = read_policy_plan(ROOT / "docs" / "preregistration" / f"{name}.md")
    results = ROOT / "docs" / "results" / name
    collected = read_episodes(results)
    result, md = analyse_policies(plan, collected)  # raises on a missing seed or another baseline checkpoint
    return plan, results, collected, result, md


@pytest.mark.parametrize("name", RUNS)
def test_a_registered_policy_run_is_what_its_plan_fixed(name):
    plan, results, collected, result, md = _run(name)
    assert md == (results / "confirm_policies.md").read_text().strip()
    assert json.loads((results / "confirm_policies.json").read_text())["decisions"] == result["decisions"]
    codes = {e["code"] for a in collected.values() for t in a["tasks"].values() for e in t["episodes"].values()}
    for code in codes:  # every episode at a commit whose library code is the registered one, nothing uncommitted
        assert code and not code.endswith("+dirty"), code
        diff = subprocess.run(["git", "diff", "--quiet", plan.code_commit, code, "--", "dt_gym", "envs", "wrappers"],
                              cwd=ROOT, capture_output=True)
        assert diff.returncode == 0, f"{code} runs other library code than {plan.code_commit}"
    # results.md quotes the registered table's rows
    text = (ROOT / "docs" / "results.md").read_text().splitlines()
    rows = [line for line in md.splitlines() if line.startswith("| ArxLift-") and "%" in line]  # the main table
    assert rows and all(row in text for row in rows)


def test_the_shipped_policy_is_the_one_the_registered_decisions_leave():
    """Each run's baseline is the checkpoint shipped when it was registered; a run whose candidate passed replaced
    it; the shipped checkpoint now is the last one standing."""
    from dt_gym.assets import shipped_bundle
    from dt_gym.bundle import read_bundle
    from dt_gym.evaluation.episode_job import checkpoint_digests

    standing = None
    for name in RUNS:
        plan, _, collected, result, _ = _run(name)
        assert standing in (None, plan.shipped_digest), f"{name} registered against {plan.shipped_digest}"
        standing = plan.shipped_digest
        if result["decisions"]["dagger"]["replaces_baseline"]:
            standing = collected["dagger"]["digest"]
    assert checkpoint_digests(read_bundle(shipped_bundle()))["policy_traj"] == standing


DIAGNOSIS = RESULTS.parent / "dagger_traj_policy_diagnosis"
# eval dir -> (what was fine-tuned, its train dir or None): docs/results.md's diagnosis table, in order
DIAG_ROWS = (("eval_shipped", "the shipped policy, not fine-tuned", None),
             ("eval_clean300", "6 clean expert demonstrations (OpenDrawer)", "train_clean300"),
             ("eval_od_dart", "the DART round, OpenDrawer", "train_od_dart"),
             ("eval_od", "DART + DAgger rounds, OpenDrawer", "train_od"),
             ("eval_bf16", "DART + DAgger rounds, every task (bf16)", "train_bf16"),
             ("eval_fp32", "DART + DAgger rounds, every task (fp32)", "train_fp32"))
SEEDS = range(300000, 300020)


def diagnosis_rows() -> list[str]:
    """docs/results.md's table of the 300-step fine-tunes, from their committed cells and training logs."""
    from dt_gym.evaluation.stats import format_rate

    rows = []
    for eval_dir, what, train_dir in DIAG_ROWS:
        eps = {}
        for p in (DIAGNOSIS / eval_dir / "cells").glob("*.json"):
            e = json.loads(p.read_text())["episode"]
            eps[e["seed"]] = e
        ok = [eps[s]["success"] for s in SEEDS]
        modes = [sum(eps[s]["failure"] == m for s in SEEDS) for m in ("missed handle", "partial pull",
                                                                        "released early")]
        if train_dir:
            summary = json.loads((DIAGNOSIS / train_dir / "train_summary.json").read_text())
            train = f"{summary['precision']} | {summary['best_val_loss']:.3f}"
        else:
            train = "- | -"
        rows.append(f"| {what} | {train} | {format_rate(sum(ok), len(ok))} | " + " | ".join(map(str, modes)) + " |")
    return rows


def test_the_diagnosis_table_is_what_its_cells_and_logs_give():
    text = (ROOT / "docs" / "results.md").read_text().splitlines()
    rows = diagnosis_rows()
    missing = [r for r in rows if r not in text]
    assert not missing, missing
    # the loss before fitting, quoted in the text: the first validation of the 10- and 30-step runs
    first = {d: json.loads((DIAGNOSIS / d / "metrics.jsonl").read_text().splitlines()[0])["val_loss"]
             for d in ("train_short", "train_clean")}
    body = "\n".join(text)
    assert f"{first['train_short']:.1f} against {first['train_clean']:.2f}" in body
