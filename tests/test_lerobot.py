"""LeRobot v3 datasets: a dataset written by LeRobot's own code (tests/data/lerobot_v3_tiny, made by
tests/data/make_lerobot_fixture.py with lerobot-dataset 0.4.4) read to the number, training from it, dt_gym's
writer and the round trip, and every bad input as one error naming the file and the field, with nothing written."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from dt_gym.cli import main  # noqa: E402
from dt_gym.data.episode import DataFormatError  # noqa: E402
from dt_gym.data.lerobot import LeRobotMapping, read_lerobot  # noqa: E402
from dt_gym.data.lerobot_writer import pick_codec, write_lerobot  # noqa: E402
from dt_gym.embodiment import ARX_LIFT  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "lerobot_v3_tiny"
sys.path.insert(0, str(FIXTURE.parent))
from make_lerobot_fixture import LENGTHS, TASKS, frame  # noqa: E402

MAPPING = LeRobotMapping(embodiment="arx_lift_analogue",
                         views={"head_rgb": "observation.images.head_rgb", "wrist_rgb": "observation.images.wrist_rgb"},
                         ee_pose="observation.ee_pose_base", base_pose="observation.base_pose")


def _mapping_file(tmp_path, **changes) -> Path:
    path = tmp_path / "mapping.json"
    path.write_text(json.dumps({**MAPPING.to_json(), **changes}))
    return path


def test_a_dataset_written_by_lerobot_reads_to_the_number():
    episodes = read_lerobot(FIXTURE, MAPPING)
    assert [e.num_steps for e in episodes] == [n - 1 for n in LENGTHS]  # L frames = L - 1 actions
    assert [e.instruction for e in episodes] == list(TASKS)
    worst, errs = 0, []
    for i, ep in enumerate(episodes):
        for t in range(LENGTHS[i]):
            f = frame(i, t)
            np.testing.assert_array_equal(ep.state[t], f["observation.state"])
            np.testing.assert_allclose(ep.ee_pose_base[t], f["observation.ee_pose_base"], atol=1e-7)
            np.testing.assert_allclose(ep.base_pose[t], f["observation.base_pose"], atol=1e-7)
            if t < LENGTHS[i] - 1:
                np.testing.assert_array_equal(ep.actions[t], f["action"])
            for view in ("head_rgb", "wrist_rgb"):
                err = np.abs(ep.images[view][t].astype(int) - f[f"observation.images.{view}"])
                worst, errs = max(worst, int(err.max())), [*errs, float(err.mean())]
    # H.264 at LeRobot's crf 30 on 16x16 frames: exact on flat areas, up to 12 of 255 at the sharp edge
    assert worst <= 12 and np.mean(errs) < 1.5
    assert not any(ep.meta["success_known"] for ep in episodes)  # the fixture records no success


def test_training_runs_from_a_lerobot_dataset(tmp_path, capsys):
    mapping = _mapping_file(tmp_path)
    out = tmp_path / "policy"
    code = main(["train-policy", "--data", f"lerobot:{FIXTURE}#{mapping}", "--out", str(out), "--steps", "2",
                 "--batch-size", "4", "--val-every", "2", "--val-fraction", "0"])
    assert code == 0 and (out / "model.safetensors").is_file()
    assert json.loads((out / "train_summary.json").read_text())["data"]["train_episodes"] == 3


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two real rendered ARX episodes (the expert, 64x64 views) in a dt_gym episode file."""
    path = tmp_path_factory.mktemp("demos") / "demos.h5"
    assert main(["collect", "--env", "dt_gym/ArxLift-CloseDrawer-v0", "--episodes", "2", "--out", str(path),
                 "--env-kwargs", '{"image_size": 64}']) == 0
    return path


