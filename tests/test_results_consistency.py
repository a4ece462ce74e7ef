"""Every success number the docs and README show is what the committed per-episode data give.

* every generated table (ablations, refiner sweeps, the demo, the experts) equals the table its committed JSON
  regenerates;
* the README's "Results at a glance" rows are rebuilt from the ablation's and the held-out sweep's per-episode
  records (counts, Wilson intervals, paired McNemar p);
* every docs/results.md row copied from a generated table is in that table verbatim;
* every "rate [Wilson 95%] (k/n)" cell anywhere in README and docs/results.md is self-consistent (a hand-edited
  count or interval fails).

``check_results(root)`` returns the problems; a test shows it catches a hand-edited number.
"""

import functools
import json
import re
import shutil
from pathlib import Path

import pytest

from dt_gym.evaluation.closed_loop import ablation_markdown
from dt_gym.evaluation.stats import mcnemar_exact, paired_by_seed, wilson_interval
from dt_gym.experiments.expert_success import EpisodeResult, success_table
from dt_gym.experiments.modular_curve import collect_runs, curve_table
from dt_gym.experiments.modular_eval import tables as modular_eval_tables
from dt_gym.experiments.modular_policy import table as modular_table
from dt_gym.experiments.perception_probe import probe_table
from dt_gym.experiments.pixel_modular import table as pixel_modular_table
from dt_gym.experiments.refiner_sweep import merge_cells, sweep_markdown
from dt_gym.experiments.relabel_check import report_table as relabel_table
from dt_gym.experiments.state_ceiling import tables as state_ceiling_tables
from dt_gym.experiments.verifier_offline import tables_from_data

ROOT = Path(__file__).resolve().parents[1]
ABLATIONS = ("ablation_arx", "ablation_arx_first_release", "ablation_fetch", "ablation_fetch_first_budget")
SWEEPS = ("heldout", "validation", "validation_v2", "validation_first")
# docs/results/<dir>: refiner sweeps with the reference score, kept in a cell store
REFERENCE_SWEEPS = ("reference_refine/validation", "reference_refine/validation_secondary")
EXPERTS = ("heldout", "fetch", "arx", "arx_noise")  # docs/results/experts/<name>/expert_success.{json,md}
# docs/preregistration/<name>.md, run into docs/results/confirm_<name>/ (README's headline rows come from these)
CONFIRMED = ("first_replan_consensus", "reference_refine", "reference_refine_cost")
# the same configuration's pre-registered runs on issue 25's secondary tasks (one family: Holm over the two)
SECONDARY = ("first_replan_consensus_pick_place", "first_replan_consensus_close_drawer")
REFERENCE_SECONDARY = ("reference_refine_pick_place", "reference_refine_close_drawer")  # reference_refine's family
# docs/results/dagger_open_drawer/<dir>: dt-gym eval of each DAgger round's policy and of the shipped one
DAGGER = (("eval_shipped", "shipped policy"), ("eval_round_01", "DAgger round 1 (beta 0.5)"),
          ("eval_round_02", "DAgger round 2 (beta 0)"))
# docs/results/modular_policy/<name>/: runs of dt-gym exp modular-policy (validation_<task>_r<R>: R estimator rounds)
MODULAR = ("validation", "heldout", "validation_open_drawer", "validation_close_drawer",
           *(f"validation_{t}_r{r}" for t in ("pick_place", "open_drawer", "close_drawer") for r in (2, 4)),
           "validation_close_drawer_demos_r2")  # the last: rounds rolled out with the demos-only state policy
# docs/results/<name>/: runs of dt-gym exp modular-eval (the shipped checkpoint held out; CloseDrawer's own state
# policy on validation, OpenDrawer's tried and dropped, and its pre-registered check)
MODULAR_EVALS = ("modular_shipped", "modular_policy/validation_close_drawer_demos",
                 "modular_policy/validation_open_drawer_demos", "modular_shipped_2",
                 "modular_policy/validation_close_drawer_demos_r2_export", "modular_shipped_3", "modular_shipped_4",
                 "modular_shipped_5", "reference_refine/modular_same_seeds")
PROBES = ("first_frames_400", "first_frames_1600_pick_place")  # docs/results/perception_probe/<name>/
TASKS = ("ArxLift-PickPlace-v0", "ArxLift-OpenDrawer-v0", "ArxLift-CloseDrawer-v0")
RATE = re.compile(r"(\d+(?:\.\d+)?)% \[(\d+(?:\.\d+)?), (\d+(?:\.\d+)?)\] \((\d+)/(\d+)\)")


