"""The reference refiner's committed evidence: the validation sweep's table and the claims docs/results.md makes of
it, and the pre-registered plans (seeds never used before, the registered config the validation chose)."""

import json
from collections import Counter
from pathlib import Path

import numpy as np

from dt_gym.experiments.cell_store import CellStore
from dt_gym.experiments.preregistered import read_preregistration
from dt_gym.experiments.refiner_sweep import cells_from_store, sweep_markdown
from dt_gym.refine.presets import named_config

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "docs" / "results"
PLANS = ("reference_refine", "reference_refine_pick_place", "reference_refine_close_drawer")


def _store(d: Path) -> CellStore:
    return CellStore(d, json.loads((d / "store.json").read_text())["settings"])


def test_the_validation_table_is_what_its_cells_give_and_chose_the_registered_arm():
    d = RES / "reference_refine" / "validation"
    store = _store(d)
    assert (d / "sweep.md").read_text().strip() == sweep_markdown(cells_from_store(store)).strip()
    by = {}
    for c in store.records():
        by.setdefault(c["config"], {})[c["seed"]] = c
    assert all(sorted(v) == list(range(303200, 303400)) for v in by.values()) and len(by) == 5
    rate = {k: sum(c["success"] for c in v.values()) for k, v in by.items()}
    assert rate == {"unrefined": 119, "policy16_consensus_first1": 134, "policy16_reference_first1": 152,
                    "policy16_reference": 182, "policy16_reference_first6": 185}
    plan = read_preregistration(ROOT / "docs" / "preregistration" / "reference_refine.md")
    assert max(rate, key=rate.get) == "policy16_reference_first6" == plan.comparisons[0]
    fails = {k: Counter(c["failure"] for c in v.values() if not c["success"]) for k, v in by.items()}
    # docs/results.md: missed handles 33 -> 2, releases during the pull 23 -> 5
    assert (fails["unrefined"]["missed handle"], fails["policy16_reference_first6"]["missed handle"]) == (33, 2)
    assert (fails["unrefined"]["released early"], fails["policy16_reference_first6"]["released early"]) == (23, 5)
    # every arm's refiner ran with the reference weight the name says
    for name, v in by.items():
        assert {c["refiner"].get("w_reference", 0.0) for c in v.values()} == {1.0 if "reference" in name else 0.0}


def test_the_reference_plans_use_seeds_no_other_plan_or_study_used():
    plans = [read_preregistration(ROOT / "docs" / "preregistration" / f"{n}.md") for n in PLANS]
    ranges = [set(p.seed_list) for p in plans]
    assert not (ranges[0] & ranges[1] or ranges[0] & ranges[2] or ranges[1] & ranges[2])
    assert [len(r) for r in ranges] == [400, 200, 200]  # the plans' n per arm
    assert all(p.code_commit == plans[0].code_commit for p in plans)
    others = [p for p in (ROOT / "docs" / "preregistration").glob("*.md") if p.stem not in PLANS]
    for path in others:
        text = path.read_text()
        plan = json.loads(text.split("```json\n", 1)[1].split("\n```", 1)[0])
        lo, hi = plan["seeds"]
        assert not set(range(lo, hi + 1)) & set().union(*ranges), path.name
    assert min(min(r) for r in ranges) >= 109_000  # above every held-out seed spent before (100000..108999)


def _mean_replan_cost(run: str, bench: str, label: str) -> tuple[float, int, int, float]:
    """``(mean cost per replan, refined replans, replans, r)`` of a registered run's reference arm: ``1 + r *
    refined / replans`` (the plans' definition), ``r`` the benchmark's paired ratio for a refined replan."""
    plan = read_preregistration(ROOT / "docs" / "preregistration" / f"{run}.md")
    arm = plan.comparisons[0]
    k = named_config(arm).refine_replans
    cells = [c for c in _store(RES / f"confirm_{run}").records() if c["config"] == arm]
    replans = sum(c["replans"] for c in cells)
    refined = sum(min(k, c["replans"]) for c in cells)
    r = json.loads((RES / "bench_refiner" / bench / "bench_refiner.json").read_text())["rows"][label]
    assert r["per_policy_call"] == np.median([b / a for a, b in r["pairs_ms"]])  # the stored raw pairs give it
    return 1 + r["per_policy_call"] * refined / replans, refined, replans, r["per_policy_call"]


def test_the_quoted_costs_are_what_the_cells_and_the_benchmark_give():
    text = " ".join((ROOT / "docs" / "results.md").read_text().split())
    cost, refined, replans, r = _mean_replan_cost("reference_refine", "reference", "policy K=10 + reference N=16")
    assert (refined, replans) == (2400, 5064) and f"{r:.2f}x one policy call" in text
    assert f"1 + {r:.2f} x {refined / replans:.3f} = {cost:.2f}x" in text and cost > 3  # the goal missed
    cost, refined, replans, r = _mean_replan_cost("reference_refine_cost", "reference_n8",
                                                  "policy K=10 + reference N=8")
    assert (refined, replans) == (2400, 5314) and f"{r:.2f}x one policy call" in text
    assert f"1 + {r:.2f} x {refined / replans:.3f} = {cost:.2f}x" in text and cost <= 3  # the goal met