def test_dt_gym_to_lerobot_to_dt_gym_keeps_the_episodes_and_the_training_batches(recorded, tmp_path):
    from dt_gym.data.hdf5 import open_episodes
    from dt_gym.training.datasets import load_training_data

    out = tmp_path / "lerobot"
    assert main(["export", "--to", "lerobot", str(out), str(recorded)]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["features"]["observation.images.head_rgb"]["info"]["video.codec"] == (
        "av1" if pick_codec() == "libsvtav1" else "h264")
    assert pq.ParquetFile(out / "data" / "chunk-000" / "file-000.parquet").metadata.num_row_groups == 2
    original, back = open_episodes(recorded), read_lerobot(out)
    for a, b in zip(original, back):
        for name in ("actions", "state", "success", "terminated", "truncated", "rewards"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_allclose(a.ee_pose_base, b.ee_pose_base, atol=1e-6)  # stored as float32
        np.testing.assert_allclose(a.base_pose, b.base_pose, atol=1e-6)
        assert (a.instruction, a.task) == (b.instruction, b.task)
        for v in a.images:
            err = np.abs(a.images[v].astype(int) - b.images[v])
            assert err.mean() < 2.0 and np.percentile(err, 99) <= 12, (v, err.mean(), err.max())
    h5, lr = (load_training_data([p], horizon=16, val_fraction=0.0) for p in (recorded, f"lerobot:{out}"))
    assert len(h5.train) == len(lr.train) and h5.embodiment == lr.embodiment
    for i in (0, len(h5.train) // 2, len(h5.train) - 1):
        x, y = h5.train[i], lr.train[i]
        for k in ("state", "actions", "valid"):
            np.testing.assert_array_equal(np.asarray(x[k]), np.asarray(y[k]), err_msg=k)
        np.testing.assert_allclose(np.asarray(x["trajectory"]), np.asarray(y["trajectory"]), atol=1e-5)
        assert np.abs(np.asarray(x["head_rgb"], int) - np.asarray(y["head_rgb"], int)).mean() < 2.0


def test_collect_can_write_lerobot_directly(tmp_path):
    out = tmp_path / "ds"
    assert main(["collect", "--env", "dt_gym/ArxLift-CloseDrawer-v0", "--episodes", "1", "--out", str(out),
                 "--format", "lerobot"]) == 0
    assert len(read_lerobot(out)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # the temporary episode file is gone


def _copy(tmp_path) -> Path:
    dest = tmp_path / "ds"
    shutil.copytree(FIXTURE, dest)
    return dest


def _edit_info(root, **changes):
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))


def test_bad_datasets_are_one_error_naming_file_and_field(tmp_path, capsys):
    ds = _copy(tmp_path)
    _edit_info(ds, codebase_version="v2.1")
    with pytest.raises(DataFormatError, match=r"info.json: codebase_version is 'v2.1'"):
        read_lerobot(ds, MAPPING)
    ds = _copy(tmp_path / "b")
    with pytest.raises(DataFormatError, match=r"info.json: feature 'observation.joints' \(state\) is not in"):
        read_lerobot(ds, LeRobotMapping(**{**MAPPING.to_json(), "state": "observation.joints"}))
    with pytest.raises(DataFormatError, match=r"'observation.base_pose' \(planar base pose\) has shape \(3,\)|base"):
        read_lerobot(ds, LeRobotMapping(**{**MAPPING.to_json(), "base_pose": "observation.state"}))
    with pytest.raises(DataFormatError, match=r"holonomic base, so the world model needs its planar base pose"):
        read_lerobot(ds, LeRobotMapping(**{**MAPPING.to_json(), "base_pose": "origin"}))
    _edit_info(ds, fps=20)
    with pytest.raises(DataFormatError, match=r"file-000.mp4: the video runs at 10 fps, .*info.json says fps = 20"):
        read_lerobot(ds, MAPPING)
    ds = _copy(tmp_path / "c")  # the episode index promises frames the video does not have
    ep_path = ds / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(ep_path)
    key = "videos/observation.images.head_rgb/from_timestamp"
    shifted = pa.array([v + 5.0 for v in table.column(key).to_pylist()], pa.float64())
    pq.write_table(table.set_column(table.schema.get_field_index(key), key, shifted), ep_path)
    with pytest.raises(DataFormatError, match=r"head_rgb/chunk-000/file-000.mp4: episode 0 needs 9 frames .* shorter"):
        read_lerobot(ds, MAPPING)
    # from the command line: one line, and no checkpoint directory is created
    out = tmp_path / "never"
    code = main(["train-policy", "--data", f"lerobot:{ds}#{_mapping_file(tmp_path)}", "--out", str(out),
                 "--steps", "2", "--batch-size", "4"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "shorter than the episode index says" in err[0]
    assert not out.exists()
    with pytest.raises(DataFormatError, match="no such mapping file"):
        read_lerobot(FIXTURE)  # LeRobot's own datasets carry no dt_gym mapping: give one
    bad_map = tmp_path / "bad.json"
    bad_map.write_text('{"embodiment": "arx_lift_analogue", "views": {}, "extra": 1}')
    with pytest.raises(DataFormatError, match="knows only"):
        read_lerobot(FIXTURE, bad_map)


def test_export_refuses_what_it_cannot_write_and_writes_nothing(tmp_path, recorded, capsys):
    out = tmp_path / "lerobot"
    out.mkdir()
    assert main(["export", "--to", "lerobot", str(out), str(recorded)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    missing = tmp_path / "none.h5"
    assert main(["export", "--to", "lerobot", str(tmp_path / "new"), str(missing)]) == 2
    assert not (tmp_path / "new").exists() and "none.h5" in capsys.readouterr().err
    with pytest.raises(DataFormatError, match="lacks the camera views"):
        from dt_gym.data.hdf5 import open_episodes

        ep = open_episodes(recorded)[0]
        ep.images.pop("wrist_rgb")
        write_lerobot([ep], tmp_path / "x", ARX_LIFT)
    assert not (tmp_path / "x").exists() and not list(tmp_path.glob(".x.*"))


class _NoisePolicy:
    """LeRobot's contract with noise= (a flow-matching policy): the chunk is the noise plus the state's mean."""

    class config:  # noqa: N801  (LeRobot policies expose their config as an attribute)
        chunk_size, max_action_dim = 4, 3

    def __init__(self):
        self.calls = 0

    def predict_action_chunk(self, batch, noise=None):
        self.calls += 1
        return 0.1 * noise + batch["observation.state"].mean(1)[:, None, None]


class _SamplingPolicy:
    """LeRobot's contract without noise= (ACT, Diffusion Policy sample internally)."""

    def __init__(self):
        self.calls, self.g = 0, __import__("torch").Generator().manual_seed(0)

    def predict_action_chunk(self, batch):
        import torch

        self.calls += 1
        return torch.rand((1, 4, 3), generator=self.g) * 0.1


def test_lerobot_sampler_draws_n_candidates_in_one_batched_call_where_the_policy_takes_noise():
    from dt_gym.wrappers import lerobot_batch, lerobot_sampler

    obs = {"head_rgb": np.full((8, 8, 3), 255, np.uint8), "state": np.full(5, 0.2, np.float32)}
    batch = lerobot_batch(obs, {"head_rgb": "observation.images.head"}, instruction="open")
    assert batch["observation.images.head"].shape == (1, 3, 8, 8) and float(batch["observation.images.head"].max()) == 1
    assert batch["task"] == ["open"]
    noisy = _NoisePolicy()
    sample = lerobot_sampler(noisy, preprocess=lambda o: lerobot_batch(o, {}, instruction="open"), seed=3)
    chunks = sample(obs, 6)
    assert chunks.shape == (6, 4, 3) and noisy.calls == 1  # one call for all six
    assert len({round(float(c[0, 0]), 5) for c in chunks}) == 6  # six noise draws, six chunks
    again = lerobot_sampler(_NoisePolicy(), preprocess=lambda o: lerobot_batch(o, {}), seed=3)(obs, 6)
    np.testing.assert_array_equal(chunks, again)  # seeded: repeatable
    plain = _SamplingPolicy()
    out = lerobot_sampler(plain, preprocess=lambda o: lerobot_batch(o, {}))(obs, 5)
    assert out.shape == (5, 4, 3) and plain.calls == 5
    with pytest.raises(TypeError, match="predict_action_chunk"):
        lerobot_sampler(object(), preprocess=lambda o: o)
