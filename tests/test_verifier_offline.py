"""The offline verifier study: the expert-distance reference, the split of training labels, the tables regenerated
from the committed data, and the whole experiment on real (tiny) label cells."""

import json

import numpy as np
import pytest

TASK = "dt_gym/ArxLift-OpenDrawer-v0"


class _IdentityNormalizer:
    def normalize(self, key, x):
        return x


def _reset_state(seed):
    import gymnasium as gym

    import dt_gym  # noqa: F401

    env = gym.make(TASK, obs_mode="state")
    obs, _ = env.unwrapped.reset(seed=seed)
    env.close()
    return np.asarray(obs["state"], np.float32)


def test_the_expert_reference_recreates_the_t0_state_and_scores_the_experts_own_chunk_highest():
    from dt_gym.evaluation.expert_distance import expert_distance_scores, expert_reference

    state = _reset_state(7)
    ref = expert_reference(TASK, 7, state, 16)
    assert ref["actions"].shape == (16, 11) and ref["trajectory"].shape == (16, 7)
    rng = np.random.default_rng(0)
    cand = rng.uniform(-1, 1, (4, 16, 11)).astype(np.float32)
    pred = np.tile(ref["trajectory"], (4, 1, 1)) + rng.normal(0, 0.05, (4, 16, 7)).astype(np.float32)
    cand[2], pred[2] = ref["actions"], ref["trajectory"]
    s = expert_distance_scores(cand, pred, ref, _IdentityNormalizer())
    assert int(np.argmax(s["expert_action"])) == 2 and int(np.argmax(s["expert_trajectory"])) == 2
    assert s["expert_action"][2] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="not the labelled decision's state"):
        expert_reference(TASK, 8, state, 16)


def test_the_selection_split_never_cuts_an_episode():
    from dt_gym.experiments.train_verifier import split_episodes

    data = {"episode": np.repeat(np.arange(10), 3), "x": np.arange(30)}
    fit, sel = split_episodes(data, 0.2, seed=1)
    assert len(np.unique(sel["episode"])) == 2 and len(np.unique(fit["episode"])) == 8
    assert not set(fit["episode"]) & set(sel["episode"])
    assert split_episodes({"episode": np.zeros(3, int), "x": np.arange(3)}, 0.2)[1] is None  # one episode: no split
    assert split_episodes(data, 0.0)[1] is None


def _data():
    # 3 decisions x 4 candidates x 2 continuations; candidate 3 always succeeds, 0 never
    o = np.array([[[0, 0], [1, 0], [0, 1], [1, 1]]] * 3)
    return {"decisions": [{"seed": s, "t": 0, "outcomes": o[i].tolist()} for i, s in enumerate((5, 6, 7))],
            "picks": {"proposal": [0, 0, 0], "consensus": [1, 2, 3], "best": [3, 3, 3]},
            "scores": {"best": [[0, 1, 1, 2]] * 3},
            "curve": [{"loss": "listwise", "fraction": 1.0, "train_episodes": 9, "picks": [[3, 3, 0], [3, 3, 3]]}]}


def test_the_tables_are_recomputed_from_the_picks_and_outcomes_and_change_with_them():
    from dt_gym.experiments.verifier_offline import tables_from_data

    rows, curve, md = tables_from_data(_data())
    by = {r["scorer"]: r for r in rows}
    assert by["proposal"]["top1"] == 0.0 and by["best"]["top1"] == 1.0
    assert by["consensus"]["top1"] == pytest.approx((0.5 + 0.5 + 1.0) / 3)
    assert by["random candidate"]["top1"] == pytest.approx((0.5 + 0.5 + 1.0) / 3)  # candidates 1..3
    # pairs differing by >= 0.5, per decision: (3,0) (3,1) (3,2) (1,0) (2,0)
    assert by["best"]["pairwise_accuracy"] == 1.0 and by["best"]["pairs"] == 3 * 5
    assert by["best"]["vs_consensus"][0] == pytest.approx(1 - by["consensus"]["top1"])
    assert curve[0]["top1_min"] == pytest.approx(2 / 3) and curve[0]["top1_max"] == 1.0
    assert "| best | 100.0% |" in md
    from dt_gym.experiments.verifier_offline import rank_agreement

    a = np.array([[0.0, 1, 2, 3], [3, 1, 2, 0]])
    assert rank_agreement(a, a) == pytest.approx(1.0) and rank_agreement(a, -a) == pytest.approx(-1.0)
    assert rank_agreement(a, np.ones_like(a)) == 0.0  # a decision without a ranking agrees with nothing
    with_expert = _data()
    with_expert["scores"]["expert_trajectory"] = [[0, 1, 2, 3]] * 3
    assert "| best | 100.0% | nan% | +33.3 [+0.0, +50.0] | 1.000 (15) | 0.95 |" in tables_from_data(with_expert)[2]
    flipped = _data()
    flipped["picks"]["best"][0] = 0
    assert "| best | 66.7% |" in tables_from_data(flipped)[2]


