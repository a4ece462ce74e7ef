"""docs/preregistration/dagger_traj_policy.md against its committed run (docs/results/dagger_traj_policy/): every
arm on every registered seed and task, at the registered library code with nothing uncommitted, the baseline the
registered checkpoint, the table what the episodes give, the decision the one the plan fixed, and the shipped
trajectory-guided policy the one that decision leaves."""

import json
import subprocess
from pathlib import Path

from dt_gym.experiments.policy_confirm import analyse_policies, read_episodes, read_policy_plan

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "docs" / "preregistration" / "dagger_traj_policy.md"
RESULTS = ROOT / "docs" / "results" / "dagger_traj_policy"


def test_the_dagger_policy_preregistration_is_what_its_committed_run_did():
    from dt_gym.assets import shipped_bundle
    from dt_gym.bundle import read_bundle
    from dt_gym.evaluation.episode_job import checkpoint_digests

    plan = read_policy_plan(PLAN)
    collected = read_episodes(RESULTS)
    result, md = analyse_policies(plan, collected)  # raises on a missing seed or another baseline checkpoint
    assert md == (RESULTS / "confirm_policies.md").read_text().strip()
    assert json.loads((RESULTS / "confirm_policies.json").read_text())["decisions"] == result["decisions"]
    codes = {e["code"] for a in collected.values() for t in a["tasks"].values() for e in t["episodes"].values()}
    for code in codes:  # every episode at a commit whose library code is the registered one, nothing uncommitted
        assert code and not code.endswith("+dirty"), code
        diff = subprocess.run(["git", "diff", "--quiet", plan.code_commit, code, "--", "dt_gym", "envs", "wrappers"],
                              cwd=ROOT, capture_output=True)
        assert diff.returncode == 0, f"{code} runs other library code than {plan.code_commit}"
    shipped = checkpoint_digests(read_bundle(shipped_bundle()))["policy_traj"]
    replaced = result["decisions"]["dagger"]["replaces_baseline"]
    assert shipped == (collected["dagger"]["digest"] if replaced else plan.shipped_digest)
    # results.md quotes the registered table's rows
    text = (ROOT / "docs" / "results.md").read_text().splitlines()
    rows = [line for line in md.splitlines() if line.startswith("| ArxLift-") and "%" in line]  # the main table
    assert rows and all(row in text for row in rows)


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
