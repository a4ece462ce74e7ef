"""label_spread: the share of training windows whose targets lie far outside a policy's action normalization,
on constructed episode files where the answer is known; the warning a DAgger round prints past the limit."""

import json

import numpy as np
import pytest

from dt_gym.data import Episode
from dt_gym.data.hdf5 import EpisodeWriter
from dt_gym.data.label_spread import label_spread, spread_warning
from dt_gym.data.labels import EpisodeLabels
from dt_gym.embodiment import ARX_LIFT
from dt_gym.geometry import quat_normalize

A, H = ARX_LIFT.action_dim, 4
STATS = {"mean": [0.0] * A, "std": [0.1] * A}  # 6 standard deviations = 0.6 normalized units


def _episode(T: int, actions: np.ndarray, chunks: list | None, seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    ep = Episode(state=rng.normal(size=(T + 1, 25)).astype(np.float32), actions=actions.astype(np.float32),
                 ee_pose_base=np.concatenate([rng.normal(size=(T + 1, 3)), quat_normalize(rng.normal(size=(T + 1, 4)))],
                                             1),
                 base_pose=rng.normal(size=(T + 1, 3)), success=np.zeros(T, bool), instruction="open the drawer",
                 task="open_drawer", meta={"source": "dagger" if chunks else "expert"})
    if chunks is not None:
        ee = np.concatenate([np.zeros((H, 3)), np.tile([1.0, 0, 0, 0], (H, 1))], 1)
        ep.labels = EpisodeLabels.from_chunks([None if c is None else (c.astype(np.float32), ee, np.zeros((H, 3)))
                                               for c in chunks], H, A)
    return ep.validate()


def _write(path, episodes):
    with EpisodeWriter(path, {"env_id": "dt_gym/ArxLift-OpenDrawer-v0"}, ARX_LIFT.to_json()) as w:
        for ep in episodes:
            w.add(ep)
    return path


def test_the_share_counts_labelled_windows_with_an_entry_past_the_threshold(tmp_path):
    small = np.full((H, A), 0.05)
    far = small.copy()
    far[3, 2] = -1.0  # one entry at 10 standard deviations, late in the chunk
    edge = small.copy()
    edge[0, 4] = 0.59  # 5.9 standard deviations: not past 6
    chunks = [far, small, None, edge, far, small]  # state 2 unlabelable: not a window
    labelled = _write(tmp_path / "l.h5", [_episode(6, np.zeros((6, A)), chunks)])
    s = label_spread([labelled], STATS, channel_names=ARX_LIFT.action_names)
    assert (s["windows"], s["beyond"], s["share"]) == (5, 2, 0.4)
    z = s["mean_abs_z"]
    # 5 windows x 4 valid steps: wz has two entries at 10 sd, dq1 one at 5.9; every other entry is 0.5 sd
    assert z["wz"] == pytest.approx((2 * 10 + 18 * 0.5) / 20) and z["dq1"] == pytest.approx((5.9 + 19 * 0.5) / 20)
    assert spread_warning(s, "round 1") is None  # 40% is under the 50% limit
    # an unlabelled demonstration contributes its executed actions, one step per window
    acts = np.full((4, A), 0.05)
    acts[1, 0] = 0.9
    demo = _write(tmp_path / "d.h5", [_episode(4, acts, None, seed=1)])
    both = label_spread([labelled, demo], STATS, channel_names=ARX_LIFT.action_names)
    assert (both["windows"], both["beyond"]) == (9, 3)
    assert label_spread([demo], STATS, threshold_sd=10.0)["beyond"] == 0
    # past the limit: one line naming the share and the worst channel
    worst = _write(tmp_path / "w.h5", [_episode(3, np.zeros((3, A)), [far, far, small])])
    line = spread_warning(label_spread([worst], STATS, channel_names=ARX_LIFT.action_names), "round 1")
    assert line.startswith("round 1: 67% of 3 windows") and "wz 2.08" in line and "--beta0 0.5" in line


def test_bad_statistics_are_refused_by_name(tmp_path):
    path = _write(tmp_path / "l.h5", [_episode(2, np.zeros((2, A)), [np.zeros((H, A))] * 2)])
    with pytest.raises(ValueError, match="std must be finite and > 0"):
        label_spread([path], {"mean": [0.0] * A, "std": [0.0] * A})
    with pytest.raises(ValueError, match="mean"):
        label_spread([path], {"mean": [0.0] * (A - 1), "std": [0.1] * A})
    with pytest.raises(ValueError, match="has 11 action channels, the normalization 10"):
        label_spread([path], {"mean": [0.0] * 10, "std": [0.1] * 10})
    with pytest.raises(ValueError, match="channel names"):
        label_spread([path], STATS, channel_names=["a"])


def test_the_experiment_writes_one_row_per_named_data_set(tmp_path):
    from tiny_models import tiny_policy_model

    from dt_gym.cli_args import UsageError
    from dt_gym.experiments.label_spread import main

    policy = tmp_path / "policy"
    tiny_policy_model().save_pretrained(policy)
    small = np.full((H, A), 0.05)
    path = _write(tmp_path / "l.h5", [_episode(2, np.zeros((2, A)), [small, small])])
    assert main(["--policy", str(policy), "--data", f"one={path}", f"two={path},{path}", "--out",
                 str(tmp_path / "out")]) == 0
    result = json.loads((tmp_path / "out" / "label_spread.json").read_text())
    assert [result["spread"][n]["windows"] for n in ("one", "two")] == [2, 4]
    rows = (tmp_path / "out" / "label_spread.md").read_text().splitlines()
    assert len(rows) == 4 and rows[2].startswith("| one | 2 |") and rows[3].startswith("| two | 4 |")
    with pytest.raises(UsageError, match="NAME=FILE"):
        main(["--policy", str(policy), "--data", str(path), "--out", str(tmp_path / "o2")])
    with pytest.raises(UsageError, match="given twice"):
        main(["--policy", str(policy), "--data", f"a={path}", f"a={path}", "--out", str(tmp_path / "o3")])
    with pytest.raises(UsageError, match="not a checkpoint directory"):
        main(["--policy", str(tmp_path), "--data", f"a={path}", "--out", str(tmp_path / "o4")])
