"""docs/results/modular_ensemble/: CloseDrawer's estimator as an ensemble of fits on validation seeds (`dt-gym exp
modular-eval`, `dt-gym exp modular-policy --estimator-fits`, exploratory): every run regenerates its tables, the
candidates are paired with the one committed shipped arm they name, every arm ran on the same validation seeds at
committed code, and docs/results.md quotes what the cells give."""

import json
from pathlib import Path

import numpy as np
import pytest

from dt_gym.evaluation.failures import count_failures, format_failures
from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts
from dt_gym.experiments.modular_eval import tables
from dt_gym.experiments.modular_policy import table as modular_table
from dt_gym.experiments.state_dagger import table as state_table

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "docs" / "results" / "modular_ensemble"
BASELINE = "validation_shipped_x5"  # the shipped checkpoint's arm ("compare") every candidate is paired with
# the table in docs/results.md, in its order: (row label, run directory, arm)
ROWS = (("shipped: 60 expert episodes + 2 rounds, one fit", BASELINE, "compare"),
        ("rebuilt: 60 + 2 rounds, ensemble of 5 (float32)", BASELINE, "modular"),
        ("400 + 2 rounds, one fit", "validation_e400_x1", "modular"),
        ("400 + 2 rounds, ensemble of 5 (float32)", "validation_e400_x5", "modular"),
        ("400 + 2 rounds, ensemble of 2 (float16)", "validation_e400_x2_float16", "modular"))
SEEDS = list(range(301_200, 302_200))
SECTION = "### CloseDrawer's estimator as an ensemble of fits"


def _run(name: str) -> dict:
    return json.loads((RES / name / "modular_eval.json").read_text())


def _cell(name: str, arm: str) -> dict:
    return next(c for c in _run(name)["cells"] if c["arm"] == arm)


def _section() -> str:
    text = (ROOT / "docs" / "results.md").read_text()
    start = text.index(SECTION)
    return text[start:text.index("\n## ", start)]


def _truth() -> dict:
    (cell,) = json.loads((RES / "state_true" / "state_dagger.json").read_text())["cells"]
    return {e["seed"]: e["success"] for e in cell["per_episode"]}


@pytest.mark.parametrize("name", sorted({r[1] for r in ROWS}))
def test_a_validation_run_regenerates_its_tables_on_validation_seeds_at_committed_code(name):
    run = _run(name)
    borrowed = run.get("compare_run")
    if name == BASELINE:
        assert borrowed is None and {c["arm"] for c in run["cells"]} == {"modular", "compare"}
    else:  # the shipped arm it is paired with is the baseline run's, unchanged
        assert borrowed["dir"] == f"docs/results/modular_ensemble/{BASELINE}"
        assert borrowed["compare_sha256"] == _run(BASELINE)["settings"]["compare_sha256"]
        assert borrowed["cells"] == [_cell(BASELINE, "compare")]
    markdown, _ = tables(run["cells"] + (borrowed["cells"] if borrowed else []))
    assert markdown == (RES / name / "modular_eval.md").read_text().strip()
    for cell in run["cells"]:
        assert [e["seed"] for e in cell["per_episode"]] == SEEDS  # validation: nothing here is a held-out claim
        assert not cell["code"].endswith("+dirty")
    # the shipped arm ran the checkpoint shipped then (modular_shipped_3's), which every candidate starts from
    shipped = json.loads((ROOT / "docs" / "results" / "modular_shipped_3" / "modular_eval.json").read_text())
    assert _run(BASELINE)["settings"]["compare_sha256"] == shipped["settings"]["checkpoint_sha256"]
    cand = run["settings"]["checkpoint_sha256"]
    assert {k: v for k, v in cand.items() if "estimator_close_drawer" not in k and k != "modular.json"} == {
        k: v for k, v in shipped["settings"]["checkpoint_sha256"].items() if "estimator_close_drawer" not in k
        and k != "modular.json"}


def test_the_true_state_runs_regenerate_and_share_the_seeds():
    for name in ("state_true", "state_true_execute4"):
        run = json.loads((RES / name / "state_dagger.json").read_text())
        assert state_table(run["cells"])[0] == (RES / name / "state_dagger.md").read_text().strip()
        (cell,) = run["cells"]
        assert [e["seed"] for e in cell["per_episode"]] == SEEDS and not cell["code"].endswith("+dirty")
    assert json.loads((RES / "state_true_execute4" / "state_dagger.json").read_text())["settings"]["execute"] == 4


def test_the_estimator_runs_regenerate_their_tables_and_hold_every_fit():
    for name, fits in (("estimators_60", 5), ("estimators_400", 5)):
        run = json.loads((RES / name / "modular_policy.json").read_text())
        assert [c.get("fit") for c in run["cells"] if c["kind"] == "estimator"] == list(range(fits))
        assert modular_table(run["cells"], [], "close_drawer", 2, fits) == (RES / name / "modular_policy.md"
                                                                            ).read_text().strip()
    assert json.loads((RES / "estimators_400" / "store.json").read_text())["settings"]["record_episodes"] == 400


def test_results_md_quotes_every_rows_numbers():
    section, truth = _section(), _truth()
    shipped = _cell(BASELINE, "compare")
    for label, name, arm in ROWS:
        c = _cell(name, arm)
        eps = c["per_episode"]
        fails = [e for e in eps if not e["success"]]
        vs = "-"
        if arm != "compare":
            a, b = paired_by_seed(c, shipped)
            w, l_ = paired_counts(a, b)
            vs = f"+{w} / -{l_} | {mcnemar_exact(a, b):.2g}"
        else:
            vs = "- | -"
        row = (f"| {label} | {format_rate(sum(e['success'] for e in eps), len(eps))} | {vs} | "
               f"{np.median([e['first_error_cm'] for e in eps]):.2f} | "
               f"{np.mean([e['mean_error_cm'] for e in eps]):.2f} | {sum(e['mean_error_cm'] > 10 for e in fails)} | "
               f"{sum(truth[e['seed']] for e in fails)} | {format_failures(count_failures(eps))} |")
        assert row in section, row
    k = sum(truth.values())
    assert format_rate(k, len(truth)) in section


def test_the_true_state_run_on_the_registered_seeds_is_descriptive_and_quoted():
    """docs/results/modular_shipped_4/state_true/: the state policy with the true drawer state on the registered
    run's seeds (run after its analysis, descriptive): it regenerates, covers exactly those seeds, and the counts
    docs/results.md gives (its rate, the failures of each arm it solves) are what the cells say."""
    res = ROOT / "docs" / "results" / "modular_shipped_4"
    run = json.loads((res / "state_true" / "state_dagger.json").read_text())
    assert state_table(run["cells"])[0] == (res / "state_true" / "state_dagger.md").read_text().strip()
    (cell,) = run["cells"]
    truth = {e["seed"]: e["success"] for e in cell["per_episode"]}
    registered = json.loads((res / "modular_eval.json").read_text())
    assert list(truth) == list(range(105_000, 107_000)) == [e["seed"] for e in registered["cells"][0]["per_episode"]]
    section = _section()
    assert f"closes {format_rate(sum(truth.values()), len(truth))}" in section
    arms = {c["arm"]: [e for e in c["per_episode"] if not e["success"]] for c in registered["cells"]}
    shipped, cand = (sum(truth[e["seed"]] for e in arms[a]) for a in ("compare", "modular"))
    assert (f"true state solves {shipped} of the shipped checkpoint's {len(arms['compare'])} failures but only "
            f"{cand} of the candidate's {len(arms['modular'])}") in " ".join(section.split())