def _generated(root: Path) -> dict[Path, str]:
    """Committed generated table -> what its committed data regenerate."""
    out = {}
    res = root / "docs" / "results"
    for d in ABLATIONS:
        data = json.loads((res / d / "ablation.json").read_text())
        out[res / d / "ablation.md"] = ablation_markdown(data["results"], data.get("tasks"))
    for d in SWEEPS:
        out[res / "refiner_sweep" / d / "sweep.md"] = sweep_markdown(
            json.loads((res / "refiner_sweep" / d / "cells.json").read_text()))
    for d in REFERENCE_SWEEPS:  # refiner sweeps kept in a cell store (cells/ + store.json)
        from dt_gym.experiments.cell_store import CellStore
        from dt_gym.experiments.refiner_sweep import cells_from_store

        store = CellStore(res / d, json.loads((res / d / "store.json").read_text())["settings"])
        out[res / d / "sweep.md"] = sweep_markdown(cells_from_store(store))
    out[res / "reference_offline" / "reference_offline.md"] = tables_from_data(
        json.loads((res / "reference_offline" / "reference_offline.json").read_text()))[2]
    for d, _ in DAGGER:
        data = json.loads((res / "dagger_open_drawer" / d / "results.json").read_text())
        out[res / "dagger_open_drawer" / d / "results.md"] = ablation_markdown(data["results"])
    demo = json.loads((res / "demo" / "results.json").read_text())
    out[res / "demo" / "results.md"] = ablation_markdown(demo["results"])
    from dt_gym.experiments.policy_confirm import analyse_policies, read_episodes, read_policy_plan

    for name in ("dagger_traj_policy", "dagger_cd_demos"):  # the registered policy runs
        plan = read_policy_plan(root / "docs" / "preregistration" / f"{name}.md")
        out[res / name / "confirm_policies.md"] = analyse_policies(plan, read_episodes(res / name))[1]
    for d in ("labels_open_drawer/val_full", "labels_open_drawer/val_t0", "labels_pick_place/val_t0"):
        # counterfactual labels: the headroom tables from every decision's outcomes
        out[res / d / "headroom.md"] = _headroom_table((res / d / "decisions.json").read_text())
    verifier = json.loads((res / "verifier_open_drawer" / "verifier_offline.json").read_text())
    out[res / "verifier_open_drawer" / "verifier_offline.md"] = tables_from_data(verifier)[2]
    ceiling = json.loads((res / "state_ceiling" / "state_ceiling.json").read_text())
    out[res / "state_ceiling" / "state_ceiling.md"] = state_ceiling_tables(ceiling["cells"])[0]
    for d in PROBES:
        probe = json.loads((res / "perception_probe" / d / "perception_probe.json").read_text())
        out[res / "perception_probe" / d / "perception_probe.md"] = probe_table(probe["cells"])
    held = json.loads((res / "modular_policy" / "heldout" / "state_ceiling.json").read_text())  # its image arm
    out[res / "modular_policy" / "heldout" / "state_ceiling.md"] = state_ceiling_tables(held["cells"])[0]
    for d in MODULAR:  # the modular policy, paired with the baselines of the state-ceiling output it names
        modular = json.loads((res / "modular_policy" / d / "modular_policy.json").read_text())
        seeds = {e["seed"] for c in modular["cells"] if c["kind"] == "eval" for e in c["per_episode"]}
        base = json.loads((root / modular["settings"]["baseline"]).read_text())["cells"]
        baselines = [{**b, "per_episode": [e for e in b["per_episode"] if e["seed"] in seeds]} for b in base]
        out[res / "modular_policy" / d / "modular_policy.md"] = modular_table(
            modular["cells"], baselines, modular["settings"]["task"], modular["settings"].get("estimator_rounds", 0))
    for d in MODULAR_EVALS:
        out[res / d / "modular_eval.md"] = modular_eval_tables(json.loads((res / d / "modular_eval.json").read_text(
        ))["cells"])[0]

    out[res / "modular_policy" / "curve" / "modular_curve.md"] = curve_table(
        collect_runs(res / "modular_policy", 300_000, 100, root))[0]
    for path in sorted((res / "pixel_modular").glob("*/*/pixel_modular.json")):  # dt-gym exp pixel-modular runs
        out[path.with_suffix(".md")] = pixel_modular_table(json.loads(path.read_text())["cells"])[0]
    # pre-registered runs: the analysis of every committed cell, under the plan
    for name in CONFIRMED + SECONDARY + REFERENCE_SECONDARY:
        out[res / f"confirm_{name}" / "confirm.md"] = _confirmed_table(root, name)
    for d in ("approach", "contact", "dart", "fridge_approach", "fridge_contact", "fridge_dart",
              "fridge_first/approach", "fridge_first/contact"):  # dt-gym exp relabel-check, Fetch (dart: noisy states)
        report = json.loads((res / "relabel_check_fetch" / d / "relabel_check.json").read_text())
        out[res / "relabel_check_fetch" / d / "relabel_check.md"] = relabel_table(report)
    for d in EXPERTS:
        data = json.loads((res / "experts" / d / "expert_success.json").read_text())
        md = res / "experts" / d / "expert_success.md"
        # the file's first line is its provenance (seeds, machine, wall time); the table follows
        out[md] = md.read_text().split("\n\n", 1)[0] + "\n\n" + success_table(
            [EpisodeResult(**e) for e in data["episodes"]])
    return out


def _secondary_holm(root: Path, family: tuple[str, ...] = SECONDARY) -> dict[str, float]:
    """Holm over the ``family`` runs' single comparisons (the family their plans declare), from the cells."""
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.experiments.preregistered import analyse, holm, read_preregistration
    from dt_gym.experiments.refiner_sweep import cells_from_store

    ps = {}
    for name in family:
        plan = read_preregistration(root / "docs" / "preregistration" / f"{name}.md")
        d = root / "docs" / "results" / f"confirm_{name}"
        store = CellStore(d, json.loads((d / "store.json").read_text())["settings"])
        (cmp,) = analyse(plan, cells_from_store(store, seeds=plan.seed_list))[0]["comparisons"].values()
        ps[name] = cmp["p"]
    return holm(ps)


def _confirmed_table(root: Path, name: str) -> str:
    """The confirmatory table ``dt-gym exp confirm --analyse-only`` writes, from the committed plan and cells."""
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.experiments.preregistered import analyse, read_preregistration
    from dt_gym.experiments.refiner_sweep import cells_from_store

    plan = read_preregistration(root / "docs" / "preregistration" / f"{name}.md")
    d = root / "docs" / "results" / f"confirm_{name}"
    store = CellStore(d, json.loads((d / "store.json").read_text())["settings"])
    return analyse(plan, cells_from_store(store, seeds=plan.seed_list))[1]


@functools.lru_cache(maxsize=8)
def _headroom_table(decisions_json: str) -> str:
    """The headroom table of a decisions.json's text (cached: its permutation test takes seconds, and the
    hand-edit tests check copies of the same files)."""
    from dt_gym.experiments.candidate_labels import headroom_table

    return headroom_table(json.loads(decisions_json)["decisions"])[1]


def _pct(k: int, n: int) -> str:
    return f"{round(100 * k / n)}%"


