"""docs/results.md's "What broke the candidate" tables against their committed episodes, training logs and label
spread (docs/results/dagger_recipe/): every row is what the cells give, paired by seed with the shipped policy."""

import json
from pathlib import Path

from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_counts

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "dagger_recipe"
SEEDS = list(range(300000, 300100))
MODES = ("missed handle", "partial pull", "released early")
# eval dir -> (row label, training summary or None): the table's rows, in order
ROWS = (("eval_shipped", "nothing (the shipped policy)", None),
        ("eval_mixed_round_01", "DART + a beta-0.5 round (round 1 of the earlier recipe)",
         "mixed_od/train_round_01"),
        ("eval_mixed_round_02", "... + a pure round (round 2 of the earlier recipe)", "mixed_od/train_round_02"),
        ("eval_pure_round_01", "DART + a pure round (the candidate's recipe)", "pure_od/train_round_01"),
        ("eval_clip3", "DART + the pure round, expert actions clipped to 3 sd", "clip3"))
SPREAD_CHANNELS = ("wz", "dq1", "dq5")


def _episodes(eval_dir: str) -> dict[int, dict]:
    eps = {}
    for p in (RESULTS / eval_dir / "cells").glob("*.json"):
        e = json.loads(p.read_text())["episode"]
        eps[e["seed"]] = e
    return eps


def _p(p: float) -> str:
    return f"{p:.2f}" if p >= 0.01 else f"{p:.1e}"


def recipe_rows() -> list[str]:
    base = _episodes("eval_shipped")
    rows = []
    for eval_dir, what, train in ROWS:
        eps = _episodes(eval_dir)
        assert sorted(eps) == SEEDS == sorted(base), eval_dir
        a, b = [base[s]["success"] for s in SEEDS], [eps[s]["success"] for s in SEEDS]
        modes = " | ".join(str(sum(eps[s]["failure"] == m for s in SEEDS)) for m in MODES)
        if train is None:
            rows.append(f"| {what} | - | {format_rate(sum(b), len(b))} | - | - | {modes} |")
            continue
        loss = json.loads((RESULTS / train / "train_summary.json").read_text())["best_val_loss"]
        losses, wins = paired_counts(a, b)
        rows.append(f"| {what} | {loss:.3f} | {format_rate(sum(b), len(b))} | +{wins} / -{losses} | "
                    f"{_p(mcnemar_exact(a, b))} | {modes} |")
    return rows


def spread_rows() -> list[str]:
    spread = json.loads((RESULTS / "label_spread" / "label_spread.json").read_text())["spread"]
    return [f"| {name} | {s['windows']} | {s['beyond']} ({s['share']:.0%}) | "
            + " | ".join(f"{s['mean_abs_z'][c]:.2f}" for c in SPREAD_CHANNELS) + " |" for name, s in spread.items()]


def test_the_recipe_tables_are_what_the_committed_runs_give():
    text = (ROOT / "docs" / "results.md").read_text().splitlines()
    missing = [r for r in recipe_rows() + spread_rows() if r not in text]
    assert not missing, missing
    # the two runs' DART rounds: the earlier run's 30 episodes and this one's record the same number of states
    earlier = json.loads((RESULTS.parent / "dagger_open_drawer" / "round_00_summary.json").read_text())
    again = json.loads((RESULTS / "mixed_od" / "round_00_summary.json").read_text())
    assert earlier["steps"] == again["steps"] and f"this machine's {again['steps']}" in "\n".join(text)
    # the baseline is the shipped checkpoint (the earlier run's shipped arm has the same content key), every other
    # row another checkpoint
    def keys(d):
        return {p.name.split("__")[2] for p in (d / "cells").glob("*.json")}

    shipped = keys(RESULTS / "eval_shipped")
    assert len(shipped) == 1 and shipped == keys(RESULTS.parent / "dagger_open_drawer" / "eval_shipped")
    others = [keys(RESULTS / d) for d, _, train in ROWS if train]
    assert all(len(k) == 1 and not k & shipped for k in others) and len(set.union(*others)) == len(others)


