"""The offline reference study: its re-drawn t = 0 decisions are the labelled ones (checked through the stored
consensus scores, refused otherwise), and the committed table regenerates from the committed data."""

import json
from pathlib import Path

import numpy as np
import pytest

from dt_gym.experiments.verifier_offline import tables_from_data

pytestmark = pytest.mark.usefixtures("one_thread")

DIR = Path(__file__).resolve().parents[1] / "docs" / "results" / "reference_offline"
STUDY = Path(__file__).resolve().parents[1] / "docs" / "results" / "verifier_open_drawer" / "verifier_offline.json"


def _two_decisions(tmp_path) -> Path:
    study = json.loads(STUDY.read_text())
    keep = [0, 20]
    small = {**study, "decisions": [study["decisions"][i] for i in keep],
             "scores": {k: [v[i] for i in keep] for k, v in study["scores"].items()},
             "picks": {k: [v[i] for i in keep] for k, v in study["picks"].items()}}
    path = tmp_path / "decisions.json"
    path.write_text(json.dumps(small))
    return path


def test_the_redrawn_decisions_are_the_labelled_ones_and_score_as_committed(tmp_path):
    from dt_gym.experiments.reference_offline import main

    path = _two_decisions(tmp_path)
    assert main(["--decisions", str(path), "--out", str(tmp_path / "out"), "--threads", "1"]) == 0
    out = json.loads((tmp_path / "out" / "reference_offline.json").read_text())
    committed = json.loads((DIR / "reference_offline.json").read_text())
    assert out["max_consensus_error"] < 2e-6
    for name in ("reference_action", "reference_trajectory"):
        np.testing.assert_allclose(out["scores"][name], [committed["scores"][name][i] for i in (0, 20)], atol=2e-6)
    # candidates drawn at another precision are not the labelled ones: refused by name, nothing credited
    with pytest.raises(ValueError, match="not the labelled ones"):
        main(["--decisions", str(path), "--out", str(tmp_path / "bf16"), "--sample-precision", "bf16",
              "--threads", "1"])
    assert not (tmp_path / "bf16" / "reference_offline.json").exists()


def test_the_committed_reference_table_regenerates_from_its_data():
    data = json.loads((DIR / "reference_offline.json").read_text())
    rows, _, md = tables_from_data(data)
    assert md.strip() == (DIR / "reference_offline.md").read_text().strip()
    by = {r["scorer"]: r for r in rows}
    # what docs/results.md says: the modular policy's chunk as the reference captures >= 50% of the gap, more
    # than consensus (the default) and the trained verifiers, with no privileged state
    assert by["reference_action"]["gap_share"] >= 0.5 > by["consensus + 0.00914 x verifier (listwise)"]["gap_share"]
    assert by["reference_action"]["top1"] > by["consensus"]["top1"]
    assert round(100 * by["reference_action"]["top1"], 1) == 78.8 and round(100 * by["consensus"]["top1"], 1) == 68.3
    assert data["max_consensus_error"] < 2e-6 and len(data["decisions"]) == 63
