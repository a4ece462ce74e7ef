"""``train_policy``'s resume path: a resumed run keeps the activation it started with, and a resume with another
architecture is refused before any step (it would load weights into a model they were not trained for)."""

import numpy as np
import pytest

from dt_gym.cli import main
from dt_gym.data import Episode
from dt_gym.data.hdf5 import EpisodeWriter
from dt_gym.embodiment import ARX_LIFT
from dt_gym.geometry import quat_normalize
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.training.loop import TrainConfig
from dt_gym.training.train_policy import train_policy

pytestmark = pytest.mark.usefixtures("one_thread")
ENV_INFO = {"env_id": "dt_gym/ArxLift-OpenDrawer-v0", "env_kwargs": {}, "max_episode_steps": 50}


def _episode(seed: int, T: int = 24) -> Episode:
    rng = np.random.default_rng(seed)
    img = lambda: rng.integers(0, 255, (T + 1, 16, 16, 3), dtype=np.uint8)  # noqa: E731
    return Episode(state=rng.normal(size=(T + 1, 25)).astype(np.float32),
                   actions=rng.uniform(-1, 1, (T, 11)).astype(np.float32),
                   ee_pose_base=np.concatenate([rng.normal(size=(T + 1, 3)),
                                                quat_normalize(rng.normal(size=(T + 1, 4)))], 1),
                   base_pose=rng.normal(size=(T + 1, 3)), success=np.arange(T) == T - 1,
                   head_rgb=img(), wrist_rgb=img(), instruction="open the drawer", task="open_drawer")


def test_resume_keeps_the_runs_gelu_and_refuses_another_architecture(tmp_path, capsys):
    data = tmp_path / "demos.h5"
    with EpisodeWriter(data, ENV_INFO, ARX_LIFT.layout()) as w:
        for s in range(4):
            w.add(_episode(s))
    small = dict(d_model=32, num_layers=1, num_heads=2)
    tc = lambda steps: TrainConfig(steps=steps, batch_size=4, val_every=2, warmup_steps=1)  # noqa: E731
    fresh, _, _ = train_policy([str(data)], tmp_path / "new", train_config=tc(2), progress=False, **small)
    assert fresh.config.gelu == "none"  # new runs train with the exact GELU
    # a run started with the tanh GELU (as every checkpoint made before the field existed) ...
    train_policy([str(data)], tmp_path / "run", train_config=tc(2), progress=False, gelu="tanh", **small)
    # ... resumed without saying so, continues with tanh (the new default would silently swap the activation)
    model, result, _ = train_policy([str(data)], tmp_path / "run", train_config=tc(4), resume=True,
                                    progress=False, **small)
    assert result.steps == 4 and model.config.gelu == "tanh"
    assert TrajectoryGuidedPolicyModel.from_pretrained(tmp_path / "run").config.gelu == "tanh"
    with pytest.raises(ValueError, match="d_model"):
        train_policy([str(data)], tmp_path / "run", train_config=tc(6), resume=True, progress=False,
                     **{**small, "d_model": 64})
    # from the command line: one line naming the field, nothing trained or overwritten
    before = (tmp_path / "run" / "model.safetensors").read_bytes()
    code = main(["train-policy", "--data", str(data), "--out", str(tmp_path / "run"), "--resume",
                 "--no-trajectory-guidance", "--steps", "6", "--batch-size", "4", "--val-every", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("dt-gym train-policy: error: --resume") and "trajectory_guidance" in err[-1]
    assert not any("Traceback" in line for line in err)
    assert (tmp_path / "run" / "model.safetensors").read_bytes() == before
