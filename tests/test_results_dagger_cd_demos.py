"""docs/results/dagger_cd_demos/recipe/: the registered candidate was re-made by the recipe its plan fixed
(docs/preregistration/dagger_cd_demos.md), from data of the sizes the plan states, and is the validation arm it
was chosen as: the same training curve at every validation, the digest apart only by what a checkpoint records
about wall time. (The registered table itself: tests/test_results_dagger_traj_policy.py.)"""

import functools
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "dagger_cd_demos"
RECIPE = RESULTS / "recipe"
PLAN = ROOT / "docs" / "preregistration" / "dagger_cd_demos.md"
TASKS = ("PickPlace", "OpenDrawer", "CloseDrawer")


@functools.cache
def _registered() -> tuple[dict, str]:
    """``(result, markdown)`` of the registered analysis on the committed episodes."""
    from dt_gym.experiments.policy_confirm import analyse_policies, read_episodes, read_policy_plan

    return analyse_policies(read_policy_plan(PLAN), read_episodes(RESULTS))


def _json(name: str):
    return json.loads((RECIPE / name).read_text())


def test_the_candidates_data_are_the_sizes_the_plan_states():
    plan = " ".join(PLAN.read_text().split())
    demos = _json("demos_close_drawer.json")
    assert demos["env_info"]["env_id"] == "dt_gym/ArxLift-CloseDrawer-v0"
    eps = demos["episodes"]
    assert [e["episode_seed"] for e in eps] == list(range(120))
    assert all(e["success"] and e["source"] == "expert" for e in eps)
    steps = sum(e["elapsed_steps"] for e in eps)
    assert f"The demos: {len(eps)} episodes, {steps} steps" in plan
    dart, dagger = _json("round_00.json"), _json("round_01_data.json")
    assert dart["source"] == "dart" and dagger["source"] == "dagger"
    assert f"round 0: {dart['episodes']} DART episodes, {dart['steps']} steps" in plan
    assert f"round 1: {dagger['episodes']} rollouts (beta 0.5), {dagger['steps']} steps" in plan


def test_the_candidate_was_fine_tuned_on_the_registered_files_and_is_the_validation_arm():
    summary = _json("train_summary.json")
    rounds = [f"runs/dagger_mixed/all_tasks/round_00/dart_ArxLift-{t}.h5" for t in TASKS]
    rounds += [f"runs/dagger_mixed/all_tasks/round_01/dagger_ArxLift-{t}.h5" for t in TASKS]
    assert summary["data"]["files"] == ["runs/demos/demos_close_drawer.h5", *rounds]
    assert summary["init_from"] == "dt_gym/assets/checkpoints/arx_lift/policy_traj"
    assert (summary["steps"], summary["train"]["lr"], summary["train"]["batch_size"]) == (4500, 1e-4, 64)
    chosen = RESULTS.parent / "dagger_recipe" / "steps_all_cd_demos_4500"

    def curve(d: Path) -> list[dict]:
        rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]

    remade = curve(RECIPE)
    assert len(remade) == 9 and remade == curve(chosen)  # every validation loss, to the last digit
    assert summary["best_val_loss"] == json.loads((chosen / "train_summary.json").read_text())["best_val_loss"]
    # the digests differ, and results.md says why: train_summary.json records the seconds the training took
    arms = json.loads((RESULTS / "arms.json").read_text())
    text = " ".join((ROOT / "docs" / "results.md").read_text().split())
    assert f"`{arms['dagger']['digest']}`" in text and "`a843bcfe3e285744`" in text


def test_results_md_quotes_the_registered_runs_failure_rows_and_gap():
    result, md = _registered()
    text = (ROOT / "docs" / "results.md").read_text()
    failure = [line for line in md.splitlines() if line.startswith("| ArxLift-OpenDrawer |") and "%" not in line]
    assert len(failure) == 2 and all(line in text.splitlines() for line in failure)
    arms = result["tasks"]["dt_gym/ArxLift-OpenDrawer-v0"]
    gap = 100 * (arms["shipped"]["successes"] - arms["dagger"]["successes"]) / arms["shipped"]["episodes"]
    assert f"it is {gap:.1f} points below the shipped policy" in " ".join(text.split())


def test_the_readme_quotes_the_registered_run():
    result, _ = _registered()
    readme = " ".join((ROOT / "README.md").read_text().split())
    t = result["tasks"]

    def pct(task, arm):
        return f"{100 * t[task][arm]['successes'] / t[task][arm]['episodes']:.1f}%"

    od, cd, pp = (f"dt_gym/ArxLift-{x}-v0" for x in ("OpenDrawer", "CloseDrawer", "PickPlace"))
    o = t[od]["dagger"]
    f_s, f_d = t[od]["shipped"]["failures"], o["failures"]
    for phrase in (f"OpenDrawer {pct(od, 'dagger')} against the shipped policy's {pct(od, 'shipped')} "
                   f"(+{o['wins']} / -{o['losses']}, Holm p = {o['p_holm']:.2f})",
                   f"CloseDrawer {pct(cd, 'dagger')} against {pct(cd, 'shipped')}",
                   f"PickPlace {pct(pp, 'dagger')} against {pct(pp, 'shipped')}",
                   f"missed handles ({f_d['missed handle']} against {f_s['missed handle']} of 500)",
                   f"during the pull ({f_d['released early']} against {f_s['released early']})"):
        assert phrase in readme, phrase
    assert not result["decisions"]["dagger"]["replaces_baseline"] and "no DAgger checkpoint is shipped" in readme


def test_the_readme_quotes_the_shipped_arm_as_the_shipped_policys_fresh_seed_rates():
    from dt_gym.evaluation.stats import format_rate

    result, _ = _registered()
    readme = " ".join((ROOT / "README.md").read_text().split())
    rates = [f"{task} {format_rate(result['tasks'][f'dt_gym/ArxLift-{task}-v0']['shipped']['successes'], 500)}"
             for task in TASKS]
    assert ", ".join(rates) in readme