def test_the_readme_quotes_the_recipe_runs():
    readme = " ".join((ROOT / "README.md").read_text().split())
    k = {d: sum(e["success"] for e in _episodes(d).values()) for d, _, _ in ROWS}
    spread = json.loads((RESULTS / "label_spread" / "label_spread.json").read_text())["spread"]
    pure, mixed = spread["pure first: round 1 (beta 0)"]["share"], spread["beta 0.5 first: round 1 (beta 0.5)"]["share"]
    for phrase in (f"from {k['eval_shipped']} to {k['eval_pure_round_01']} of 100",
                   f"takes it to {k['eval_mixed_round_01']}", f"({k['eval_clip3']} of 100)",
                   f"{pure:.0%} of the windows", f"against {mixed:.0%} after a beta-0.5 round"):
        assert phrase in readme, phrase


BASES = {"OpenDrawer": "eval_shipped", "CloseDrawer": "eval_shipped_cd", "PickPlace": "eval_shipped_pp"}
# (what was fine-tuned, where its training summary is, {task: eval dir}): the per-task table, in order
TASK_ROWS = (("OpenDrawer: DART + a beta-0.5 round", "mixed_od/train_round_01", {"OpenDrawer": "eval_mixed_round_01"}),
             ("OpenDrawer: the same data", "steps_od_500", {"OpenDrawer": "eval_od_500"}),
             ("every task: DART + a beta-0.5 round", "mixed_all/train_round_01",
              {"OpenDrawer": "eval_all_r1_od", "CloseDrawer": "eval_all_r1_cd", "PickPlace": "eval_all_r1_pp"}),
             ("every task: the same data", "steps_all_4500",
              {"OpenDrawer": "eval_all_4500_od", "CloseDrawer": "eval_all_4500_cd", "PickPlace": "eval_all_4500_pp"}),
             *((what, f"steps_all_{arm}", {t: f"eval_{arm}_{s}" for t, s in zip(BASES, ("od", "cd", "pp"))})
               for what, arm in (("every task: the demos + DART", "demos_dart_4500"),
                                 ("every task: the demos + DART + a beta-0.5 round", "demos_4500"),
                                 ("every task: the same data", "demos_9000"),
                                 ("every task: CloseDrawer's demos + DART + a beta-0.5 round", "cd_demos_4500"))))
DEMOS = ("pick_place", "open_drawer", "close_drawer")


def _paired(eval_dir: str, base_dir: str) -> tuple[list[bool], list[bool]]:
    """(the baseline's, the arm's) success per validation seed, in seed order; every seed in both."""
    eps, base = _episodes(eval_dir), _episodes(base_dir)
    assert sorted(eps) == SEEDS == sorted(base), eval_dir
    return [base[s]["success"] for s in SEEDS], [eps[s]["success"] for s in SEEDS]


def task_rows() -> list[str]:
    """docs/results.md's table of fine-tuning steps per task, from the committed cells and training summaries."""
    def cell(eval_dir, base_dir):
        a, b = _paired(eval_dir, base_dir)
        losses, wins = paired_counts(a, b)
        return f"{format_rate(sum(b), len(b))} | +{wins} / -{losses}, p = {_p(mcnemar_exact(a, b))}"

    rows = ["| nothing (the shipped policy) | - | - | " + " | ".join(
        f"{format_rate(sum(e['success'] for e in _episodes(d).values()), 100)} | -" for d in BASES.values()) + " |"]
    for what, train, evals in TASK_ROWS:
        summary = json.loads((RESULTS / train / "train_summary.json").read_text())
        cells = " | ".join(cell(evals[t], BASES[t]) if t in evals else "- | -" for t in BASES)
        rows.append(f"| {what} | {summary['steps']} | {summary['data']['train_windows']} | {cells} |")
    return rows


def test_the_steps_per_task_table_is_what_the_committed_runs_give():
    text = (ROOT / "docs" / "results.md").read_text().splitlines()
    missing = [r for r in task_rows() if r not in text]
    assert not missing, missing


