"""docs/results/close_drawer_demos/: CloseDrawer's state policy on more clean demos (`dt-gym exp state-ceiling
--demos N`, `dt-gym exp modular-eval --task-state-policy`, exploratory, validation seeds): every run regenerates its
tables on the validation seeds it names at committed code, the camera candidates are paired with the one committed
shipped arm and differ from the checkpoints they name only where the plan says, and docs/results.md quotes what the
cells give."""

import hashlib
import json
from pathlib import Path

import pytest

from dt_gym.evaluation.failures import count_failures, format_failures
from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts
from dt_gym.experiments.modular_eval import tables as modular_eval_tables
from dt_gym.experiments.state_ceiling import tables as state_ceiling_tables
from dt_gym.experiments.state_dagger import table as state_dagger_table

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "docs" / "results" / "close_drawer_demos"
ENSEMBLE = ROOT / "docs" / "results" / "modular_ensemble"
STATE_SEEDS = list(range(302_200, 303_200))  # the state policies with the true drawer state
CAMERA_SEEDS = list(range(301_200, 302_200))  # the camera candidates (modular_ensemble's validation seeds)
# demos per task -> the run directory (120: the shipped CloseDrawer state policy's recipe)
STATE_RUNS = {120: "state_true_120", 240: "state_true_240", 480: "state_true_480"}
# camera candidate -> the checkpoint it swapped CloseDrawer's state policy into
CAMERA_RUNS = {"validation_x1_d480": "shipped", "validation_x2h_d480": "validation_e400_x2_float16"}
SECTION = "### CloseDrawer's state policy on more demos"


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _state_cell(demos: int) -> dict:
    d = RES / STATE_RUNS[demos]
    name = "state_dagger" if demos == 120 else "state_ceiling"
    (cell,) = _json(d / f"{name}.json")["cells"]
    return cell


def _described(cell: dict) -> str:
    """``"k/n rate [Wilson], failures"`` of one cell's episodes, as the section's rows write it."""
    eps = cell["per_episode"]
    return f"{format_rate(sum(e['success'] for e in eps), len(eps))}, {format_failures(count_failures(eps))}"


def _section() -> str:
    text = (ROOT / "docs" / "results.md").read_text()
    start = text.index(SECTION)
    return " ".join(text[start:text.index("\n## ", start)].split())


def test_the_true_state_runs_regenerate_on_the_same_validation_seeds_at_committed_code():
    shipped = _json(RES / "state_true_120" / "state_dagger.json")
    assert state_dagger_table(shipped["cells"])[0] == (RES / "state_true_120" / "state_dagger.md").read_text().strip()
    meta = _json(ROOT / "dt_gym" / "assets" / "checkpoints" / "modular" / "modular.json")
    assert meta["task_state_policies"] == ["close_drawer"]
    # round 0 of state-dagger is the CloseDrawer state policy shipped when it ran (the ensemble study's shipped arm)
    assert shipped["settings"]["init_sha256"] == _json(ENSEMBLE / "validation_shipped_x5" / "modular_eval.json")[
        "settings"]["compare_sha256"]["state_policy_close_drawer/model.safetensors"]
    for demos, name in STATE_RUNS.items():
        cell = _state_cell(demos)
        assert [e["seed"] for e in cell["per_episode"]] == STATE_SEEDS and not cell["code"].endswith("+dirty")
        if demos == 120:
            continue
        run = _json(RES / name / "state_ceiling.json")
        assert state_ceiling_tables(run["cells"])[0] == (RES / name / "state_ceiling.md").read_text().strip()
        assert run["settings"]["demos"] == demos and run["settings"]["arms"] == ["state_demos"]
        assert {d["env_id"]: d["episodes"] for d in run["data"]} == {
            f"dt_gym/ArxLift-{t}-v0": demos for t in ("PickPlace", "OpenDrawer", "CloseDrawer")}


@pytest.mark.parametrize("name", sorted(CAMERA_RUNS))
def test_a_camera_candidate_regenerates_and_changes_only_closedrawers_state_policy(name):
    run = _json(RES / name / "modular_eval.json")
    baseline = _json(ENSEMBLE / "validation_shipped_x5" / "modular_eval.json")
    borrowed = run["compare_run"]
    assert borrowed["dir"] == "docs/results/modular_ensemble/validation_shipped_x5"
    assert borrowed["cells"] == [c for c in baseline["cells"] if c["arm"] == "compare"]
    markdown, _ = modular_eval_tables(run["cells"] + borrowed["cells"])
    assert markdown == (RES / name / "modular_eval.md").read_text().strip()
    (cell,) = run["cells"]
    assert [e["seed"] for e in cell["per_episode"]] == CAMERA_SEEDS and not cell["code"].endswith("+dirty")
    base = CAMERA_RUNS[name]
    expected = (baseline["settings"]["compare_sha256"] if base == "shipped" else
                _json(ENSEMBLE / base / "modular_eval.json")["settings"]["checkpoint_sha256"])
    assert run["settings"]["checkpoint_sha256"] == expected  # the estimators it ran are that checkpoint's
    # the swapped state policy is the 480-demo one, stored at float16 (as the export writes it)
    (digest,) = run["settings"]["task_state_policy_sha256"].values()
    assert run["settings"]["task_state_policy_sha256"] == {"close_drawer": digest}
    assert run["settings"]["task_state_policy_dtype"] == "float16"
    others = [_json(RES / n / "modular_eval.json")["settings"]["task_state_policy_sha256"] for n in CAMERA_RUNS]
    assert all(o == others[0] for o in others)


