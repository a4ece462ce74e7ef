"""Distributed training through torchrun (2 processes, gloo on CPU) follows the single-process loss trend."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dt_gym.data.collect import collect_episodes

TORCHRUN = shutil.which("torchrun", path=str(Path(sys.executable).parent))


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    path = tmp_path_factory.mktemp("ddp") / "drawer.h5"
    collect_episodes("dt_gym/ArxLift-OpenDrawer-v0", 3, path, env_kwargs={"image_size": 32}, progress=False)
    return path


def _train(module, data, out, nproc, extra=()):
    args = ["--data", str(data), "--out", str(out), "--steps", "40", "--batch-size", "16", "--val-every", "20",
            "--lr", "1e-3", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if nproc == 1:
        cmd = [sys.executable, "-m", module, *args]
    else:
        cmd = [TORCHRUN, "--standalone", f"--nproc_per_node={nproc}", "-m", module, *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [json.loads(line) for line in (Path(out) / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
@pytest.mark.skipif(TORCHRUN is None, reason="torchrun not found next to the Python interpreter")
@pytest.mark.parametrize("module,extra", [("dt_gym.training.train_world_model", ()),
                                          ("dt_gym.training.train_policy", ())])
def test_torchrun_two_processes_matches_single_process_trend(episodes, tmp_path, module, extra):
    single = _train(module, episodes, tmp_path / "single", 1, extra)
    ddp = _train(module, episodes, tmp_path / "ddp", 2, extra)
    assert [r["step"] for r in ddp] == [r["step"] for r in single] == [20, 40]
    for run in (single, ddp):
        assert run[-1]["val_loss"] < run[0]["val_loss"] * 1.05 or run[-1]["train_loss"] < run[0]["train_loss"]
    # same global batch and schedule: the validation losses agree to within a modest factor
    ratio = ddp[-1]["val_loss"] / single[-1]["val_loss"]
    assert 0.5 < ratio < 2.0, (single, ddp)
    assert (tmp_path / "ddp" / "model.safetensors").is_file()