def test_the_readme_quotes_the_all_task_rows():
    readme = " ".join((ROOT / "README.md").read_text().split())
    k = {d: sum(e["success"] for e in _episodes(d).values())
         for d in ("eval_all_r1_od", "eval_all_r1_cd", "eval_all_4500_od", "eval_all_4500_cd", "eval_shipped",
                   "eval_shipped_cd", "eval_demos_4500_od", "eval_demos_4500_cd", "eval_cd_demos_4500_od",
                   "eval_cd_demos_4500_cd")}
    for phrase in (f"(OpenDrawer {k['eval_all_r1_od']}, CloseDrawer {k['eval_all_r1_cd']} of 100, against "
                   f"{k['eval_shipped']} and {k['eval_shipped_cd']})",
                   f"bring OpenDrawer back ({k['eval_all_4500_od']}) but not CloseDrawer ({k['eval_all_4500_cd']})",
                   f"(CloseDrawer {k['eval_demos_4500_cd']}, OpenDrawer {k['eval_demos_4500_od']})",
                   f"gives OpenDrawer {k['eval_cd_demos_4500_od']} and CloseDrawer {k['eval_cd_demos_4500_cd']}"):
        assert phrase in readme, phrase


def test_the_demos_kept_in_the_fine_tune_are_the_shipped_policys_own():
    """The regenerated demos have the shipped policy's training windows, every fine-tune "with the demos" read
    them (and the round's files), and the no-demo arm did not."""
    demos = json.loads((RESULTS / "demos" / "demos_summary.json").read_text())["files"]
    shipped = json.loads((ROOT / "dt_gym" / "assets" / "checkpoints" / "arx_lift" / "policy_traj" /
                          "train_summary.json").read_text())["data"]
    assert [Path(f).name for f in shipped["files"]] == [f"demos_{t}.h5" for t in DEMOS] == [Path(f).name for f in demos]
    assert sum(d["episodes"] for d in demos.values()) == shipped["train_episodes"] + shipped["val_episodes"]
    assert sum(d["steps"] for d in demos.values()) == shipped["train_windows"] + shipped["val_windows"]
    assert all(d["successes"] == d["episodes"] and d["sources"] == ["expert"] for d in demos.values())

    def files(arm):
        return [Path(f).name for f in json.loads((RESULTS / arm / "train_summary.json").read_text())["data"]["files"]]

    demo_names = {f"demos_{t}.h5" for t in DEMOS}
    rollouts = files("steps_all_4500")
    assert not demo_names & set(rollouts) and len(rollouts) == 6
    assert files("steps_all_demos_4500") == files("steps_all_demos_9000") == [f"demos_{t}.h5" for t in DEMOS] + rollouts
    assert files("steps_all_demos_dart_4500") == [f"demos_{t}.h5" for t in DEMOS] + rollouts[:3]
    assert files("steps_all_cd_demos_4500") == ["demos_close_drawer.h5"] + rollouts


def test_the_registered_follow_up_is_the_arm_chosen_here_on_fresh_seeds():
    """docs/preregistration/dagger_cd_demos.md registers the validation table's best drawer arm (CloseDrawer's demos
    kept) on seeds no earlier policy registration used, and quotes its validation pairs."""
    from dt_gym.experiments.policy_confirm import read_policy_plan
    from dt_gym.experiments.preregistered import read_preregistration

    plans = ROOT / "docs" / "preregistration"
    plan, previous = read_policy_plan(plans / "dagger_cd_demos.md"), read_policy_plan(plans / "dagger_traj_policy.md")
    earlier = [previous.seeds, read_preregistration(plans / "dagger_first_replan_consensus.md").seeds]
    assert all(plan.seeds[0] > hi for _, hi in earlier) and plan.shipped_digest == previous.shipped_digest
    text = " ".join((plans / "dagger_cd_demos.md").read_text().split())
    for t, s in zip(BASES, ("od", "cd", "pp")):
        losses, wins = paired_counts(*_paired(f"eval_cd_demos_4500_{s}", BASES[t]))
        assert f"+{wins} / -{losses}" in text, t