def test_results_md_quotes_every_rows_numbers():
    section = _section()
    shipped = _state_cell(120)
    for demos in STATE_RUNS:
        cell = _state_cell(demos)
        eps = cell["per_episode"]
        rate = format_rate(sum(e["success"] for e in eps), len(eps))
        if demos == 120:
            assert f"| {demos} | {rate} | - | - | {format_failures(count_failures(eps))} |" in section
            continue
        a, b = paired_by_seed(cell, shipped)
        w, l_ = paired_counts(a, b)
        fails = format_failures(count_failures(eps)) if not all(e["success"] for e in eps) else "-"
        assert f"| {demos} | {rate} | +{w} / -{l_} | {mcnemar_exact(a, b):.2g} | {fails} |" in section
    for name in CAMERA_RUNS:
        run = _json(RES / name / "modular_eval.json")
        (pair,) = run["summary"]["modular_vs_compare"]
        (cell,) = run["cells"]
        eps = cell["per_episode"]
        assert format_rate(sum(e["success"] for e in eps), len(eps)) in section
        assert f"+{pair['wins']} / -{pair['losses']}" in section


def test_the_registered_runs_estimate_errors_and_failures_are_quoted():
    """docs/results/modular_shipped_5/: the error medians and means the section gives for both arms, and the
    shipped arm's failures (the plan and its tests are in test_results_consistency.py)."""
    import numpy as np

    run = _json(ROOT / "docs" / "results" / "modular_shipped_5" / "modular_eval.json")
    cells = {c["arm"]: c["per_episode"] for c in run["cells"]}
    section = _section()
    first, mean = ({a: f"{f([e[k] for e in eps]):.2f}" for a, eps in cells.items()}
                   for f, k in ((np.median, "first_error_cm"), (np.mean, "mean_error_cm")))
    assert (f"median at the first replan {first['compare']} cm shipped against {first['modular']} cm, episode mean "
            f"{mean['compare']} against {mean['modular']} cm") in section
    shipped = count_failures(cells["compare"])
    assert (f"the shipped checkpoint failed {sum(shipped.values())} of them ({shipped['partial push']} partial pushes, "
            f"{shipped['no push']} pushes that never started)") in section


def test_the_shipped_estimators_failures_behind_the_480_demo_policy_are_perception():
    """The section says three of the five failures of the 480-demo policy behind the shipped (single-fit) estimator
    come with an episode-mean estimate error above 30 cm, and that the 240-demo policy's failures are new ones."""
    (cell,) = _json(RES / "validation_x1_d480" / "modular_eval.json")["cells"]
    fails = [e for e in cell["per_episode"] if not e["success"]]
    section = _section()
    words = {3: "three", 5: "five"}
    big = sum(e["mean_error_cm"] > 30 for e in fails)
    assert f"{words[big]} of its {words[len(fails)]} failures come with an episode-mean estimate error above 30 cm" \
        in section
    a, b = paired_by_seed(_state_cell(240), _state_cell(120))
    w, l_ = paired_counts(a, b)
    assert w == len(b) - sum(b)  # every failure of the 120-demo policy succeeds with 240 demos
    assert f"every one of the {w} failures succeeds and {l_} new ones appear" in section


def test_the_other_tasks_rows_are_their_cells():
    """other_tasks/: the 480-demo network and the shipped shared state policy on PickPlace and OpenDrawer with the
    true object state (validation, descriptive): the runs regenerate, share the seeds, the shared policy is the
    shipped one, and docs/results.md's rows are what the pairs give."""
    other = RES / "other_tasks"
    demos = _json(other / "state_demos_480" / "state_ceiling.json")
    assert state_ceiling_tables(demos["cells"])[0] == (other / "state_demos_480" / "state_ceiling.md").read_text(
    ).strip()
    cells = {c["task"]: c for c in demos["cells"]}
    assert cells["close_drawer"]["per_episode"] == _state_cell(480)["per_episode"]  # the same store as state_true_480
    shared = ROOT / "dt_gym" / "assets" / "checkpoints" / "modular" / "state_policy" / "model.safetensors"
    shared_sha256 = hashlib.sha256(shared.read_bytes()).hexdigest()
    section = _section()
    for task, name, label in (("open_drawer", "shipped_open_drawer", "OpenDrawer"),
                              ("pick_place", "shipped_pick_place", "PickPlace")):
        run = _json(other / name / "state_dagger.json")
        assert state_dagger_table(run["cells"])[0] == (other / name / "state_dagger.md").read_text().strip()
        assert run["settings"]["task"] == task
        assert run["settings"]["init_sha256"] == shared_sha256
        (shipped,) = run["cells"]
        for c in (cells[task], shipped):
            assert [e["seed"] for e in c["per_episode"]] == STATE_SEEDS and not c["code"].endswith("+dirty")
        a, b = paired_by_seed(cells[task], shipped)
        w, l_ = paired_counts(a, b)
        assert (f"| {label} | {_described(cells[task])} | {_described(shipped)} | +{w} / -{l_} | "
                f"{mcnemar_exact(a, b):.2g} |") in section
