"""docs/results/state_dagger/: the committed DAgger rounds of CloseDrawer's state policy (`dt-gym exp
state-dagger`, validation, exploratory) regenerate their tables, ran on validation seeds only from the state policy
shipped then (modular_shipped_3.md's), and docs/results.md quotes what they hold."""

import json
import re
from pathlib import Path

import pytest

from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.state_dagger import gap_table, table

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "docs" / "results" / "state_dagger"
RUNS = sorted(p.name for p in RES.iterdir() if (p / "state_dagger.json").is_file())
SECTION = "### DAgger for CloseDrawer's state policy (validation, exploratory: worse)"


def _run(name: str) -> dict:
    return json.loads((RES / name / "state_dagger.json").read_text())


def _section() -> str:
    text = (ROOT / "docs" / "results.md").read_text()
    start = text.index(SECTION)
    return text[start:text.index("\n## ", start)]


def test_the_committed_runs_are_there():
    assert {"close_drawer", "close_drawer_all_demos"} <= set(RUNS)


@pytest.mark.parametrize("name", RUNS)
def test_a_run_regenerates_its_tables_from_its_episodes(name):
    run = _run(name)
    markdown, rows = table(run["cells"])
    if run["rounds"]:
        markdown += "\n\n" + gap_table(run["rounds"])
    assert markdown == (RES / name / "state_dagger.md").read_text().strip()
    assert json.loads(json.dumps(rows)) == run["rows"]


@pytest.mark.parametrize("name", RUNS)
def test_a_run_starts_from_the_shipped_state_policy_on_validation_seeds_at_committed_code(name):
    run = _run(name)
    # the CloseDrawer state policy shipped when these ran: the one modular_shipped_3.md registered
    plan = (ROOT / "docs" / "preregistration" / "modular_shipped_3.md").read_text()
    digests = json.loads(re.search(r"```json\n(.*?)\n```", plan, re.S)[1])["checkpoint_sha256"]
    assert run["settings"]["init_sha256"] == digests["state_policy_close_drawer/model.safetensors"]
    seeds = list(range(run["settings"]["seed"], run["settings"]["seed"] + run["settings"]["episodes"]))
    assert seeds[0] >= 300_000 and len(seeds) == 1000  # validation: nothing here is a held-out claim
    for cell in run["cells"]:
        assert [e["seed"] for e in cell["per_episode"]] == seeds
        assert not cell["code"].endswith("+dirty")
    # every round after 0 trained on the demos plus its rollouts' windows
    for model, r in zip(run["models"], run["rounds"]):
        assert model["round"] == r["round"] and model["windows"] > r["windows"]


def test_results_md_quotes_every_runs_rates_and_gaps():
    section = _section()
    for name in RUNS:
        run = _run(name)
        for row in run["rows"]:
            assert format_rate(row["successes"], row["n"]) in section, (name, row["round"])
            if row["round"]:
                assert f"+{row['wins']} / -{row['losses']}" in section, name
        for r in run["rounds"]:
            assert f"{r['label_gap']:.3f}" in section and f"{r['demo_gap']:.3f}" in section, name
        assert f"results/state_dagger/{name}/" in section