def _wilson(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"[{100 * lo:.1f}, {100 * hi:.1f}]"


def _p(a: dict, b: dict) -> float:
    x, y = paired_by_seed(a, b)
    return mcnemar_exact(x, y)


def _fmt_p(p: float) -> str:
    """The README's p format: < 0.001, three decimals below 0.1, two above, 1.0."""
    if p < 0.001:
        return "p < 0.001"
    if p >= 0.995:
        return "p = 1.0"
    return f"p = {p:.3f}" if p < 0.1 else f"p = {p:.2f}"


def headline_rows(root: Path) -> list[str]:
    """The README's "Results at a glance" rows that rest on per-episode data, rebuilt from it."""
    res = root / "docs" / "results"
    abl = {(r["env_id"].split("/")[-1], r["variant"]): r
           for r in json.loads((res / "ablation_arx" / "ablation.json").read_text())["results"]}
    experts = json.loads((res / "experts" / "heldout" / "expert_success.json").read_text())["episodes"]
    cells = []
    for t in TASKS:
        eps = [e for e in experts if e["env_id"].endswith(t) and 100_000 <= e["seed"] < 100_100]
        k = sum(e["success"] for e in eps)
        cells.append(f"{_pct(k, len(eps))} {_wilson(k, len(eps))}")
    rows = [line for name in CONFIRMED for line in _confirmed_table(root, name).splitlines()
            if line.startswith("| ") and RATE.search(line)]  # the headline: each pre-registered arm's row
    rows.append(f"| scripted expert ({len(eps)}) | " + " | ".join(cells) + " |")
    for label, variant, with_p in (("action-only policy, unrefined (100)", "action_only", False),
                                   ("trajectory-guided policy, unrefined (100)", "traj", False),
                                   ("+ dt_gym's default refiner (100; paired McNemar p vs unrefined)", "dt", True),
                                   ("+ the paper's refiner (100)", "dt_paper", True),
                                   ("control: a random one of the default's 8 candidates (100)", "random", False)):
        cells = []
        for t in TASKS:
            r = abl[(t, variant)]
            cell = f"{_pct(r['successes'], r['episodes'])} {_wilson(r['successes'], r['episodes'])}"
            if with_p:
                cell += f", {_fmt_p(_p(r, abl[(t, 'traj')]))}"
            cells.append(cell)
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    sweep = {(c["env_id"].split("/")[-1], c["config"]): c for c in merge_cells(
        json.loads((res / "refiner_sweep" / "heldout" / "cells.json").read_text()))}
    cells = []
    for t in TASKS:
        base, ref = sweep[(t, "unrefined")], sweep[(t, "policy8_consensus_bf16")]
        cells.append(f"{_pct(base['successes'], base['episodes'])} -> {_pct(ref['successes'], ref['episodes'])}, "
                     f"{_fmt_p(_p(ref, base))}")
    rows.append("| the first release's policy, unrefined -> + the default refiner (100) | " + " | ".join(cells) + " |")
    return rows


def _eval_episodes(directory: Path) -> dict[int, dict]:
    """The episodes of a ``dt-gym eval`` output directory's cells, by seed."""
    eps = [json.loads(p.read_text())["episode"] for p in sorted((directory / "cells").glob("*.json"))]
    return {e["seed"]: e for e in eps}


def dagger_rows(root: Path) -> list[str]:
    """docs/results.md's DAgger table: each round's policy against the shipped one, paired by seed."""
    from dt_gym.evaluation.stats import format_rate

    res = root / "docs" / "results" / "dagger_open_drawer"
    base = _eval_episodes(res / DAGGER[0][0])
    seeds = sorted(base)
    rows = []
    for d, label in DAGGER:
        eps = _eval_episodes(res / d)
        a, b = [eps[s]["success"] for s in seeds], [base[s]["success"] for s in seeds]
        wins, losses = sum(x and not y for x, y in zip(a, b)), sum(y and not x for x, y in zip(a, b))
        paired = "- | -" if d == DAGGER[0][0] else f"+{wins} / -{losses} | {mcnemar_exact(a, b):.3f}"
        modes = [sum(eps[s]["failure"] == m for s in seeds) for m in ("missed handle", "partial pull",
                                                                        "released early")]
        rows.append(f"| {label} | {format_rate(sum(a), len(a))} | {paired} | " + " | ".join(map(str, modes)) + " |")
    return rows


def _strip_bold(line: str) -> str:
    return line.replace("**", "")


def check_results(root: Path) -> list[str]:
    """Every disagreement between the committed tables, README and docs/results.md and the committed data."""
    problems = []
    generated = _generated(root)
    for path, table in generated.items():
        if path.read_text().strip() != table.strip():
            problems.append(f"{path.relative_to(root)} is not what its data generate")
    readme = (root / "README.md").read_text()
    glance = [_strip_bold(line) for line in readme.split("## Results at a glance", 1)[1].split("\n\n* ", 1)[0]
              .splitlines() if line.startswith("|")]
    for row in headline_rows(root):
        if row not in glance:
            problems.append(f"README 'Results at a glance' lacks the data's row: {row}")
    results_md = (root / "docs" / "results.md").read_text()
    for row in dagger_rows(root):
        if row not in results_md.splitlines():
            problems.append(f"docs/results.md lacks the DAgger data's row: {row}")
    verifier_md = (root / "docs" / "results" / "verifier_open_drawer" / "verifier_offline.md").read_text()
    section = results_md.split("## A same-state verifier (offline)", 1)[-1].split("\n## ", 1)[0]
    for line in (x for x in section.splitlines() if x.startswith("| ") and not x.startswith("| scorer")):
        if line not in verifier_md.splitlines():
            problems.append(f"docs/results.md verifier row is not in verifier_offline.md: {line[:100]}")
    section = results_md.split("### The secondary tasks: PickPlace and CloseDrawer", 1)[-1].split("\n## ", 1)[0]
    secondary = "\n".join(generated[root / "docs" / "results" / f"confirm_{n}" / "confirm.md"] for n in SECONDARY)
    rows = [x for x in section.splitlines() if x.startswith(("| unrefined |", "| policy16_consensus_first1 |"))]
    if len(rows) != 2 * len(SECONDARY) or any(r not in secondary.splitlines() for r in rows):
        problems.append("docs/results.md's secondary-task rows are not the confirm tables' rows")
    family = _secondary_holm(root)
    hi = max(family.values())
    if f"Holm over the two tasks gives p = {'1.0' if hi == 1 else f'{hi:.2g}'}" not in " ".join(section.split()):
        problems.append(f"docs/results.md: the secondary tasks' Holm p-values are {family}")
    section = results_md.split("## Vision or data: a state-only ceiling", 1)[-1].split("\n## ", 1)[0]
    ceiling_tables = "\n".join([generated[root / "docs" / "results" / "state_ceiling" / "state_ceiling.md"]] + [
        generated[root / "docs" / "results" / "modular_policy" / d / "modular_policy.md"] for d in MODULAR] + [
        generated[root / "docs" / "results" / "perception_probe" / d / "perception_probe.md"] for d in PROBES
    ] + [generated[root / "docs" / "results" / d / "modular_eval.md"] for d in MODULAR_EVALS]).splitlines()
    for line in (x for x in section.splitlines() if x.startswith(("| pick_place |", "| open_drawer |",
                                                                  "| close_drawer |"))):
        if line not in ceiling_tables:
            problems.append(f"docs/results.md state-ceiling row is in no generated table: {line[:100]}")
    problems += _same_policy_same_episodes(root)
    copied = [line for line in results_md.splitlines() if line.startswith(("| ArxLift-", "| dt_gym/"))]
    tables = "\n".join(generated.values())
    for line in copied:
        if line not in tables:
            problems.append(f"docs/results.md row is in no generated table: {line[:100]}")
    for name, text in (("README.md", readme), ("docs/results.md", results_md)):
        for m in RATE.finditer(text):
            pct, lo, hi, k, n = float(m[1]), float(m[2]), float(m[3]), int(m[4]), int(m[5])
            wl, wh = wilson_interval(k, n)
            if abs(pct - 100 * k / n) > 0.051 or abs(lo - 100 * wl) > 0.051 or abs(hi - 100 * wh) > 0.051:
                problems.append(f"{name}: '{m[0]}' is not self-consistent (k/n = {100 * k / n:.1f}%, Wilson "
                                f"[{100 * wl:.1f}, {100 * wh:.1f}])")
    return problems


def _same_policy_same_episodes(root: Path) -> list[str]:
    """The shipped policy, unrefined, on OpenDrawer seeds 300000..300099 ran in two studies (the DAgger baseline
    through ``dt-gym eval``, the state ceiling's image arm through ``evaluate_variant``): every episode must agree,
    since an episode depends only on its seed."""
    res = root / "docs" / "results"
    dagger = json.loads((res / "dagger_open_drawer" / "eval_shipped" / "results.json").read_text())["results"][0]
    cells = json.loads((res / "state_ceiling" / "state_ceiling.json").read_text())["cells"]
    image = next(c for c in cells if (c["arm"], c["task"]) == ("image_policy", "open_drawer")
                 and not c.get("position_noise_cm"))
    a = {e["seed"]: (e["success"], e["failure"]) for e in dagger["per_episode"]}
    b = {e["seed"]: (e["success"], e["failure"]) for e in image["per_episode"]}
    differ = sorted(s for s in a.keys() & b.keys() if a[s] != b[s])
    return [f"state_ceiling's image policy and dagger's shipped policy differ on OpenDrawer seeds {differ[:5]}"] \
        if differ or len(a.keys() & b.keys()) < 100 else []


def test_every_table_and_headline_number_is_what_the_committed_data_give():
    assert check_results(ROOT) == []


def test_a_hand_edited_number_fails_the_check(tmp_path):
    for rel in ("README.md", "docs"):
        src = ROOT / rel
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tmp_path / rel)
    readme = tmp_path / "README.md"
    text = readme.read_text()
    edited = text.replace("| 56% [46.2, 65.3] |", "| 58% [46.2, 65.3] |", 1)
    assert edited != text
    readme.write_text(edited)
    assert any("lacks the data's row" in p for p in check_results(tmp_path))
    readme.write_text(text)
    sweep = tmp_path / "docs" / "results" / "refiner_sweep" / "heldout" / "sweep.md"
    sweep.write_text(sweep.read_text().replace("(60/100)", "(61/100)"))
    problems = check_results(tmp_path)
    assert any("heldout/sweep.md is not what its data generate" in p for p in problems)
    results = tmp_path / "docs" / "results.md"
    results.write_text(results.read_text().replace("56.0% [46.2, 65.3] (56/100)", "56.0% [46.2, 65.3] (57/100)", 1))
    assert any("is not self-consistent" in p for p in check_results(tmp_path))