def test_verifier_offline_runs_on_real_label_cells_and_resumes(tmp_path):
    from dt_gym.experiments.candidate_labels import LabelSpec, run_labels
    from dt_gym.experiments.verifier_offline import main, tables_from_data

    spec = LabelSpec(task=TASK, decisions=(0,), num_candidates=3, continuations=2, max_steps=8)
    run_labels(spec, [400000, 400001], tmp_path / "train", progress=False)
    run_labels(spec, [300000], tmp_path / "val", progress=False)
    from dt_gym.experiments.candidate_labels import decisions_record

    record = decisions_record(tmp_path / "val")  # the committable per-decision file label-candidates writes
    assert [d["seed"] for d in record["decisions"]] == [300000] and record["settings"]["num_candidates"] == 3
    assert np.asarray(record["decisions"][0]["outcomes"]).shape == (3, 2)
    argv = ["--labels", str(tmp_path / "train"), "--val-labels", str(tmp_path / "val"), "--out", str(tmp_path / "o"),
            "--fractions", "1", "--repeats", "1", "--losses", "listwise", "--steps", "5", "--threads", "1"]
    assert main(argv) == 0
    data = json.loads((tmp_path / "o" / "verifier_offline.json").read_text())
    assert [d["seed"] for d in data["decisions"]] == [300000] and data["train_episodes"] == 2
    names = set(data["picks"])
    assert {"proposal", "consensus", "value", "expert_action", "expert_trajectory",
            "verifier (listwise, 1-member ensemble)"} <= names
    combined = [n for n in names if n.startswith("consensus + ")]
    assert combined == [f"consensus + {data['w_verifier_matched']:.3g} x verifier (listwise)"]
    np.testing.assert_allclose(data["scores"][combined[0]], np.asarray(data["scores"]["consensus"]) + data[
        "w_verifier_matched"] * np.asarray(data["scores"]["verifier (listwise, 1-member ensemble)"]), atol=1e-5)
    assert (tmp_path / "o" / "verifier_offline.png").is_file()
    assert tables_from_data(data)[2] == (tmp_path / "o" / "verifier_offline.md").read_text().rstrip("\n")
    cells = sorted(p.name for p in (tmp_path / "o" / "cells").glob("*.json"))
    assert len(cells) == 2  # the baselines and one fit; a rerun adds none
    assert main(argv) == 0
    assert sorted(p.name for p in (tmp_path / "o" / "cells").glob("*.json")) == cells


def test_reference_labels_score_candidates_by_the_expert_chunk_and_train_a_verifier_on_that_ranking(tmp_path):
    from dt_gym.assets import shipped_bundle
    from dt_gym.evaluation.expert_distance import expert_distance_scores, expert_reference
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.experiments.reference_labels import main
    from dt_gym.experiments.train_verifier import VerifierTrainConfig, load_decisions, train_verifier
    from dt_gym.models.world_models import load_world_model

    argv = ["--episodes", "3", "--seed", "410000", "--candidates", "4", "--out", str(tmp_path / "ref")]
    assert main(argv) == 0
    store = CellStore(tmp_path / "ref", json.loads((tmp_path / "ref" / "store.json").read_text())["settings"])
    assert sorted(store.keys()) == ["410000", "410001", "410002"]
    a = store.arrays("410001")
    ref = expert_reference(TASK, 410001, a["state"][0], 16)  # the stored scores are the expert distance, recomputed
    np.testing.assert_array_equal(a["expert_actions"][0], ref["actions"])
    wm_dir = shipped_bundle() / "world_model"
    wm = load_world_model(wm_dir)
    s = expert_distance_scores(a["candidates"][0], a["predicted"][0], ref, wm.normalizer)
    np.testing.assert_allclose(a["ref_expert_trajectory"][0], s["expert_trajectory"], rtol=1e-5, atol=1e-7)
    assert store.get("410001")["picks"]["expert_trajectory"] == int(np.argmax(s["expert_trajectory"]))
    assert main(argv) == 0 and len(list((tmp_path / "ref" / "cells").glob("*.json"))) == 3  # resumed, not rerun
    d = load_decisions([tmp_path / "ref"], target="expert_trajectory", temperature=0.01)
    np.testing.assert_allclose(d["p_hat"].max(1), 1.0)  # exp((s - max s) / T): the closest candidate is 1
    with pytest.raises(ValueError, match="no outcomes"):
        load_decisions([tmp_path / "ref"])
    summary = train_verifier(wm_dir, [tmp_path / "ref"], tmp_path / "v",
                             config=VerifierTrainConfig(steps=5, width=16, members=1, target="expert_trajectory"),
                             progress=False)
    assert summary["train_config"]["target"] == "expert_trajectory" and summary["metrics"]["train"]["decisions"] == 3