def test_a_confirmatory_episode_changed_after_the_run_fails_the_table_and_the_headline(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    cells = tmp_path / "docs" / "results" / f"confirm_{CONFIRMED[0]}" / "cells"
    path = next(p for p in sorted(cells.glob("*__unrefined__*.json")) if not json.loads(p.read_text())["success"])
    path.write_text(json.dumps({**json.loads(path.read_text()), "success": True}))
    problems = check_results(tmp_path)
    assert any(f"confirm_{CONFIRMED[0]}/confirm.md is not what its data generate" in p for p in problems)
    assert any("README 'Results at a glance' lacks the data's row: | unrefined |" in p for p in problems)
    dagger = tmp_path / "docs" / "results" / "dagger_open_drawer" / "eval_round_02" / "cells"
    path = next(p for p in sorted(dagger.glob("*.json")) if json.loads(p.read_text())["episode"]["success"])
    cell = json.loads(path.read_text())
    path.write_text(json.dumps({**cell, "episode": {**cell["episode"], "success": False}}))
    assert any("lacks the DAgger data's row: | DAgger round 2" in p for p in check_results(tmp_path))


def test_an_expert_table_or_row_that_drifted_from_its_episodes_fails(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    table = tmp_path / "docs" / "results" / "experts" / "fetch" / "expert_success.md"
    table.write_text(table.read_text().replace("(46/50) | 106.1", "(47/50) | 106.1"))
    assert any("fetch/expert_success.md is not what its data generate" in p for p in check_results(tmp_path))
    results = tmp_path / "docs" / "results.md"
    text = results.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| dt_gym/FetchSetTable-PickBowl"))
    results.write_text(text.replace(row, row.replace("| 113.8 |", "| 112.0 |")))
    assert any("docs/results.md row is in no generated table: | dt_gym/FetchSetTable-PickBowl" in p
               for p in check_results(tmp_path))


def test_the_results_index_is_what_the_result_directories_give(tmp_path):
    from dt_gym.experiments.results_index import episode_records, index_markdown

    res = ROOT / "docs" / "results"
    assert (res / "README.md").read_text() == index_markdown(res)  # rerun `dt-gym exp results-index` if not
    experts = episode_records(res / "experts")
    assert len(experts) == 300 + 270 + 300 + 300  # ARX 3 x 100, noise 3 x 3 x 30, held-out 3 x 100, Fetch 6 x 50
    shutil.copytree(res, tmp_path / "results")
    (tmp_path / "results" / "new_study").mkdir()
    with pytest.raises(ValueError, match=r"no STUDIES entry .*new_study"):
        index_markdown(tmp_path / "results")


def test_a_verifier_decision_changed_after_the_run_fails_its_table_and_the_copied_rows(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    path = tmp_path / "docs" / "results" / "verifier_open_drawer" / "verifier_offline.json"
    data = json.loads(path.read_text())
    k = data["picks"]["consensus"][0]
    data["decisions"][0]["outcomes"][k] = [1 - x for x in data["decisions"][0]["outcomes"][k]]  # flip one candidate
    path.write_text(json.dumps(data))
    problems = check_results(tmp_path)
    assert any("verifier_open_drawer/verifier_offline.md is not what its data generate" in p for p in problems)
    table = path.with_suffix(".md")
    table.write_text(tables_from_data(data)[2] + "\n")  # the table regenerated: the copy in results.md is now stale
    assert any("docs/results.md verifier row is not in verifier_offline.md: | consensus |" in p
               for p in check_results(tmp_path))


def test_a_state_ceiling_episode_changed_after_the_run_fails_its_table_and_the_cross_check(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    path = tmp_path / "docs" / "results" / "state_ceiling" / "state_ceiling.json"
    data = json.loads(path.read_text())
    image = next(c for c in data["cells"] if (c["arm"], c["task"]) == ("image_policy", "open_drawer"))
    image["per_episode"][0]["success"] = not image["per_episode"][0]["success"]
    path.write_text(json.dumps(data))
    problems = check_results(tmp_path)
    assert any("state_ceiling/state_ceiling.md is not what its data generate" in p for p in problems)
    assert any("differ on OpenDrawer seeds [300000]" in p for p in problems)


def test_a_fetch_relabel_episode_changed_after_the_run_fails_its_table_and_results_md(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    path = tmp_path / "docs" / "results" / "relabel_check_fetch" / "contact" / "relabel_check.json"
    data = json.loads(path.read_text())
    episode = data["recovery"]["dt_gym/FetchSetTable-CloseDrawer-v0"]["episodes_detail"][0]
    episode.update(success=False, failure="timeout")
    path.write_text(json.dumps(data))
    problems = check_results(tmp_path)
    assert any("contact/relabel_check.md is not what its data generate" in p for p in problems)
    (path.parent / "relabel_check.md").write_text(relabel_table(data))  # regenerated: results.md's copy is stale
    assert any("docs/results.md row is in no generated table: | dt_gym/FetchSetTable-CloseDrawer-v0" in p
               for p in check_results(tmp_path))


def test_the_fetch_dagger_rows_quote_the_paired_comparison_with_the_policy_before():
    """results.md's DAgger rows for the Fetch CloseDrawer state policy quote each round's paired comparison with the
    policy it started from (same seeds, exact McNemar), from the committed cells; each round's cells name the
    DAgger data it trained on and its state policy differs from the one before."""
    res = ROOT / "docs" / "results" / "pixel_modular" / "fetch_close_drawer"
    before = json.loads((res / "validation200_d1000_dart2000" / "pixel_modular.json").read_text())["cells"][0]
    text = (ROOT / "docs" / "results.md").read_text()
    for labels in ("path", "step"):
        run = json.loads((res / f"validation200_dagger_{labels}" / "pixel_modular.json").read_text())
        after = run["cells"][0]
        assert after["control_rounds"] == 1 and [d["labels"] for d in run["dagger"]] == [labels]
        assert after["models_sha256"]["state_policy"] != before["models_sha256"]["state_policy"]
        a, b = paired_by_seed(after, before)
        wins, losses = sum(x and not y for x, y in zip(a, b)), sum(y and not x for x, y in zip(a, b))
        quoted = f"+{wins} / -{losses} (McNemar p = {mcnemar_exact(a, b):.2g})"
        row = next(line for line in text.splitlines() if f"/validation200_dagger_{labels}/" in line)
        assert quoted in row, (quoted, row)


def _plan(name: str) -> dict:
    """The plan (first fenced json block) of docs/preregistration/<name>.md."""
    text = (ROOT / "docs" / "preregistration" / f"{name}.md").read_text()
    return json.loads(re.search(r"```json\n(.*?)\n```", text, re.S)[1])


def _assert_ran_registered_code(cell: dict, code_commit: str) -> None:
    """A pre-registered run's cell ran at a commit whose library code is the registered one, nothing uncommitted."""
    import subprocess

    assert not cell["code"].endswith("+dirty"), cell["code"]
    diff = subprocess.run(["git", "diff", "--quiet", code_commit, cell["code"], "--", "dt_gym", "envs", "wrappers"],
                          cwd=ROOT, capture_output=True)
    assert diff.returncode == 0, f"{cell['code']} runs other library code than {code_commit}"


def test_the_modular_preregistration_is_what_its_committed_run_did():
    plan = _plan("modular_pick_place")
    res = ROOT / "docs" / "results" / "modular_policy" / "heldout"
    run = json.loads((res / "modular_policy.json").read_text())
    image = next(c for c in json.loads((res / "state_ceiling.json").read_text())["cells"]
                 if c["arm"] == "image_policy")
    modular = next(c for c in run["cells"] if c["kind"] == "eval")
    lo, hi = plan["seeds"]
    seeds = list(range(lo, hi + 1))
    assert [e["seed"] for e in modular["per_episode"]] == seeds == [e["seed"] for e in image["per_episode"]]
    assert (run["settings"]["seed"], run["settings"]["episodes"]) == (lo, len(seeds))
    assert f"dt_gym/ArxLift-{run['settings']['task'].title().replace('_', '')}-v0" == plan["task"]
    assert plan["arms"] == ["image_policy", "modular"] and plan["test"] == "mcnemar_exact"
    # both arms ran at a commit whose library code is the registered one, with nothing uncommitted
    for cell in (modular, image):
        _assert_ran_registered_code(cell, plan["code_commit"])
    # the reported table's test is the registered one, on these cells
    a, b = paired_by_seed(modular, image)
    p = f"{mcnemar_exact(a, b):.3g}"
    assert any(f"| {p} |" in line for line in (res / "modular_policy.md").read_text().splitlines()
               if "modular:" in line)


def test_the_shipped_modular_preregistration_is_what_its_committed_run_did():
    """docs/preregistration/modular_shipped.md against its run (docs/results/modular_shipped/): the checkpoint that
    ran is the registered one and the one shipped now, every arm on every registered seed and task, at the
    registered library code with nothing uncommitted, and the reported p-values are the registered test's."""
    from dt_gym.assets import shipped_bundle
    from dt_gym.experiments.modular_eval import checkpoint_digests

    plan = _plan("modular_shipped")
    res = ROOT / "docs" / "results" / "modular_shipped"
    run = json.loads((res / "modular_eval.json").read_text())
    assert run["settings"]["checkpoint_sha256"] == plan["checkpoint_sha256"]
    # still shipped, except CloseDrawer's parts, which modular_shipped_3.md's registered run replaced
    shipped = checkpoint_digests(shipped_bundle("modular"))
    kept = {k: v for k, v in plan["checkpoint_sha256"].items() if "close_drawer" not in k and k != "modular.json"}
    assert kept and {k: shipped[k] for k in kept} == kept
    lo, hi = plan["seeds"]
    seeds = list(range(lo, hi + 1))
    assert (run["settings"]["seed"], run["settings"]["episodes"]) == (lo, len(seeds))
    cells = {(c["task"], c["arm"]): c for c in run["cells"]}
    assert set(cells) == {(t, a) for t in plan["tasks"] for a in plan["arms"]}
    assert plan["test"] == "mcnemar_exact" and plan["correction"] == "holm" and plan["baseline"] == "image_policy"
    for cell in cells.values():
        assert [e["seed"] for e in cell["per_episode"]] == seeds
        _assert_ran_registered_code(cell, plan["code_commit"])
    markdown, summary = modular_eval_tables(run["cells"])
    assert markdown == (res / "modular_eval.md").read_text().strip()
    for e in summary["arms"]:
        if e["arm"] == "modular":
            a, b = paired_by_seed(cells[(e["task"], "modular")], cells[(e["task"], "image_policy")])
            assert e["mcnemar_p"] == mcnemar_exact(a, b)


def test_the_close_drawer_state_policy_preregistration_is_what_its_committed_run_did():
    """docs/preregistration/modular_shipped_2.md against its run (docs/results/modular_shipped_2/): the swapped
    checkpoint that ran is the registered one, the compared one is the checkpoint modular_shipped.md registered and
    was shipped then (the swap made no difference, so it was not shipped), both arms on every registered seed at the
    registered code, and the table and the paired p-value are what the episodes give."""
    plan, previous = _plan("modular_shipped_2"), _plan("modular_shipped")
    assert plan["checkpoint_sha256"]["state_policy_close_drawer/model.safetensors"]  # the swap it registered
    _assert_close_drawer_swap_run(plan, previous, "modular_shipped_2")


def _assert_close_drawer_swap_run(plan: dict, previous: dict, results: str) -> dict:
    """A registered CloseDrawer checkpoint swap (docs/results/<results>/) against its plan: the candidate that ran is
    the registered one, the compared one ``previous``'s checkpoint, both arms on every registered seed at the
    registered code, the table and the paired p what the episodes give. Returns the modular-vs-compare pair."""
    res = ROOT / "docs" / "results" / results
    run = json.loads((res / "modular_eval.json").read_text())
    assert run["settings"]["checkpoint_sha256"] == plan["checkpoint_sha256"]
    assert run["settings"]["compare_sha256"] == previous["checkpoint_sha256"]
    lo, hi = plan["seeds"]
    seeds = list(range(lo, hi + 1))
    assert (run["settings"]["seed"], run["settings"]["episodes"]) == (lo, len(seeds))
    cells = {(c["task"], c["arm"]): c for c in run["cells"]}
    assert set(cells) == {(t, a) for t in plan["tasks"] for a in plan["arms"]}
    assert plan["test"] == "mcnemar_exact" and plan["baseline"] == "compare"
    for cell in cells.values():
        assert [e["seed"] for e in cell["per_episode"]] == seeds
        _assert_ran_registered_code(cell, plan["code_commit"])
    markdown, summary = modular_eval_tables(run["cells"])
    assert markdown == (res / "modular_eval.md").read_text().strip()
    (pair,) = summary["modular_vs_compare"]
    a, b = paired_by_seed(cells[("close_drawer", "modular")], cells[("close_drawer", "compare")])
    assert pair["mcnemar_p"] == mcnemar_exact(a, b) and pair["n"] == len(seeds)
    return pair


def test_the_close_drawer_estimator_refit_preregistration_is_what_its_committed_run_did():
    """docs/preregistration/modular_shipped_3.md against its run (docs/results/modular_shipped_3/): the candidate
    that ran is the registered one, the compared one the checkpoint modular_shipped.md registered, both arms on
    every registered seed at the registered code, the table and p what the episodes give; and the checkpoint
    shipped after it (the one the next registered run, modular_shipped_4, compared against) is the candidate
    exactly when H1 held (the registered decision rule), else the previous checkpoint."""
    plan, previous = _plan("modular_shipped_3"), _plan("modular_shipped")
    pair = _assert_close_drawer_swap_run(plan, previous, "modular_shipped_3")
    h1 = pair["mcnemar_p"] < plan["alpha"] and pair["wins"] > pair["losses"]
    after = json.loads((ROOT / "docs" / "results" / "modular_shipped_4" / "modular_eval.json").read_text())
    assert after["settings"]["compare_sha256"] == (plan["checkpoint_sha256"] if h1 else previous["checkpoint_sha256"])


def test_the_close_drawer_ensemble_preregistration_is_what_its_committed_run_did():
    """docs/preregistration/modular_shipped_4.md against its run (docs/results/modular_shipped_4/): the ensemble
    candidate that ran is the registered one, the compared one the checkpoint modular_shipped_3.md shipped, both arms
    on every registered seed at the registered code, the table and p what the episodes give; and the checkpoint shipped
    after it (the one modular_shipped_5 compared against) is the candidate exactly when H1 held, else the checkpoint
    it was compared with."""
    plan, previous = _plan("modular_shipped_4"), _plan("modular_shipped_3")
    assert plan["checkpoint_sha256"]["estimator_close_drawer_fit1/model.safetensors"]  # the ensemble it registered
    pair = _assert_close_drawer_swap_run(plan, previous, "modular_shipped_4")
    h1 = pair["mcnemar_p"] < plan["alpha"] and pair["wins"] > pair["losses"]
    # the checkpoint shipped after it is the one the next registered run (modular_shipped_5) compared against
    after = json.loads((ROOT / "docs" / "results" / "modular_shipped_5" / "modular_eval.json").read_text())
    assert after["settings"]["compare_sha256"] == (plan["checkpoint_sha256"] if h1 else previous["checkpoint_sha256"])


def test_the_close_drawer_demos_preregistration_is_what_its_committed_run_did():
    """docs/preregistration/modular_shipped_5.md against its run (docs/results/modular_shipped_5/): the candidate
    (the 480-demo state policy behind modular_shipped_4's two fits) that ran is the registered one, the compared one
    the checkpoint modular_shipped_3.md shipped, both arms on every registered seed at the registered code; H1
    (McNemar) and H2 (success > 0.98, one-sided binomial) with Holm are what the episodes give and what
    docs/results.md reports; and the wheel ships the candidate exactly when H1 held."""
    from dt_gym.assets import shipped_bundle
    from dt_gym.evaluation.stats import binomial_greater, format_rate
    from dt_gym.experiments.modular_eval import checkpoint_digests
    from dt_gym.experiments.preregistered import holm

    plan, previous, ensemble = _plan("modular_shipped_5"), _plan("modular_shipped_3"), _plan("modular_shipped_4")
    changed = {k for k in plan["checkpoint_sha256"] if plan["checkpoint_sha256"][k] != ensemble["checkpoint_sha256"][k]}
    assert changed == {"state_policy_close_drawer/model.safetensors"}  # modular_shipped_4's candidate, one file swapped
    pair = _assert_close_drawer_swap_run(plan, previous, "modular_shipped_5")
    run = json.loads((ROOT / "docs" / "results" / "modular_shipped_5" / "modular_eval.json").read_text())
    (cell,) = [c for c in run["cells"] if c["arm"] == "modular"]
    k, n = sum(e["success"] for e in cell["per_episode"]), len(cell["per_episode"])
    assert plan["goal_test"] == "binomial_greater" and plan["correction"] == "holm"
    p = {"H1": pair["mcnemar_p"], "H2": binomial_greater(k, n, plan["goals"]["close_drawer"])}
    adjusted = holm(p)
    h1 = adjusted["H1"] < plan["alpha"] and pair["wins"] > pair["losses"]
    h2 = adjusted["H2"] < plan["alpha"]
    text = " ".join((ROOT / "docs" / "results.md").read_text().split())
    assert (f"| H2: success > 98% (one-sided binomial) | {format_rate(k, n)} | {p['H2']:.2g} | "
            f"{adjusted['H2']:.2g} | {'holds' if h2 else 'does not hold'} |") in text
    assert (f"| H1: candidate vs shipped (McNemar) | +{pair['wins']} / -{pair['losses']} | {p['H1']:.2g} | "
            f"{adjusted['H1']:.2g} | {'holds' if h1 else 'does not hold'} |") in text
    shipped = checkpoint_digests(shipped_bundle("modular"))
    assert shipped == (plan["checkpoint_sha256"] if h1 else previous["checkpoint_sha256"])


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "docs" / "preregistration").glob(
    "pixel_modular_*.md")))
def test_a_camera_policy_preregistration_is_what_its_committed_run_did(name):
    """docs/preregistration/pixel_modular_*.md against its run (docs/results/pixel_modular/<plan's "env_dir",
    default pick_cube_ee>/<plan's "results", default heldout>/): the registered models ran (their digests), with the
    registered settings, every arm on every registered seed, at the registered library code with nothing
    uncommitted; the table and the reported one-sided binomial p against the goal are what the episodes give."""
    from dt_gym.evaluation.stats import binomial_greater

    plan = _plan(name)
    assert plan["name"] == name
    res = ROOT / "docs" / "results" / "pixel_modular" / plan.get("env_dir", "pick_cube_ee") / plan.get("results",
                                                                                                   "heldout")
    run = json.loads((res / "pixel_modular.json").read_text())
    assert run["settings"]["env_id"] == plan["env_id"]
    lo, hi = plan["seeds"]
    seeds = list(range(lo, hi + 1))
    assert (run["settings"]["seed"], run["settings"]["episodes"]) == (lo, len(seeds))
    assert run["settings"]["estimator_rounds"] == plan["estimator_rounds"]
    assert run["settings"].get("estimator_fits", 1) == plan.get("estimator_fits", 1)
    assert {k: run["settings"][k] for k in plan["settings"]} == plan["settings"]
    cells = {c["arm"]: c for c in run["cells"]}
    assert set(cells) == set(plan["arms"]) and plan["test"] == "binomial_greater"
    for arm, cell in cells.items():
        assert [e["seed"] for e in cell["per_episode"]] == seeds
        want = {k: v for k, v in plan["models_sha256"].items() if arm == "modular" or k == "state_policy"}
        assert cell["models_sha256"] == want, arm
        _assert_ran_registered_code(cell, plan["code_commit"])
    markdown, summary = pixel_modular_table(run["cells"])
    assert markdown == (res / "pixel_modular.md").read_text().strip()
    k = sum(e["success"] for e in cells["modular"]["per_episode"])
    p = binomial_greater(k, len(seeds), plan["null"])
    results = (ROOT / "docs" / "results.md").read_text()
    assert f"one-sided exact binomial p = {p:.2g} against {plan['null']:g}" in results


def test_the_camera_policy_rows_in_results_md_are_the_committed_cells():
    """docs/results.md's pixel-modular tables (Fetch, PickCube, ARX) quote every committed run's arms: each arm's
    success string (k/n [Wilson]) and its paired counts against the true-state arm, from the cells."""
    from dt_gym.evaluation.stats import cell_summary, format_rate

    section = (ROOT / "docs" / "results.md").read_text().split("## Fetch set-table scene", 1)[1]
    for path in sorted((ROOT / "docs" / "results" / "pixel_modular").glob("*/*/pixel_modular.json")):
        cells = {c["arm"]: c for c in json.loads(path.read_text())["cells"]}
        run = f"{path.parent.parent.name}/{path.parent.name}"
        row = next((line for line in section.splitlines()
                    if line.startswith("|") and f"/{run}/pixel_modular.md" in line), None)
        assert row is not None, f"no row for {run}"
        truth = cell_summary(cells["state_true"])
        if "modular" not in cells:  # a run of the state half alone: its row quotes the ceiling
            assert format_rate(truth["successes"], truth["n"]) in row, row
            continue
        e = cell_summary(cells["modular"], cells["state_true"])
        assert format_rate(e["successes"], e["n"]) in row and f"+{e['wins']} / -{e['losses']}" in row, row
        assert format_rate(truth["successes"], truth["n"]) in section


def test_the_second_pick_cube_check_quotes_the_paired_comparison_with_the_first_policy():
    """results.md's new-vs-first camera policy comparison on seeds 101000..101099 is what the two committed runs'
    episodes give (paired by seed, exact McNemar), and both runs share one state policy that played every seed
    alike."""
    res = ROOT / "docs" / "results" / "pixel_modular" / "pick_cube_ee"
    runs = {d: {c["arm"]: c for c in json.loads((res / d / "pixel_modular.json").read_text())["cells"]}
            for d in ("heldout_2", "heldout_2_previous")}
    new, old = runs["heldout_2"]["modular"], runs["heldout_2_previous"]["modular"]
    assert [e["seed"] for e in new["per_episode"]] == [e["seed"] for e in old["per_episode"]]
    a, b = paired_by_seed(new, old)
    wins, losses = sum(x and not y for x, y in zip(a, b)), sum(y and not x for x, y in zip(a, b))
    quoted = f"+{wins} / -{losses} (McNemar p = {mcnemar_exact(a, b):.2g})"
    assert quoted in (ROOT / "docs" / "results.md").read_text(), quoted
    truth = [runs[d]["state_true"] for d in runs]
    assert truth[0]["per_episode"] == truth[1]["per_episode"]
    assert truth[0]["models_sha256"] == truth[1]["models_sha256"]


def test_the_reference_preregistrations_are_what_their_committed_runs_did():
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.experiments.preregistered import read_preregistration
    from dt_gym.refine.presets import named_config

    for name in ("reference_refine", *REFERENCE_SECONDARY, "reference_refine_cost"):
        plan = read_preregistration(ROOT / "docs" / "preregistration" / f"{name}.md")
        d = ROOT / "docs" / "results" / f"confirm_{name}"
        cells = CellStore(d, json.loads((d / "store.json").read_text())["settings"]).records()
        # every arm on every registered seed, once, nothing else
        assert sorted((c["config"], c["seed"]) for c in cells) == sorted(
            (a, s) for a in plan.arms for s in plan.seed_list)
        for cell in cells:
            assert cell["env_id"] == plan.task and cell["refiner"] == named_config(cell["config"]).to_dict()
            _assert_ran_registered_code(cell, plan.code_commit)
    # the secondary family's Holm p-values, as docs/results.md quotes them
    family = _secondary_holm(ROOT, REFERENCE_SECONDARY)
    text = " ".join((ROOT / "docs" / "results.md").read_text().split())
    quoted = ", ".join(f"{p:.2g}" if p < 1 else "1.0" for p in family.values())
    assert f"Holm over the two secondary tasks: p = {quoted}" in text, family
